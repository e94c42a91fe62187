"""The shared LAS/LAZ survey files through the tiled job (pipelines.tiled), as one tile and cut into several.

    python benchmarks/lidar_tiled.py            # writes outputs/lidar_tiled/<file>/<budget>/ and figures.json

Per file and tile budget: the grid, invented area and data coverage (against every kept point), the seam
figures (the boundary on the cut planes, the cracks near the cut lines, the doubled area), and the wall time; the
untiled figures of the same files are in results/lidar.md. Beside the cracks and the band's doubled share, the
same two figures of the one-tile run of the same file (its ``mesh.ply``) along the tiled run's cut lines, and the
excess (tiled minus one tile): what the cuts themselves cost; and how far the tiled mesh lies from the one-tile
mesh (p99 in spacings, within 3 spacings of a cut line and away from them).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


#: Samples of the tiled mesh in the tiled-against-one-tile distance, and the band (spacings either side of a cut
#: line) it is split by.
AGREE_SAMPLES = 200_000
AGREE_BAND_SPACINGS = 3.0


def _mesh(path: Path, grid):
    import numpy as np
    import trimesh

    m = trimesh.load(path, process=False)
    return np.asarray(m.vertices, dtype=np.float64) - [grid.origin[0], grid.origin[1], 0.0], np.asarray(m.faces)


def tiled_to_one_tile(tiled_mesh: Path, one_mesh: Path, grid, spacing: float) -> tuple[float, float]:
    """The 99th percentile of the distance from the tiled run's mesh (area samples) to the one-tile run's, in
    spacings: (within ``AGREE_BAND_SPACINGS`` of a cut line, farther from every one)."""
    import numpy as np

    from adafit.geometry.surface_distance import point_to_mesh, sample_mesh
    from pipelines.survey.output import near_cut

    vt, ft = _mesh(tiled_mesh, grid)
    vo, fo = _mesh(one_mesh, grid)
    s = sample_mesh(vt, ft, AGREE_SAMPLES, 0)
    d = point_to_mesh(s, vo, fo) / spacing
    near = near_cut(s, grid, AGREE_BAND_SPACINGS * spacing)
    return float(np.quantile(d[near], 0.99)), float(np.quantile(d[~near], 0.99))


def one_tile_along(mesh_path: Path, grid, spacing: float) -> tuple[float, float]:
    """(boundary length within ``CRACK_SPACINGS`` spacings of the grid's cut lines, doubled share of the faces
    within ``SEAM_BAND_SPACINGS`` of them) of a one-tile run's mesh (input coordinates), as the tiled report
    measures its own."""
    import numpy as np

    from adafit.geometry.weld import boundary_edges, doubled_area
    from pipelines.survey.output import CRACK_SPACINGS, DOUBLED_SPACINGS, SEAM_BAND_SPACINGS, near_cut

    v, f = _mesh(mesh_path, grid)
    e = boundary_edges(f)[:, :2]
    a, b = v[e[:, 0]], v[e[:, 1]]
    reach = CRACK_SPACINGS * spacing
    near = np.zeros(len(e), dtype=bool)
    for axis, n in ((0, grid.nx), (1, grid.ny)):
        for i in range(1, n):
            c = i * grid.size
            near |= (np.abs(a[:, axis] - c) <= reach) & (np.abs(b[:, axis] - c) <= reach)
    crack = float(np.linalg.norm(b[near] - a[near], axis=1).sum())
    band = near_cut(v[f].mean(axis=1), grid, SEAM_BAND_SPACINGS * spacing)
    doubled = doubled_area(v, f, DOUBLED_SPACINGS * spacing, samples=100_000, where=band)[0] if band.any() else 0.0
    return crack, float(doubled)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "lidar_tiled")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", nargs="*", default=[], help="tile settings of every run, e.g. weld_meet=2")
    args = ap.parse_args(argv)
    from adafit.data.root import data_root
    from adafit.geometry.tiling import TileGrid
    from adafit.settings import apply_assignments
    from pipelines.tiled import TileConfig, run_tiled

    rows = []
    for path in sorted((data_root() / "lidar").iterdir()):
        if not path.name.lower().endswith((".las", ".laz")):
            continue
        import laspy

        with laspy.open(path) as r:
            n = int(r.header.point_count)
        one_tile = None
        for budget in (TileConfig().budget, max(1000, n // 4)):
            cfg = TileConfig.from_dict(apply_assignments(TileConfig(budget=budget).to_dict(), args.set))
            t0 = time.perf_counter()
            res = run_tiled(path, args.out / path.stem / str(budget), config=cfg, workers=args.workers,
                            store_root=args.out / "store")
            r = res.report
            rows.append({"file": path.name, "budget": budget, "grid": [r["grid"]["nx"], r["grid"]["ny"]],
                         "tiles": r["tiles"] - r["tiles_skipped"], "kept_rows": r["kept_rows"],
                         "points_reconstructed": r["points_reconstructed"], "invented_area": r["invented_area"],
                         "data_coverage": r["data_coverage"], "open_share": r["seams"]["open_share"],
                         "cut_length": r["seams"]["cut_length"], "open_length": r["seams"]["open_length"],
                         "doubled_share": r["doubled_share"], "seam_doubled_share": r["seams"]["doubled_share"],
                         "crack_length": r["seams"]["crack_length"], "cut_line_length": r["seams"]["cut_line_length"],
                         "wall_seconds": round(time.perf_counter() - t0, 1)})
            if r["grid"]["nx"] * r["grid"]["ny"] == 1:
                one_tile = args.out / path.stem / str(budget) / "mesh.ply"
            elif one_tile is not None:
                g = TileGrid.from_dict(r["grid"])
                crack1, doubled1 = one_tile_along(one_tile, g, float(r["spacing"]))
                near99, away99 = tiled_to_one_tile(args.out / path.stem / str(budget) / "mesh.ply", one_tile, g,
                                                   float(r["spacing"]))
                rows[-1].update({"one_tile_crack_length": crack1, "one_tile_seam_doubled_share": doubled1,
                                 "to_one_tile_p99_near_cuts": near99, "to_one_tile_p99_away": away99})
            print(json.dumps(rows[-1]), flush=True)
    fig = {"command": " ".join(["python", "benchmarks/lidar_tiled.py", *(argv or sys.argv[1:])]), "machine": {"platform": platform.platform(),
           "python": platform.python_version(), "cpus": __import__("os").cpu_count()}, "rows": rows}
    (args.out / "figures.json").write_text(json.dumps(fig, indent=1))
    print("| file | tile budget | grid | points reconstructed | invented area | data coverage | open on the cuts | "
          "cracks near the cuts (of the cut length) | the same, one tile / excess | doubled (whole / along cuts) | "
          "along cuts, one tile / excess | tiled to one tile, p99 near cuts / away (spacings) | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['file']} | {r['budget']:,} | {r['grid'][0]} x {r['grid'][1]} | {r['points_reconstructed']:,} of "
              f"{r['kept_rows']:,} | {100 * r['invented_area']:.2f}% | {100 * r['data_coverage']:.2f}% | "
              f"{r['open_length']:.1f} of {r['cut_length']:.1f} ({100 * r['open_share']:.2f}%) | "
              f"{r['crack_length']:.1f} of {r['cut_line_length']:.1f} "
              f"({100 * r['crack_length'] / max(r['cut_line_length'], 1e-12):.2f}%) | {_one(r, 'crack')} | "
              f"{100 * r['doubled_share']:.3f}% / {100 * r['seam_doubled_share']:.2f}% | {_one(r, 'doubled')} | "
              f"{_one(r, 'distance')} | {r['wall_seconds']} |")
    return 0


def _one(r: dict, what: str) -> str:
    """The one-tile figure along the same cut lines and the excess, as table text."""
    if "one_tile_crack_length" not in r:
        return "-"
    if what == "distance":
        return f"{r['to_one_tile_p99_near_cuts']:.2f} / {r['to_one_tile_p99_away']:.2f}"
    if what == "crack":
        line = max(r["cut_line_length"], 1e-12)
        one, tiled = r["one_tile_crack_length"], r["crack_length"]
        return f"{100 * one / line:.2f}% / **{100 * (tiled - one) / line:.2f}%**"
    one, tiled = r["one_tile_seam_doubled_share"], r["seam_doubled_share"]
    return f"{100 * one:.2f}% / **{100 * (tiled - one):.2f}%**"


if __name__ == "__main__":
    sys.exit(main())
