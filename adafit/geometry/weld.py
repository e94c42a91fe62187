"""Cutting per-tile meshes to their cores and welding them along the cuts (pure functions on arrays).

Each tile's mesh is clipped exactly along its interior core sides (:func:`clip_halfplane`: triangles that cross
a cut are split, the new vertices lie exactly on it), so two neighbour tiles' meshes never overlap. Along a cut
the two tiles' boundary polylines are then two nearly equal curves in the cut plane (both are the surface's
section there, reconstructed from the same points). :func:`weld_tiles` zips them: every boundary vertex of one
side within ``tol`` of the other side's polyline is moved onto it and the other side's edge is split there
(T-junctions resolved both ways), so both sides end up with the same vertex sequence, and equal positions are
merged. What is left open (the sides disagree by more than ``tol``, or there is data on one side only) is
counted in :class:`SeamFigures`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from adafit.geometry.support import submesh
from adafit.geometry.tiling import TileGrid


def clip_halfplane(vertices: np.ndarray, faces: np.ndarray, axis: int, value: float, *, keep_below: bool,
                   eps: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The part of a mesh with ``v[axis] <= value`` (``keep_below``) or ``>= value``; faces crossing the plane
    are split, the new vertices (one per crossing edge, shared) lie exactly on it. Vertices within ``eps`` of
    the plane are moved onto it first. A face lying in the plane is kept on the below side only."""
    v = np.array(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return v[:0], f[:0]
    s = v[:, axis] - value
    on = np.abs(s) <= eps
    s[on] = 0.0
    v[on, axis] = value
    if not keep_below:
        s = -s
    sf = s[f]
    face_in = (sf <= 0).all(axis=1)
    face_out = (sf >= 0).all(axis=1) & ~face_in
    if not keep_below:  # a face in the plane goes to the below side
        flat = (sf == 0).all(axis=1)
        face_in &= ~flat
    mixed = np.flatnonzero(~face_in & ~face_out)
    new_faces = [f[face_in]]
    if len(mixed):
        mf = f[mixed]
        a = mf.ravel()
        b = np.roll(mf, -1, axis=1).ravel()
        cross = s[a] * s[b] < 0
        ea, eb = np.minimum(a[cross], b[cross]), np.maximum(a[cross], b[cross])
        keys, inv = np.unique(ea * len(v) + eb, return_inverse=True)
        ua, ub = keys // len(v), keys % len(v)
        t = s[ua] / (s[ua] - s[ub])
        p = v[ua] + t[:, None] * (v[ub] - v[ua])
        p[:, axis] = value
        new_index = {int(k): len(v) + i for i, k in enumerate(keys)}
        v = np.vstack([v, p])
        tris = []
        for tri in mf.tolist():
            poly = []
            for k in range(3):
                i, j = tri[k], tri[(k + 1) % 3]
                if s[i] <= 0:
                    poly.append(i)
                if s[i] * s[j] < 0:
                    poly.append(new_index[min(i, j) * (len(s)) + max(i, j)])
            for k in range(1, len(poly) - 1):
                tris.append((poly[0], poly[k], poly[k + 1]))
        if tris:
            new_faces.append(np.asarray(tris, dtype=np.int64))
        del inv
    f2 = np.concatenate(new_faces) if new_faces else f[:0]
    keep = np.ones(len(f2), dtype=bool)
    sv, sf2, _ = submesh(v, f2, keep)
    return sv, sf2


SIDES = {"xmin": (0, False), "xmax": (0, True), "ymin": (1, False), "ymax": (1, True)}


def clip_to_core(vertices: np.ndarray, faces: np.ndarray, grid: TileGrid, tile: int, *, local: bool = True,
                 eps: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The mesh clipped to the tile's core along its interior sides (outer sides stay open). ``local``: the
    vertices are relative to the grid origin (x - x0, y - y0), as :func:`weld_tiles` takes them."""
    v, f = vertices, faces
    eps = grid_eps(grid) if eps is None else eps
    ix, iy = grid.ij(tile)
    local_values = {"xmin": ix * grid.size, "xmax": (ix + 1) * grid.size,
                    "ymin": iy * grid.size, "ymax": (iy + 1) * grid.size}
    for side, value in grid.interior_sides(tile).items():
        axis, below = SIDES[side]
        if local:  # the same float the weld uses for the cut (i * size), not origin + i * size - origin
            value = local_values[side]
        v, f = clip_halfplane(v, f, axis, value, keep_below=below, eps=eps)
    return v, f


def grid_eps(grid: TileGrid) -> float:
    """Distance under which a vertex counts as on a cut, in the grid's local frame."""
    return 1e-9 * grid.size * max(grid.nx, grid.ny)


class SeamFigures(NamedTuple):
    """Seam figures of a welded block (lengths in input units).

    cut_length : length of the mesh's section with the interior cuts (edges lying on a cut, open or welded)
    open_length : length of the boundary edges lying on an interior cut (cracks left after welding)
    open_share : open_length / cut_length
    welded_vertices : cut vertices merged with a vertex of the neighbour tile
    moved_max : largest move of a vertex onto the other side's polyline
    """

    cut_length: float
    open_length: float
    open_share: float
    welded_vertices: int
    moved_max: float


def _boundary_edges(f: np.ndarray) -> np.ndarray:
    """(b, 3) directed boundary edges (u, v, face) of a triangle mesh: edges used by one face only."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    fid = np.tile(np.arange(len(f)), 3)
    key = np.sort(e, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    one = cnt[inv.ravel()] == 1
    return np.column_stack([e[one], fid[one]])


def _project(pts: np.ndarray, verts: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each point (m, d), the nearest point on the segments ``verts[edges]`` (edges (b, 2)), using the
    segments at the 4 nearest segment vertices: (distance (m,), segment row (m,), parameter t (m,))."""
    used = np.unique(edges)
    tree = cKDTree(verts[used])
    kk = min(4, len(used))
    _, near = tree.query(pts, k=kk)
    near = used[np.asarray(near).reshape(len(pts), kk)]
    order = np.argsort(edges.ravel(), kind="stable")
    flat = edges.ravel()[order]
    starts = np.searchsorted(flat, near)
    ends = np.searchsorted(flat, near, side="right")
    best_d = np.full(len(pts), np.inf)
    best_e = np.zeros(len(pts), dtype=np.int64)
    best_t = np.zeros(len(pts))
    width = int((ends - starts).max()) if len(pts) else 0
    for k in range(kk):
        for w in range(width):
            ok = starts[:, k] + w < ends[:, k]
            if not ok.any():
                continue
            rows = np.flatnonzero(ok)
            seg = order[starts[rows, k] + w] // 2
            a, b = verts[edges[seg, 0]], verts[edges[seg, 1]]
            ab = b - a
            den = np.maximum((ab * ab).sum(1), 1e-300)
            t = np.clip(((pts[rows] - a) * ab).sum(1) / den, 0.0, 1.0)
            d = np.linalg.norm(a + t[:, None] * ab - pts[rows], axis=1)
            better = d < best_d[rows]
            r = rows[better]
            best_d[r], best_e[r], best_t[r] = d[better], seg[better], t[better]
    return best_d, best_e, best_t


def _split_edges(v: np.ndarray, f: np.ndarray, bedges: np.ndarray, splits: dict) -> tuple[np.ndarray, np.ndarray]:
    """Insert points into boundary edges: ``splits[row] = [(t, xyz), ...]`` for rows of ``bedges`` (u, v, face);
    each split edge's face becomes a fan. Returns the new vertices and faces."""
    if not splits:
        return v, f
    new_v = [v]
    n = len(v)
    drop = []
    add = []
    for row, pts in splits.items():
        u, w_, fi = (int(x) for x in bedges[row])
        tri = f[fi].tolist()
        k = tri.index(u)
        assert tri[(k + 1) % 3] == w_
        apex = tri[(k + 2) % 3]
        pts = sorted(pts, key=lambda p: p[0])
        ids = []
        for _, xyz in pts:
            ids.append(n)
            new_v.append(np.asarray(xyz, dtype=np.float64)[None])
            n += 1
        chain = [u, *ids, w_]
        drop.append(fi)
        add += [(chain[i], chain[i + 1], apex) for i in range(len(chain) - 1)]
    keep = np.ones(len(f), dtype=bool)
    keep[drop] = False
    return np.vstack(new_v), np.vstack([f[keep], np.asarray(add, dtype=np.int64)])


def _on_plane_edges(v: np.ndarray, bedges: np.ndarray, axis: int, value: float) -> np.ndarray:
    """Rows of ``bedges`` whose two ends lie exactly on the plane ``v[axis] == value``."""
    return np.flatnonzero((v[bedges[:, 0], axis] == value) & (v[bedges[:, 1], axis] == value))


def _zip_pair(va, fa, vb, fb, axis: int, value: float, tol: float, snap: float):
    """Weld tile meshes A and B along the plane: B's cut vertices onto A's polyline, then A's into B's.
    Returns (va, fa, vb, fb, moved_max)."""
    moved_max = 0.0
    plane_dims = [d for d in range(3) if d != axis]
    # B's cut vertices onto A's polyline (moved there; A's edge split where not at an A vertex)
    ba = _boundary_edges(fa)
    ea_rows = _on_plane_edges(va, ba, axis, value)
    bb = _boundary_edges(fb)
    eb_rows = _on_plane_edges(vb, bb, axis, value)
    if len(ea_rows) == 0 or len(eb_rows) == 0:
        return va, fa, vb, fb, moved_max
    vb_ids = np.unique(bb[eb_rows, :2])
    d, seg, t = _project(vb[vb_ids][:, plane_dims], va[:, plane_dims], ba[ea_rows, :2])
    splits: dict = {}
    vb = vb.copy()
    for i, vid in enumerate(vb_ids.tolist()):
        if d[i] > tol:
            continue
        row = ea_rows[seg[i]]
        a0, a1 = va[ba[row, 0]], va[ba[row, 1]]
        q = a0 + t[i] * (a1 - a0)
        q[axis] = value
        if np.linalg.norm(q - a0) <= snap:
            q = a0.copy()
        elif np.linalg.norm(q - a1) <= snap:
            q = a1.copy()
        else:
            splits.setdefault(int(row), []).append((float(t[i]), q.copy()))
        moved_max = max(moved_max, float(np.linalg.norm(q - vb[vid])))
        vb[vid] = q
    va, fa = _split_edges(va, fa, ba, splits)
    # A's cut vertices (not yet matched by a B vertex) into B's polyline (B's edge split at the A vertex)
    ba = _boundary_edges(fa)
    ea_rows = _on_plane_edges(va, ba, axis, value)
    bb = _boundary_edges(fb)
    eb_rows = _on_plane_edges(vb, bb, axis, value)
    if len(ea_rows) == 0 or len(eb_rows) == 0:
        return va, fa, vb, fb, moved_max
    va_ids = np.unique(ba[ea_rows, :2])
    vb_ids = np.unique(bb[eb_rows, :2])
    # B's cut vertices that already sit on an A vertex (exactly) are matched: they are never moved again
    a_pos = {tuple(va[i]) for i in va_ids.tolist()}
    matched_b = {int(i) for i in vb_ids.tolist() if tuple(vb[i]) in a_pos}
    b_pos = {tuple(vb[i]) for i in vb_ids.tolist()}
    d, seg, t = _project(va[va_ids][:, plane_dims], vb[:, plane_dims], bb[eb_rows, :2])
    splits = {}
    for i, vid in enumerate(va_ids.tolist()):
        p = va[vid]
        if d[i] > tol or tuple(p) in b_pos:
            continue
        row = eb_rows[seg[i]]
        end = 0 if t[i] <= 0 else 1 if t[i] >= 1 else None
        if end is not None:  # the nearest point is a B vertex: take it if it is not matched yet, else split near it
            bid = int(bb[row, end])
            if bid not in matched_b:
                vb[bid] = p
                matched_b.add(bid)
                continue
            t_i = 1e-6 if end == 0 else 1 - 1e-6
        else:
            t_i = float(t[i])
        splits.setdefault(int(row), []).append((t_i, p.copy()))
    vb, fb = _split_edges(vb, fb, bb, splits)
    return va, fa, vb, fb, moved_max


def weld_tiles(meshes: dict, grid: TileGrid, *, tol: float, snap: float | None = None):
    """Join per-tile meshes clipped to their cores (:func:`clip_to_core`, local frame): ``meshes[tile] = (v, f)``.

    tol : largest gap between two tiles' sections that is zipped (e.g. half the data spacing)
    snap : a projection this close to a vertex takes the vertex (default tol / 10)

    Returns (vertices, faces, tile_of_face, SeamFigures), vertices in the local frame.
    """
    snap = tol / 10 if snap is None else snap
    ms = {t: (np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)) for t, (v, f) in meshes.items()}
    moved_max = 0.0
    for t in sorted(ms):
        ix, iy = grid.ij(t)
        for axis, nb in ((0, t + 1 if ix < grid.nx - 1 else None), (1, t + grid.nx if iy < grid.ny - 1 else None)):
            if nb is None or nb not in ms:
                continue
            value = (ix + 1) * grid.size if axis == 0 else (iy + 1) * grid.size
            va, fa = ms[t]
            vb, fb = ms[nb]
            if len(fa) == 0 or len(fb) == 0:
                continue
            va, fa, vb, fb, mm = _zip_pair(va, fa, vb, fb, axis, value, tol, snap)
            moved_max = max(moved_max, mm)
            ms[t], ms[nb] = (va, fa), (vb, fb)
    vs, fs, tf = [], [], []
    n = 0
    for t in sorted(ms):
        v, f = ms[t]
        vs.append(v)
        fs.append(f + n)
        tf.append(np.full(len(f), t, dtype=np.int64))
        n += len(v)
    v = np.vstack(vs) if vs else np.zeros((0, 3))
    f = np.vstack(fs) if fs else np.zeros((0, 3), dtype=np.int64)
    tile_face = np.concatenate(tf) if tf else np.zeros(0, dtype=np.int64)
    uv, inv = np.unique(v, axis=0, return_inverse=True)
    inv = inv.ravel()
    welded = int(len(v) - len(uv))
    f = inv[f]
    good = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f, tile_face = f[good], tile_face[good]
    cut, open_ = seam_lengths(uv, f, grid)
    return uv, f, tile_face, SeamFigures(cut, open_, open_ / cut if cut > 0 else 0.0, welded, moved_max)


def seam_lengths(v: np.ndarray, f: np.ndarray, grid: TileGrid) -> tuple[float, float]:
    """(cut_length, open_length) of a mesh in the grid's local frame: the length of its edges lying on an interior
    cut (x = i * size or y = j * size, 0 < i < nx, 0 < j < ny), and of those that are boundary edges."""
    if len(f) == 0:
        return 0.0, 0.0
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    ue, cnt = np.unique(e, axis=0, return_counts=True)
    a, b = v[ue[:, 0]], v[ue[:, 1]]
    on = np.zeros(len(ue), dtype=bool)
    for axis, n in ((0, grid.nx), (1, grid.ny)):
        for i in range(1, n):
            c = i * grid.size
            on |= (a[:, axis] == c) & (b[:, axis] == c)
    length = np.linalg.norm(b - a, axis=1)
    return float(length[on].sum()), float(length[on & (cnt == 1)].sum())
