"""Why a tiled run's cut stays open: the two tiles' sections along each x cut of a run folder.

``python -m research.studies.seam_sections RUN_FOLDER [--z-split Z]``

For each x cut of ``RUN_FOLDER`` (a ``pipelines.tiled`` run with ``tiles/`` and ``tiles.json``): each side's section
length, how far its vertices lie from the other side's (quantiles, in spacings), and its chains (open or closed, with
their y and z ranges); then, after the job's own join of the first cut's two tiles, the open length on the cut below
and above ``--z-split`` (e.g. ground against a stand of trees). Prints; writes nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from adafit.data.io import read_ply_mesh
from adafit.geometry.tiling import TileGrid
from adafit.geometry.weld import _chains, _plane_boundary, cut_edges, weld_tiles


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.seam_sections", description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--z-split", type=float, default=None)
    args = ap.parse_args(argv)
    info = json.loads((args.run / "tiles.json").read_text())
    grid = TileGrid.from_dict(info["grid"])
    spacing = json.loads((args.run / "report.json").read_text())["spacing"]
    shift = np.array([grid.origin[0], grid.origin[1], 0.0])
    entry = {t["tile"]: t for t in info["tiles"]}

    def mesh(t):
        v, f = read_ply_mesh(args.run / entry[t]["mesh"])
        return v - shift, f.astype(np.int64)

    for ix in range(1, grid.nx):
        a, b, x = mesh(ix - 1), mesh(ix), ix * grid.size
        ea, eb = _plane_boundary(*a, 0, x), _plane_boundary(*b, 0, x)
        pa, pb = a[0][np.unique(ea)][:, 1:], b[0][np.unique(eb)][:, 1:]
        da, db = cKDTree(pb).query(pa)[0] / spacing, cKDTree(pa).query(pb)[0] / spacing
        print(f"cut x = {x:.1f}: sections {np.linalg.norm(np.diff(a[0][ea], axis=1), axis=2).sum():.0f} / "
              f"{np.linalg.norm(np.diff(b[0][eb], axis=1), axis=2).sum():.0f}; A->B p50/p99 {np.quantile(da, 0.5):.2f}/"
              f"{np.quantile(da, 0.99):.2f} spacings, B->A {np.quantile(db, 0.5):.2f}/{np.quantile(db, 0.99):.2f}")
        for name, edges, m in (("A", ea, a), ("B", eb[:, ::-1], b)):
            for ids, closed in _chains(edges):
                p = m[0][ids]
                print(f"  {name} {'closed' if closed else 'open'} chain of {len(ids)}: y {p[:, 1].min():.0f}..{p[:, 1].max():.0f}, "
                      f"z {p[:, 2].min():.1f}..{p[:, 2].max():.1f}")
    if args.z_split is not None and grid.nx > 1:
        two = TileGrid(grid.origin, grid.size, grid.halo, 2, 1)
        v, f, _, _ = weld_tiles({0: mesh(0), 1: mesh(1)}, two, tol=info.get("weld_tol", 3.0) * spacing)
        ue, cnt = cut_edges(v, f, two)
        length = np.linalg.norm(v[ue[:, 1]] - v[ue[:, 0]], axis=1)
        z = v[ue].mean(axis=1)[:, 2]
        for label, m in (("below", z < args.z_split), ("above", z >= args.z_split)):
            print(f"first cut, {label} z {args.z_split:g}: open {length[m & (cnt == 1)].sum():.1f} of "
                  f"{0.5 * length[m].sum():.1f} (section, one side)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
