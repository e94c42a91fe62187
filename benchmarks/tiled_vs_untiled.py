"""Same answer: a synthetic airborne block reconstructed in tiles (pipelines.tiled) and as one cloud with the tiles'
own settings (pipelines.reconstruct.run: every point, no thinning, one Poisson grid over the block).

    python benchmarks/tiled_vs_untiled.py --points 1000000     # writes outputs/tiled_vs_untiled/<points>/figures.json

Normals: every core point of the tiled run is matched to the same input point of the untiled run (the same LAZ
read both ways gives the same float64 coordinates); their difference (largest component of n_tiled - n_untiled)
is reported for points farther than ``--away`` metres (xy) from every interior cut and for those nearer, with each
group's angle error against the truth's normal where the truth is a smooth surface (the block's height field by
central differences, on points within 5 cm of it whose gradient agrees at two step sizes). Mesh: truth -> mesh RMSE
and p90 over the visible top surface for both (benchmarks/survey_scale.py's figure).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def truth_normals(blk, p_local):
    """(n, 3) truth normals of the top surface at local points (:meth:`SurveyBlock.normals`), and (n,) bool where
    the surface is smooth there: the point lies within 5 cm of it and its height field's central differences at
    two step sizes agree (off creases and crowns' rims)."""
    x, y = p_local[:, 0], p_local[:, 1]
    z0, _ = blk.height(x, y)
    grads = []
    for h in (0.02, 0.05):
        gx = (blk.height(x + h, y)[0] - blk.height(x - h, y)[0]) / (2 * h)
        gy = (blk.height(x, y + h)[0] - blk.height(x, y - h)[0]) / (2 * h)
        grads.append((gx, gy))
    (gx, gy), (gx2, gy2) = grads
    ok = (np.abs(p_local[:, 2] - z0) < 0.05) & (np.abs(gx - gx2) < 1e-3) & (np.abs(gy - gy2) < 1e-3)
    return blk.normals(x, y), ok


def angle_deg(a, b):
    c = np.clip(np.abs((a * b).sum(1)), 0.0, 1.0)
    return np.degrees(np.arccos(c))


#: Samples of the tiled mesh in its distance to the untiled one, and the band (spacings either side of a cut line)
#: that distance is split by.
AGREE_SAMPLES = 200_000
AGREE_BAND_SPACINGS = 3.0


def mesh_agreement(tiled_ply: Path, v_untiled: np.ndarray, f_untiled: np.ndarray, grid, spacing: float) -> dict:
    """How far the tiled run's mesh (its ``mesh.ply``, area samples) lies from the untiled mesh, in spacings: p50,
    p99 and max within ``AGREE_BAND_SPACINGS`` of a cut line and farther from every one."""
    import trimesh

    from adafit.geometry.surface_distance import point_to_mesh, sample_mesh
    from pipelines.survey.output import near_cut

    m = trimesh.load(tiled_ply, process=False)
    s = sample_mesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces), AGREE_SAMPLES, 0)
    d = point_to_mesh(s, np.asarray(v_untiled, dtype=np.float64), np.asarray(f_untiled)) / spacing
    near = near_cut(s - [grid.origin[0], grid.origin[1], 0.0], grid, AGREE_BAND_SPACINGS * spacing)
    out = {}
    for name, m in (("near_cuts", near), ("away", ~near)):
        out[name] = {"samples": int(m.sum()), "p50": float(np.quantile(d[m], 0.5)), "p99": float(np.quantile(d[m], 0.99)),
                     "max": float(d[m].max())}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--away", type=float, default=10.0, help="metres (xy) from every cut that count as away from them")
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "tiled_vs_untiled")
    args = ap.parse_args(argv)
    from survey_scale import truth_figures, truth_figures_of_run

    from adafit.data.io import read_cloud
    from adafit.data.survey import read_las
    from adafit.data.synthetic_survey import write_block
    from pipelines.reconstruct import run
    from pipelines.tiled import TileConfig, run_tiled, tile_settings

    out = args.out / str(args.points)
    out.mkdir(parents=True, exist_ok=True)
    laz = out / "block.laz"
    blk = write_block(laz, args.points, seed=args.seed)
    cfg = TileConfig()
    t0 = time.perf_counter()
    tiled = run_tiled(laz, out / "tiled", config=cfg, workers=args.workers, store_root=out / "store",
                      report_page=False)
    tiled_s = time.perf_counter() - t0
    r = tiled.report
    grid = tiled.grid
    cloud = read_las(laz)
    pts = cloud.points
    t0 = time.perf_counter()
    whole = run(pts, cache=False, **tile_settings(cfg, r["spacing"]))  # the tiles' lattice of Poisson cells
    whole_s = time.perf_counter() - t0
    # match every tiled core point to the untiled point with the same coordinates
    tp, tn = [], []
    for f in sorted((out / "tiled" / "tiles").glob("*_points.ply")):
        c = read_cloud(f)
        tp.append(c[0])
        tn.append(c[1])
    tp, tn = np.vstack(tp), np.vstack(tn).astype(np.float64)
    up, un = whole.points, whole.normals
    key_u = {tuple(p): i for i, p in enumerate(up.tolist())}
    idx = np.array([key_u.get(tuple(p), -1) for p in tp.tolist()])
    both = idx >= 0
    tp, tn, idx = tp[both], tn[both], idx[both]
    un_m = un[idx]
    diff = np.abs(tn - un_m).max(axis=1)  # the tiled normals are stored as float32
    local = tp - np.array([grid.origin[0], grid.origin[1], 0.0])
    dcut = np.full(len(tp), np.inf)
    for axis, n in ((0, grid.nx), (1, grid.ny)):
        for i in range(1, n):
            dcut = np.minimum(dcut, np.abs(local[:, axis] - i * grid.size))
    away = dcut > args.away
    shift = np.asarray(blk.origin)
    truth, ok = truth_normals(blk, tp - shift)
    e_t, e_u = angle_deg(tn, truth), angle_deg(un_m, truth)

    def group(m):
        g = m & ok
        return {"points": int(m.sum()), "max_component_difference": float(diff[m].max()) if m.any() else 0.0,
                "p99_component_difference": float(np.quantile(diff[m], 0.99)) if m.any() else 0.0,
                "share_within_1e-6": float((diff[m] <= 1e-6).mean()) if m.any() else 1.0,
                "truth_points": int(g.sum()), "angle_error_tiled_deg": float(e_t[g].mean()) if g.any() else None,
                "angle_error_untiled_deg": float(e_u[g].mean()) if g.any() else None}

    fig = {"command": " ".join(["python", "benchmarks/tiled_vs_untiled.py", *(argv or sys.argv[1:])]),
           "machine": {"platform": platform.platform(), "python": platform.python_version(),
                       "cpus": __import__("os").cpu_count()},
           "points": args.points, "grid": r["grid"], "spacing": r["spacing"], "untiled_depth": whole.report.mesh["poisson_depth"],
           "tile_depths": r["depths"], "tiled_core_points": len(both), "matched": int(both.sum()),
           "untiled_points": len(up), "away_m": args.away,
           "normals_away_from_cuts": group(away), "normals_near_cuts": group(~away),
           "tiled": {"seconds": round(tiled_s, 1), "truth": truth_figures_of_run(blk, out / "tiled"),
                     "invented_area": r["invented_area"], "data_coverage": r["data_coverage"]},
           "untiled": {"seconds": round(whole_s, 1), "truth": truth_figures(blk, whole.mesh.vertices, whole.mesh.faces),
                       "invented_area": whole.report.invented_area, "data_coverage": whole.report.data_coverage}}
    fig["rmse_ratio_tiled_over_untiled"] = fig["tiled"]["truth"]["rmse"] / fig["untiled"]["truth"]["rmse"]
    fig["tiled"]["seams"] = r["seams"]
    fig["mesh_tiled_to_untiled"] = mesh_agreement(out / "tiled" / "mesh.ply", whole.mesh.vertices, whole.mesh.faces,
                                                  grid, float(r["spacing"]))
    (out / "figures.json").write_text(json.dumps(fig, indent=1))
    print(json.dumps(fig, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
