"""What each step of the join does to the seams, from a tiled run's stored tile results.

    python benchmarks/seam_steps.py RUN_FOLDER STORE_RESULTS [--tiles 0,1,2,6,7,8,12,13,14 --subgrid 3x3]

``RUN_FOLDER``: a ``pipelines.tiled`` run (its ``report.json``: grid, spacing, settings); ``STORE_RESULTS``: the
folder of its tiles' stored results (``<store>/<key>/results/<digest>``, ``t<tile>.npz``: each tile's mesh clipped
to its core). The tiles (all, or ``--tiles`` forming a ``--subgrid`` block from the grid's first corner) are joined in
memory (:func:`adafit.geometry.weld.weld_tiles`) with the run's settings, the join's steps switched on one after
another: the zipper alone, then the caps of the cut planes' loops (``weld_cap``), the sections meeting
(``weld_meet``), the holes filled (``weld_fill``). Per step: the boundary left on the cut planes (of the section),
the cracks near the cut lines (every boundary edge with both ends within half a spacing of one, of the cut length),
(``--fill`` replaces the run's ``weld_fill``, in spacings)
the doubled share of the band within one spacing of the cuts (100,000 samples), and the zipper's and fills' area.
Prints a table and writes ``seam_steps.json`` in the run folder.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def stored_tiles(run: Path, results: Path, tiles: str = "", subgrid: str = ""):
    """A tiled run's grid, spacing and settings (its ``report.json``) and its stored tiles' clipped meshes
    ``{k: (v, f)}``: all tiles, or ``tiles`` ("0,1,2,...") forming a ``subgrid`` ("3x3") block from the grid's
    first corner (then numbered 0.. in that block). Returns (grid, spacing, settings, tile ids, meshes)."""
    from adafit.geometry.tiling import TileGrid

    report = json.loads((run / "report.json").read_text())
    grid, spacing, cfg = TileGrid.from_dict(report["grid"]), float(report["spacing"]), report["config"]
    ids = [int(t) for t in tiles.split(",")] if tiles else list(range(grid.n_tiles))
    if subgrid:
        nx, ny = (int(x) for x in subgrid.split("x"))
        if len(ids) != nx * ny:
            raise SystemExit(f"error: expected {nx * ny} tiles for a {subgrid} block, got {len(ids)}")
        grid = TileGrid(tuple(grid.origin), grid.size, grid.halo, nx, ny)
    meshes = {}
    for k, t in enumerate(ids):
        with np.load(results / f"t{t:05d}.npz") as z:
            if len(z["f"]):
                meshes[k] = (z["v"], z["f"])
    return grid, spacing, cfg, ids, meshes


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("results", type=Path)
    ap.add_argument("--tiles", default="")
    ap.add_argument("--subgrid", default="")
    ap.add_argument("--fill", type=float, default=None, help="weld_fill in spacings (default: the run's)")
    ap.add_argument("--step", action="append", default=[], metavar="NAME:KEY=SPACINGS,...",
                    help="one more step after the last: its settings (cap, meet, fill) in spacings, "
                         "the others as in the last step, e.g. 'meet 2:meet=2'")
    args = ap.parse_args(argv)
    from adafit.geometry.support import _face_areas
    from adafit.geometry.weld import boundary_edges, doubled_area, weld_tiles
    from pipelines.survey.output import CRACK_SPACINGS, DOUBLED_SPACINGS, SEAM_BAND_SPACINGS, near_cut

    grid, spacing, cfg, tiles, meshes = stored_tiles(args.run, args.results, args.tiles, args.subgrid)
    sp = spacing
    if args.fill is not None:
        cfg = {**cfg, "weld_fill": float(args.fill)}
    steps = [("zipper", {}), ("+ caps", {"cap": cfg["weld_cap"] * sp}),
             ("+ meet", {"cap": cfg["weld_cap"] * sp, "meet": cfg["weld_meet"] * sp}),
             ("+ fill", {"cap": cfg["weld_cap"] * sp, "meet": cfg["weld_meet"] * sp, "fill": cfg["weld_fill"] * sp,
                         "band": 0.5 * cfg["weld_fill"] * sp, "edge": sp})]
    for spec in args.step:
        name, _, kv = spec.partition(":")
        kw = dict(steps[-1][1])
        for item in filter(None, kv.split(",")):
            key, _, val = item.partition("=")
            kw[key.strip()] = float(val) * sp
        kw["band"], kw["edge"] = 0.5 * kw.get("fill", 0.0), sp
        steps.append((name, kw))
    line = grid.size * ((grid.nx - 1) * grid.ny + (grid.ny - 1) * grid.nx)
    rows = []
    for name, kw in steps:
        v, f, _, seams = weld_tiles(meshes, grid, tol=cfg["weld_tol"] * sp, **kw)
        e = boundary_edges(f)[:, :2]
        a, b = v[e[:, 0]], v[e[:, 1]]
        near = np.zeros(len(e), dtype=bool)
        for axis, n in ((0, grid.nx), (1, grid.ny)):
            for i in range(1, n):
                c = i * grid.size
                near |= (np.abs(a[:, axis] - c) <= CRACK_SPACINGS * sp) & (np.abs(b[:, axis] - c) <= CRACK_SPACINGS * sp)
        crack = float(np.linalg.norm(b[near] - a[near], axis=1).sum())
        band = near_cut(v[f].mean(axis=1), grid, SEAM_BAND_SPACINGS * sp)
        doubled = doubled_area(v, f, DOUBLED_SPACINGS * sp, samples=100_000, where=band)[0]
        added = float(_face_areas(v, f[len(f) - seams.strip_faces:]).sum())
        rows.append({"step": name, "open_length": seams.open_length, "section": seams.cut_length,
                     "crack_length": crack, "cut_line_length": line, "band_doubled_share": float(doubled),
                     "join_faces": seams.strip_faces, "join_area": added})
        r = rows[-1]
        print(f"| {name} | {r['open_length']:.1f} of {r['section']:.1f} ({100 * r['open_length'] / r['section']:.2f}%) | "
              f"{crack:.1f} of {line:.1f} ({100 * crack / line:.2f}%) | {100 * doubled:.2f}% | {seams.strip_faces:,} / "
              f"{added:.1f} |", flush=True)
    out = {"command": "python benchmarks/seam_steps.py " + " ".join(sys.argv[1:]),
           "machine": {"platform": platform.platform(), "python": platform.python_version()},
           "grid": [grid.nx, grid.ny], "tiles": tiles, "spacing": spacing, "rows": rows}
    (args.run / "seam_steps.json").write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
