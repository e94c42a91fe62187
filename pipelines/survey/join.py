"""The join as tasks: each cut zippered by a task that reads its tiles' cut pieces from the store, and each tile's
final mesh (its core's faces plus its share of the zipper's strips) built by a task of its own.

The zipper is :func:`adafit.geometry.weld.plan_join`: the y cuts column by column, then each x cut between two whole
columns (their pieces and their y strips), the end snaps moving the upper/right side's chain ends onto the other's,
then vertices of two tiles at exactly one place merged into the lowest tile's. The plan over two neighbouring
columns is that plan restricted to them (a snap only moves vertices on its own cut plane, and the lowest tile of any
set of coincident vertices lies in the same column or the one to its left), so the block's join is split into
**cut tasks** ``k``:

- with one column, one task (``k = 0``) over it;
- otherwise task ``k`` (1 <= k < nx) over columns k-1 and k: it owns the x cut ``k``, the y cuts of column ``k``
  (and of column 0 for ``k = 1``), and the final positions and merges of those columns' cut vertices.

A vertex is named by its **key**, ``tile << 32 | id`` (its tile and its index in the tile's clipped mesh). Each cut
task writes ``cut<k>.npz``: its columns' cut vertices (key, final position, the key it merges into) and the strips
it owns (their vertices' keys and positions, the tile each belongs to: the one below a y cut, left of an x cut).
Each **tile task** (:func:`final_tile_mesh`) reads its own stored result and the one or two cut files that hold
its column, and gives the tile's final mesh with vertex keys: its own vertices, then the other tiles' vertices its
strips and merged faces use (same positions as in their own tiles). The tiles' meshes, put side by side with
vertices of one key made one, are exactly the joined mesh of the whole-block plan (test); the seam figures are sums
(and maxima) of the cut tasks' and tile tasks' figures, each owning a disjoint part of the cuts.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from adafit.geometry.tiling import TileGrid

#: A key's tile part: ``key >> KEY_SHIFT``; its vertex id: ``key & KEY_MASK``.
KEY_SHIFT = 32
KEY_MASK = (1 << KEY_SHIFT) - 1
#: Bins of the rung-length histogram a cut task returns (the p99 of the rungs from the merged histograms): geometric,
#: in spacings, from 1e-4 to 1e3 (0.5% wide).
RUNG_BINS = np.concatenate([[0.0], np.geomspace(1e-4, 1e3, 3226)])


def keys(tile: int, ids: np.ndarray) -> np.ndarray:
    """(n,) int64 keys of vertices ``ids`` (n,) of tile ``tile``."""
    return (np.int64(tile) << KEY_SHIFT) | np.asarray(ids, dtype=np.int64)


def cut_tasks(grid: TileGrid) -> list[int]:
    """The cut tasks of a grid: ``[0]`` for one column, else ``1 .. nx - 1``."""
    return [0] if grid.nx == 1 else list(range(1, grid.nx))


def task_columns(grid: TileGrid, k: int) -> list[int]:
    """The columns cut task ``k`` reads."""
    return [0] if k == 0 else [k - 1, k]


def owned_columns(grid: TileGrid, k: int) -> list[int]:
    """The columns whose y cuts and cut vertices cut task ``k`` owns."""
    return [0] if k == 0 else ([0, 1] if k == 1 else [k])


def position_task(grid: TileGrid, column: int) -> int:
    """The cut task owning column ``column``'s cut vertices and y strips."""
    return 0 if grid.nx == 1 else max(column, 1)


def tile_cut_tasks(grid: TileGrid, tile: int) -> list[int]:
    """The cut tasks a tile task reads: its column's, and the x cut on its right (whose strips are its own)."""
    ix, _ = grid.ij(tile)
    out = [position_task(grid, ix)]
    if ix + 1 < grid.nx and ix + 1 not in out:
        out.append(ix + 1)
    return out


def _owned_cut_edges(v: np.ndarray, f: np.ndarray, grid: TileGrid, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(edges (e, 2), face counts (e,)) of faces ``f`` lying on the cuts cut task ``k`` owns: the x cut ``k`` (a
    vertical edge on an x cut and a y cut is the x cut's), and the y cuts within its owned columns."""
    from adafit.geometry.weld import cut_edges

    ue, cnt = cut_edges(v, f, grid)
    if len(ue) == 0:
        return ue, cnt
    a, b = v[ue[:, 0]], v[ue[:, 1]]
    on_x = np.zeros(len(ue), dtype=bool)
    mine = np.zeros(len(ue), dtype=bool)
    for i in range(1, grid.nx):
        on = (a[:, 0] == i * grid.size) & (b[:, 0] == i * grid.size)
        on_x |= on
        if i == k:
            mine |= on
    col = np.clip(np.floor(0.5 * (a[:, 0] + b[:, 0]) / grid.size), 0, grid.nx - 1).astype(np.int64)
    mine |= ~on_x & np.isin(col, owned_columns(grid, k))
    return ue[mine], cnt[mine]


def save_arrays(path, **arrays) -> Path:
    """``np.savez`` to ``path`` (``.npz``) atomically: the file appears only when whole."""
    from adafit.data.io import atomic_path

    with atomic_path(path) as tmp:
        np.savez(tmp, **arrays)
    return Path(path)


class CutFigures(NamedTuple):
    """What a cut task measured on the cuts it owns (lengths in input units; module notes).

    section : half the length of the tiles' edges lying on those cuts (one side's worth)
    open_length : the boundary edges left on them after the zipper
    strip_faces, strip_area : the zipper's faces there and their area
    joined : cut vertices the zipper joined
    moved_max : the largest end snap
    rung_max : the widest gap closed
    rung_hist : (len(RUNG_BINS) - 1,) int64, the rungs' lengths in spacings, binned by :data:`RUNG_BINS`
    seconds : the task's time (set by :func:`cut_task`)
    """

    section: float
    open_length: float
    strip_faces: int
    strip_area: float
    joined: int
    moved_max: float
    rung_max: float
    rung_hist: np.ndarray
    seconds: float = 0.0


def join_cut(pieces: dict, grid: TileGrid, k: int, *, tol: float, spacing: float, snap: float | None = None,
             cap: float = 0.0, meet: float = 0.0, fill: float = 0.0) -> tuple[dict, CutFigures]:
    """Cut task ``k`` (module notes) from its columns' :class:`~adafit.geometry.weld.CutPiece` s ``pieces[tile]``
    (every tile of :func:`task_columns` that has faces). Returns (the arrays of its ``cut<k>.npz``, its figures).

    Arrays: ``vkey`` (c,) the owned columns' cut vertices, ``vpos`` (c, 3) their final positions (local frame),
    ``vrep`` (c,) the key each merges into (itself where none); ``skey`` (s, 3) and ``spos`` (s, 3, 3) the owned strip
    faces' vertex keys and positions, ``sown`` (s,) the tile each strip face belongs to.
    """
    from adafit.geometry.support import _face_areas
    from adafit.geometry.weld import _not_degenerate, plan_join

    cols = task_columns(grid, k)
    if any(grid.ij(t)[0] not in cols for t in pieces):
        raise ValueError(f"join_cut {k}: expected pieces of columns {cols} only, got tiles {sorted(pieces)}")
    plan = plan_join(pieces, grid, tol=tol, snap=snap, cap=cap, meet=meet, fill=fill, band=0.5 * fill, edge=spacing)
    tiles = np.asarray(plan.tiles, dtype=np.int64)
    tile_of = np.repeat(tiles, np.diff(plan.start)) if len(tiles) else np.zeros(0, dtype=np.int64)
    local = np.concatenate(plan.ids) if plan.ids else np.zeros(0, dtype=np.int64)
    key = (tile_of << KEY_SHIFT) | local
    own_cols = owned_columns(grid, k)
    mine = np.isin(tile_of % grid.nx, own_cols)
    groups = plan.groups or []
    own_group = np.asarray([(g.axis == 1 and g.column in own_cols) or (g.axis == 0 and g.index == k)
                            for g in groups], dtype=bool)
    sel = own_group[plan.strip_group] if len(plan.strips) else np.zeros(0, dtype=bool)
    sf = plan.strips[sel]
    arrays = {"vkey": key[mine], "vpos": plan.positions[mine], "vrep": key[plan.rep][mine],
              "skey": key[sf].reshape(-1, 3), "spos": plan.positions[sf].reshape(-1, 3, 3),
              "sown": plan.strip_tile[sel]}
    # figures over the owned cuts: every face touching them is in this task (module notes)
    v = plan.positions
    cutf = (np.vstack([pieces[t].faces + plan.start[i] for i, t in enumerate(plan.tiles)])
            if plan.tiles else np.zeros((0, 3), dtype=np.int64))
    cf = plan.rep[cutf]
    ue, _ = _owned_cut_edges(v, cf, grid, k)
    section = 0.5 * float(np.linalg.norm(v[ue[:, 1]] - v[ue[:, 0]], axis=1).sum()) if len(ue) else 0.0
    ue, cnt = _owned_cut_edges(v, np.vstack([cf[_not_degenerate(cf)], plan.strips]), grid, k)
    open_ = float(np.linalg.norm(v[ue[:, 1]] - v[ue[:, 0]], axis=1)[cnt == 1].sum()) if len(ue) else 0.0
    owned = [g for g, o in zip(groups, own_group) if o]
    rungs = np.concatenate([g.rungs for g in owned]) if owned else np.zeros(0)
    hist = np.histogram(rungs / spacing, bins=RUNG_BINS)[0] if len(rungs) else np.zeros(len(RUNG_BINS) - 1, np.int64)
    figures = CutFigures(section, open_, len(sf), float(_face_areas(v, sf).sum()) if len(sf) else 0.0,
                         int(sum(g.joined for g in owned)), float(max([g.moved for g in owned], default=0.0)),
                         float(rungs.max()) if len(rungs) else 0.0, hist.astype(np.int64))
    return arrays, figures


def save_cut(path: Path, arrays: dict) -> Path:
    """Write a cut task's arrays atomically."""
    return save_arrays(path, **arrays)


def load_cuts(paths) -> dict:
    """The arrays of several ``cut<k>.npz`` files, concatenated (each key's entries from the file owning it)."""
    parts = []
    for p in paths:
        with np.load(p) as z:
            parts.append({k: z[k] for k in z.files})
    if not parts:
        return {"vkey": np.zeros(0, np.int64), "vpos": np.zeros((0, 3)), "vrep": np.zeros(0, np.int64),
                "skey": np.zeros((0, 3), np.int64), "spos": np.zeros((0, 3, 3)), "sown": np.zeros(0, np.int64)}
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def rung_p99(hists: list[np.ndarray], spacing: float) -> float:
    """The 99th percentile of the rungs from the cut tasks' histograms (upper edge of its bin), input units."""
    if not hists:
        return 0.0
    h = np.sum(hists, axis=0)
    if h.sum() == 0:
        return 0.0
    i = int(np.searchsorted(np.cumsum(h), 0.99 * h.sum()))
    return float(RUNG_BINS[min(i + 1, len(RUNG_BINS) - 1)] * spacing)


class TileMesh(NamedTuple):
    """A tile's final mesh (:func:`final_tile_mesh`, local frame).

    keys : (m,) int64 sorted vertex keys
    vertices : (m, 3) float64 their positions
    faces : (k, 3) int64 indices into ``keys``: the tile's own faces, then its strips
    own : (m,) bool, the tile's own vertices (the others are its neighbours', at the same positions)
    strip_faces : how many of the faces are strips (the last ones)
    """

    keys: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    own: np.ndarray
    strip_faces: int


def final_tile_mesh(tile: int, v: np.ndarray, f: np.ndarray, cuts: dict) -> TileMesh:
    """Tile ``tile``'s final mesh from its clipped mesh (``v`` (n, 3) local frame, ``f`` (k, 3)) and the cut arrays
    ``cuts`` (:func:`load_cuts` of :func:`tile_cut_tasks`): its cut vertices moved to their final positions, merged
    vertices replaced by the key they merge into (faces left degenerate dropped), its strips appended.

    ``own`` (m,) bool marks the tile's own vertices: used by its faces, or one of its cut vertices that merges into
    no other (another tile's strip may use it)."""
    v = np.array(v, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
    vkey, vrep = cuts["vkey"], cuts["vrep"]
    here = (vkey >> KEY_SHIFT) == tile
    ids = (vkey[here] & KEY_MASK).astype(np.int64)
    if len(ids) and ids.max() >= len(v):
        raise ValueError(f"tile {tile}: the cut files name vertex {ids.max()}, the tile has {len(v)}")
    v[ids] = cuts["vpos"][here]
    key_of = keys(tile, np.arange(len(v)))
    key_of[ids] = vrep[here]
    fk = key_of[f]
    good = (fk[:, 0] != fk[:, 1]) & (fk[:, 1] != fk[:, 2]) & (fk[:, 0] != fk[:, 2])
    fk = fk[good]
    mine = cuts["sown"] == tile
    sk = cuts["skey"][mine]
    sp = cuts["spos"][mine]
    # positions by key: the tile's vertices (merged ones sit exactly where their key's vertex is), the strips'
    self_rep = ids[vrep[here] == vkey[here]]
    all_k = np.concatenate([fk.ravel(), sk.ravel(), keys(tile, self_rep)])
    all_p = np.concatenate([v[f[good]].reshape(-1, 3), sp.reshape(-1, 3), v[self_rep]])
    uk, first, inv = np.unique(all_k, return_index=True, return_inverse=True)
    faces = inv.ravel()[: 3 * (len(fk) + len(sk))].reshape(-1, 3)
    own = (uk >> KEY_SHIFT) == tile
    return TileMesh(uk, all_p[first], faces.astype(np.int64), own, len(sk))


# ---------------------------------------------------------------------------------------------------------------
# the tasks

#: A tile's stored result keeps its :class:`~adafit.geometry.weld.CutPiece` under these names.
PIECE_ARRAYS = ("cut_ids", "cut_v", "cut_f")


def piece_arrays(v: np.ndarray, f: np.ndarray, grid: TileGrid, tile: int, band: float) -> dict:
    """The arrays of a tile's stored result that the cut tasks read: its clipped mesh's
    :class:`~adafit.geometry.weld.CutPiece` with the faces within ``band`` of its sides (``cut_ids``, ``cut_v``,
    ``cut_f``)."""
    from adafit.geometry.weld import cut_piece

    p = cut_piece(v, f, grid, tile, band=band)
    return {"cut_ids": p.ids, "cut_v": p.vertices, "cut_f": p.faces}


def load_piece(path: str):
    """The :class:`~adafit.geometry.weld.CutPiece` kept in a tile's stored result."""
    import json

    from adafit.geometry.weld import CutPiece

    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        return CutPiece(z["cut_ids"], z["cut_v"], z["cut_f"], int(meta["n_vertices"]), int(meta["n_faces"]))


def cut_task(results: dict, grid_dict: dict, k: int, tol: float, cap: float, meet: float, fill: float,
             spacing: float, path: str) -> tuple[str, CutFigures]:
    """Cut task ``k`` on a worker: the pieces read from the tiles' stored results ``results[tile]`` (its columns'
    tiles with faces), :func:`join_cut` (zipper ``tol``, caps up to ``cap`` across, sections meeting within ``meet``, holes
    up to ``fill`` round filled), its arrays written to ``path``. Returns (path, figures); a failure is
    raised as ``RuntimeError`` naming the cut."""
    import time

    t0 = time.perf_counter()
    grid = TileGrid.from_dict(grid_dict)
    try:
        pieces = {int(t): load_piece(p) for t, p in results.items()}
        arrays, figures = join_cut(pieces, grid, k, tol=tol, spacing=spacing, cap=cap, meet=meet, fill=fill)
        save_cut(Path(path), arrays)
        return path, figures._replace(seconds=round(time.perf_counter() - t0, 3))
    except Exception as exc:  # noqa: BLE001  (named once, with the cut)
        cols = task_columns(grid, k)
        raise RuntimeError(f"join of columns {cols}: {type(exc).__name__}: {exc}") from None


def seam_figures(figs: list[CutFigures], grid: TileGrid, spacing: float):
    """The block's :class:`~adafit.geometry.weld.SeamFigures` from its cut tasks' figures (each owns a disjoint
    part of the cuts: sums and maxima; the rungs' p99 from their histograms)."""
    from adafit.geometry.weld import SeamFigures

    section = sum(f.section for f in figs)
    open_ = sum(f.open_length for f in figs)
    cut_line = grid.size * ((grid.nx - 1) * grid.ny + (grid.ny - 1) * grid.nx)
    return SeamFigures(section, open_, open_ / section if section > 0 else 0.0, sum(f.joined for f in figs),
                       max((f.moved_max for f in figs), default=0.0), float(cut_line),
                       sum(f.strip_faces for f in figs), sum(f.strip_area for f in figs),
                       max((f.rung_max for f in figs), default=0.0), rung_p99([f.rung_hist for f in figs], spacing))
