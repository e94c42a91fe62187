"""Where along the cuts a tiled run's join leaves doubled sheets, cracks and its own faces, from the run's stored tiles.

    python research/studies/seam_where.py RUN_FOLDER STORE_RESULTS [--tiles 0,1,2,6,7,8,12,13,14 --subgrid 3x3]
        [--no-jump-guard] [--block-points N] [--region X0 X1 Y0 Y1 Z0 --one-tile MESH]

The tiles are joined in memory with the run's settings (as ``benchmarks/seam_steps.py``'s last step). Per cut and
20-unit stretch along it (local frame, the grid's origin at 0): the stretch's share of the band's doubled area
(100,000 samples over the band within a spacing of the cuts, 4,000 per stretch), the crack length (boundary edges
with both ends within half a spacing of the cut) and the join's own area (strips, caps, fills); the ten largest of
each. ``--no-jump-guard``: the zipper's runs may jump (``adafit.geometry.weld.JUMP_RATIO`` unbounded), the join
before that step. ``--block-points N``: the run is of the synthetic block of N points (seed 0,
``benchmarks/survey_scale.py``); the band's doubled share split by the class of the block's top surface under each
face. ``--region``: the doubled share of the faces within the box (z above Z0) in the joined mesh and in
``--one-tile MESH`` (a one-tile run's ``mesh.ply``, the input's coordinates).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

STRETCH = 20.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("results", type=Path)
    ap.add_argument("--tiles", default="")
    ap.add_argument("--subgrid", default="")
    ap.add_argument("--no-jump-guard", action="store_true")
    ap.add_argument("--block-points", type=int, default=None)
    ap.add_argument("--region", type=float, nargs=5, default=None, metavar=("X0", "X1", "Y0", "Y1", "Z0"))
    ap.add_argument("--one-tile", type=Path, default=None)
    args = ap.parse_args(argv)
    from adafit.geometry import weld
    from adafit.geometry.support import _face_areas
    from benchmarks.seam_steps import stored_tiles
    from pipelines.survey.output import CRACK_SPACINGS, DOUBLED_SPACINGS, SEAM_BAND_SPACINGS, near_cut

    if args.no_jump_guard:
        weld.JUMP_RATIO = 1e9
    grid, sp, cfg, _, meshes = stored_tiles(args.run, args.results, args.tiles, args.subgrid)
    v, f, _, seams = weld.weld_tiles(meshes, grid, tol=cfg["weld_tol"] * sp, cap=cfg["weld_cap"] * sp,
                                     meet=cfg["weld_meet"] * sp, fill=cfg["weld_fill"] * sp,
                                     band=0.5 * cfg["weld_fill"] * sp, edge=sp)
    dist = DOUBLED_SPACINGS * sp
    cen, area = v[f].mean(axis=1), _face_areas(v, f)
    band = near_cut(cen, grid, SEAM_BAND_SPACINGS * sp)
    total = float(area[band].sum())
    share, _ = weld.doubled_area(v, f, dist, samples=100_000, where=band)
    join = np.zeros(len(f), dtype=bool)
    join[len(f) - seams.strip_faces:] = True
    print(f"band {total:.1f}, doubled {100 * share:.2f}%, join faces {seams.strip_faces} ({area[join].sum():.1f})")
    e = weld.boundary_edges(f)[:, :2]
    a, b = v[e[:, 0]], v[e[:, 1]]
    rows = []
    for axis, n in ((0, grid.nx), (1, grid.ny)):
        for i in range(1, n):
            c = i * grid.size
            on = band & (np.abs(cen[:, axis] - c) <= SEAM_BAND_SPACINGS * sp)
            crack = (np.abs(a[:, axis] - c) <= CRACK_SPACINGS * sp) & (np.abs(b[:, axis] - c) <= CRACK_SPACINGS * sp)
            along_f, along_e = cen[:, 1 - axis], 0.5 * (a[:, 1 - axis] + b[:, 1 - axis])
            for s0 in np.arange(0.0, float(along_f[on].max()) + STRETCH if on.any() else 0.0, STRETCH):
                w = on & (along_f >= s0) & (along_f < s0 + STRETCH)
                if area[w].sum() == 0:
                    continue
                d, _ = weld.doubled_area(v, f, dist, samples=4000, where=w)
                m = crack & (along_e >= s0) & (along_e < s0 + STRETCH)
                rows.append({"cut": f"{'xy'[axis]}={c:.1f}", "from": s0, "doubled": d * area[w].sum() / total,
                             "crack": float(np.linalg.norm(b[m] - a[m], axis=1).sum()),
                             "join_area": float(area[w & join].sum()), "z": (float(v[f[w]][..., 2].min()),
                                                                             float(v[f[w]][..., 2].max()))})
    for key, unit in (("doubled", "of the band"), ("crack", "length"), ("join_area", "area")):
        print(f"\nlargest by {key}:")
        for r in sorted(rows, key=lambda r: -r[key])[:10]:
            val = f"{100 * r[key]:.3f}%" if key == "doubled" else f"{r[key]:.1f}"
            print(f"  {r['cut']} from {r['from']:.0f}: {val} {unit} (z {r['z'][0]:.0f}..{r['z'][1]:.0f})")
    if args.block_points:
        from adafit.data.synthetic_survey import SurveyBlock, side_for

        blk = SurveyBlock.make(side_for(args.block_points), seed=0)
        xy = cen[:, :2] + np.asarray(grid.origin) - np.asarray(blk.origin[:2])
        _, cls = blk.height(xy[:, 0], xy[:, 1])
        print("\nby class of the top surface:")
        for c in np.unique(cls[band]):
            w = band & (cls == c)
            d, _ = weld.doubled_area(v, f, dist, samples=20_000, where=w)
            print(f"  class {c}: {area[w].sum() / total:.3f} of the band, doubled {100 * d:.2f}% -> "
                  f"{100 * d * area[w].sum() / total:.3f}% of the band")
    if args.region:
        x0, x1, y0, y1, z0 = args.region

        def in_box(cc):
            return (cc[:, 0] >= x0) & (cc[:, 0] < x1) & (cc[:, 1] >= y0) & (cc[:, 1] < y1) & (cc[:, 2] > z0)

        d, _ = weld.doubled_area(v, f, dist, samples=5000, where=in_box(cen))
        print(f"\nregion: joined mesh doubled {100 * d:.2f}% of {area[in_box(cen)].sum():.1f}")
        if args.one_tile:
            import trimesh

            m = trimesh.load(args.one_tile, process=False)
            ov = np.asarray(m.vertices, dtype=np.float64) - [grid.origin[0], grid.origin[1], 0.0]
            of = np.asarray(m.faces)
            oc = ov[of].mean(axis=1)
            d, _ = weld.doubled_area(ov, of, dist, samples=5000, where=in_box(oc))
            print(f"region: one-tile mesh doubled {100 * d:.2f}% of {_face_areas(ov, of)[in_box(oc)].sum():.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
