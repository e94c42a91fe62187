"""Study: seam paths through agreement, against the straight cut (not in the product: it did not pay).

``python -m research.studies.seam_path [--file autzen_trim.laz] [--budget 27500]``

Result (this 2-core machine, 2026-12-21, autzen_trim.laz in 27,500-point tiles, 3 x 1, the join of
adafit/geometry/weld.py at commit 80a005c: runs and caps, before the sections meeting and the hole fill): along the
straight cuts the two tiles' meshes already agree, so the least-cost path stays straight for 98% of its length (the
printed "path off the straight cut": 1.8%), and where it moves
the cracks do not fall: boundary near the cut lines 94.3 ft straight, 99.9 ft along the paths (on the cut planes
53.3 against 60.6 ft). What stays open is where one tile has surface and the other a trimmed hole, or a loop meets
a chain, not where the two surfaces lie apart; the join now closes those in place (meet, caps, hole fill). Run the
command for the figures.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

#: A path's cost, against one cell of disagreement, of a cell off the straight cut (per cell of offset) and of a
#: step across (per column moved): the straight cut wins ties, and a path moves only to go round disagreement.
OFFSET_COST = 1e-2
TURN_COST = 5e-2
#: Largest offset of a path, as a share of the warp's reach.
MAX_OFFSET = 0.75


class SeamPath(NamedTuple):
    """One cut segment's seam path.

    axis : 0 for a cut ``x = value`` (the path is ``x = value + offset(y)``), 1 for ``y = value``
    value : the straight cut's place (in the frame the meshes are in)
    t : (m,) places along the cut (y for ``axis = 0``), increasing
    offset : (m,) the path's offset from the straight cut at ``t`` (linear between; 0 outside ``t``)
    reach : the warp's half width (every ``|offset| <= MAX_OFFSET * reach``)
    """

    axis: int
    value: float
    t: np.ndarray
    offset: np.ndarray
    reach: float

    def to_dict(self) -> dict:
        return {"axis": int(self.axis), "value": float(self.value), "t": np.asarray(self.t).tolist(),
                "offset": np.asarray(self.offset).tolist(), "reach": float(self.reach)}

    @classmethod
    def from_dict(cls, d: dict) -> SeamPath:
        return cls(int(d["axis"]), float(d["value"]), np.asarray(d["t"], dtype=np.float64),
                   np.asarray(d["offset"], dtype=np.float64), float(d["reach"]))


def straight(axis: int, value: float, lo: float, hi: float, reach: float) -> SeamPath:
    """The straight cut as a path (zero offset)."""
    return SeamPath(axis, float(value), np.asarray([lo, hi], dtype=np.float64), np.zeros(2), float(reach))


def column_costs(va: np.ndarray, da: np.ndarray, vb: np.ndarray, db: np.ndarray, axis: int, value: float,
                 lo: float, hi: float, step: float, half: int, agree: float) -> np.ndarray:
    """Disagreement of two meshes over a grid of vertical columns along a cut: (m, 2 half + 1) costs in [0, 1] for
    the cells ``t in [lo + i step, lo + (i + 1) step)``, offset ``(j - half) step`` from the cut (each ``step``
    wide). ``va`` (na, 3), ``vb`` (nb, 3): the two meshes' vertices; ``da`` (na,), ``db`` (nb,): each vertex's
    distance to the other mesh (``inf`` where the other has no surface near). A cell costs the largest of
    ``clip(d / agree - 1, 0, 1)`` over the vertices of both meshes in it (0 up to ``agree``, 1 from twice it), then the most of it and its two neighbours
    across the cut (a cut through a column meets faces a little either side); an empty cell costs 0."""
    m = max(int(np.ceil((hi - lo) / step)), 1)
    cost = np.zeros((m, 2 * half + 1))
    other = 1 - axis
    for v, d in ((va, da), (vb, db)):
        if len(v) == 0:
            continue
        i = np.floor((v[:, other] - lo) / step).astype(np.int64)
        j = np.round((v[:, axis] - value) / step).astype(np.int64) + half
        ok = (i >= 0) & (i < m) & (j >= 0) & (j <= 2 * half)
        c = np.clip(d[ok] / agree - 1.0, 0.0, 1.0)
        np.maximum.at(cost, (i[ok], j[ok]), c)
    wide = cost.copy()
    wide[:, 1:] = np.maximum(wide[:, 1:], cost[:, :-1])
    wide[:, :-1] = np.maximum(wide[:, :-1], cost[:, 1:])
    return wide


def least_cost_offsets(cost: np.ndarray, pin: int) -> np.ndarray:
    """The least-cost path over ``cost`` (m, w) (rows along the cut, columns across it, the middle column the
    straight cut): one column per row, moving at most one column from row to row, in the middle column for the
    first and last ``pin`` rows; each cell costs its ``cost`` plus :data:`OFFSET_COST` per column off the middle,
    each move across :data:`TURN_COST`.
    Returns (m,) int column offsets from the middle (dynamic programming, as an image-stitching seam)."""
    m, w = cost.shape
    half = w // 2
    c = cost + OFFSET_COST * np.abs(np.arange(w) - half)[None, :]
    turn = np.asarray([TURN_COST, 0.0, TURN_COST])[:, None]
    pinned = np.zeros(m, dtype=bool)
    pinned[:pin] = True
    pinned[max(m - pin, 0):] = True
    c[pinned] = np.inf
    c[pinned, half] = 0.0
    acc = np.empty_like(c)
    back = np.zeros((m, w), dtype=np.int64)
    acc[0] = c[0]
    for i in range(1, m):
        prev = acc[i - 1]
        cand = np.stack([np.r_[np.inf, prev[:-1]], prev, np.r_[prev[1:], np.inf]])  # from j-1, j, j+1
        cand = cand + turn
        k = np.argmin(cand, axis=0)
        acc[i] = c[i] + cand[k, np.arange(w)]
        back[i] = np.arange(w) + k - 1
    j = np.empty(m, dtype=np.int64)
    j[-1] = int(np.argmin(acc[-1]))
    for i in range(m - 1, 0, -1):
        j[i - 1] = back[i, j[i]]
    return j - half


def seam_path(va: np.ndarray, da: np.ndarray, vb: np.ndarray, db: np.ndarray, axis: int, value: float, lo: float,
              hi: float, *, step: float, reach: float, agree: float) -> SeamPath:
    """The seam path of one cut segment ``[lo, hi]`` along the cut ``v[axis] == value`` between meshes A and B
    (their vertices ``va``, ``vb`` near the cut and each one's distance to the other mesh, ``da``, ``db``; see
    :func:`column_costs`): offsets of at most ``MAX_OFFSET * reach`` in cells of ``step``, pinned to the straight cut
    within ``reach`` of the segment's ends (:func:`least_cost_offsets`). Where the meshes agree along the straight
    cut the path is the straight cut."""
    if not (hi > lo and step > 0 and reach > 0 and agree > 0):
        raise ValueError(f"seam_path: expected lo < hi and positive step, reach, agree; got lo={lo}, hi={hi}, "
                         f"step={step}, reach={reach}, agree={agree}")
    half = max(int(np.floor(MAX_OFFSET * reach / step)), 0)
    cost = column_costs(va, da, vb, db, axis, value, lo, hi, step, half, agree)
    pin = int(np.ceil(reach / step)) + 1
    j = least_cost_offsets(cost, pin)
    t = lo + (np.arange(len(j)) + 0.5) * step
    t = np.r_[lo, t, hi]
    off = np.r_[0.0, j * step, 0.0]
    return SeamPath(axis, float(value), t, off, float(reach))


def _offset_at(path: SeamPath, t: np.ndarray) -> np.ndarray:
    return np.interp(t, path.t, path.offset, left=0.0, right=0.0)


def warp(points: np.ndarray, paths: list) -> np.ndarray:
    """Points (n, 3) (or (n, 2)) moved so that each path lies on its straight cut (module notes). Returns a copy."""
    p = np.array(points, dtype=np.float64)
    for path in paths:
        a, o = path.axis, 1 - path.axis
        d = _offset_at(path, p[:, o])
        u = p[:, a] - path.value
        h = path.reach
        live = (np.abs(u) < h) & (d != 0)
        if not live.any():
            continue
        du, dd = u[live], d[live]
        above = du >= dd
        new = np.where(above, (du - dd) / (1.0 - dd / h), (du - dd) / (1.0 + dd / h))
        p[np.flatnonzero(live), a] = path.value + new
    return p


def unwarp(points: np.ndarray, paths: list) -> np.ndarray:
    """The inverse of :func:`warp`: points of the warped frame (a straight cut) back onto the paths."""
    p = np.array(points, dtype=np.float64)
    for path in paths:
        a, o = path.axis, 1 - path.axis
        u = p[:, a] - path.value
        h = path.reach
        live = np.abs(u) < h
        if not live.any():
            continue
        d = _offset_at(path, p[live, o])
        p[np.flatnonzero(live), a] += (1.0 - np.abs(u[live]) / h) * d
    return p


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.seam_path", description=__doc__.splitlines()[0])
    ap.add_argument("--file", default="autzen_trim.laz")
    ap.add_argument("--budget", type=int, default=27_500)
    args = ap.parse_args(argv)
    import laspy

    from adafit.data.root import data_root
    from adafit.geometry.support import submesh
    from adafit.geometry.surface_distance import point_to_mesh
    from adafit.geometry.tiling import TileGrid
    from adafit.geometry.weld import boundary_edges, clip_to_core, weld_tiles
    from pipelines.config import TileConfig
    from pipelines.reconstruct import run
    from pipelines.survey.tasks import tile_settings
    from pipelines.tiled import run_tiled

    path = data_root() / "lidar" / args.file
    las = laspy.read(path)
    pts = np.column_stack([las.x, las.y, las.z]).astype(np.float64)
    cfg = TileConfig(budget=args.budget)
    out = Path("outputs") / "research" / "seam_path"
    report = run_tiled(path, out / "tiled", config=cfg, workers=2, store_root=out / "store").report
    grid, spacing = TileGrid.from_dict(report["grid"]), float(report["spacing"])
    shift = np.array([grid.origin[0], grid.origin[1], 0.0])
    full = {}
    for t in range(grid.n_tiles):  # each tile's mesh of its core and halo, unclipped, as the tile task makes it
        ix, iy = grid.ij(t)
        lo = np.array([ix, iy]) * grid.size - grid.halo + grid.origin
        hi = np.array([ix + 1, iy + 1]) * grid.size + grid.halo + grid.origin
        p = pts[((pts[:, :2] >= lo) & (pts[:, :2] < hi)).all(axis=1)]
        p = p[np.lexsort((p[:, 2], p[:, 1], p[:, 0]))]
        res = run(p, cache=False, **tile_settings(cfg, spacing))
        full[t] = (res.mesh.vertices - shift, res.mesh.faces)
    reach = 0.9 * grid.halo
    for use_path in (False, True):
        paths = []
        for ix in range(1, grid.nx):
            for iy in range(grid.ny):
                c = ix * grid.size
                lo, hi = iy * grid.size, (iy + 1) * grid.size
                if not use_path:
                    paths.append(straight(0, c, lo, hi, reach))
                    continue
                bands = []
                for t in (iy * grid.nx + ix - 1, iy * grid.nx + ix):
                    v, f = full[t]
                    keep = (np.abs(v[f, 0] - c) < reach + 2 * spacing).any(axis=1)
                    bands.append(submesh(v, f, keep)[:2])
                (va, fa), (vb, fb) = bands
                paths.append(seam_path(va, point_to_mesh(va, vb, fb), vb, point_to_mesh(vb, va, fa), 0, c, lo, hi,
                                       step=spacing, reach=reach, agree=spacing))
        meshes = {t: clip_to_core(warp(v, paths), f, grid, t) for t, (v, f) in full.items()}
        v, f, _, seams = weld_tiles(meshes, grid, tol=cfg.weld_tol * spacing, cap=cfg.weld_cap * spacing)
        e = boundary_edges(f)[:, :2]
        mid = 0.5 * (v[e[:, 0]] + v[e[:, 1]])
        length = np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1)
        near = np.zeros(len(e), dtype=bool)
        for ix in range(1, grid.nx):
            near |= np.abs(mid[:, 0] - ix * grid.size) < 0.5 * spacing
        moved = np.mean([np.mean(p.offset != 0) for p in paths])
        print(f"{'paths' if use_path else 'straight'}: grid {grid.nx} x {grid.ny}, path off the straight cut "
              f"{100 * moved:.1f}% of its length; open on the cut planes {seams.open_length:.1f}, boundary near the "
              f"x cuts {length[near].sum():.1f} (input units)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
