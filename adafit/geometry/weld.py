"""Cutting per-tile meshes to their cores and zippering them along the cuts (pure functions on arrays).

Each tile's mesh is clipped exactly along its interior core sides (:func:`clip_halfplane`: triangles that cross
a cut are split, the new vertices lie exactly on it), so two neighbour tiles' meshes never overlap. Along a cut
the two tiles' open boundaries are then polylines in the same plane, the surface's section there as each tile
reconstructed it (from the same points, so they differ by the two solves' discretisation: centimetres on open
ground, up to a metre or so where a cut crosses a wall or a tree, and in topology where one tile closes a crown
into a bubble that the other joins to its trunk).

:func:`plan_join` zippers them from each tile's cut faces alone (:class:`CutPiece`; :class:`JoinedMesh` then
renumbers the tiles' meshes one at a time, and :func:`weld_tiles` does both in memory; Turk & Levoy's zippering,
in the cut plane). In :func:`zip_plane` each side's boundary edges on the cut are linked into ordered chains
(open, or loops); every vertex lands on the nearest segment of the other side within ``tol``, and a **run** is a
stretch of one chain whose vertices land one after another, going forward, on one chain of the other side (a
loop's landings taken round it). Each run of A, then each run of B over the edges A's runs left, is zippered to
the stretch of the other chain between its first and last landing, extended by that chain's vertices that land
at the run's ends: so a loop meets a loop all round, a loop on one side meets parts of several chains on the
other, and two chains that end together meet at their ends. A run breaks where two consecutive vertices land
farther apart along the other chain than :data:`JUMP_RATIO` times the straight distance between the landings plus
``tol`` (:func:`_jumps`): a ground section passing under a crown that the other tile joins to the ground lands on
both legs of its trunk, and must not take the crown's outline between them. The strip between two stretches is triangulated by
merging both along a common parameter (each vertex's place, or its landing on the other). Its faces lie in the
cut plane and use the two sides' own vertices. With ``meet``, B's zippered vertices within that distance of A's
section move onto it, so the strip is a sliver rather than a curtain (a second sheet along the cut). Corners where
four tiles meet: the cuts across y are zippered first, column by column; each column strip's end rung lies on
the column's x side, so the x cuts then see one chain per column running through the corner, and zippering the
columns closes the corner too.

What the zipper leaves open is closed where it is a hole the cut made: a loop of the cut plane (two sections of
different topology, a bubble one tile has and the other not), or a section that curls back to the data's edge, by
a flat cap in the plane (:func:`cap_loops`), and a small hole across the cut (one tile's trimmed gap that the other
covers up to the cut) by a fan of its own vertices (:func:`fill_holes`, from the faces near the cuts that
:func:`cut_piece` keeps; not at the data's ends along the cut, where a hole is the data's edge). What stays open (data on
one side only, two sections farther apart than ``tol``, a larger hole) is measured by :func:`seam_lengths` and
reported in :class:`SeamFigures`; :func:`doubled_area` measures the share of a mesh that has another sheet within a
given distance along its normal.
"""

from __future__ import annotations

from collections import defaultdict
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from adafit.geometry.support import submesh
from adafit.geometry.tiling import TileGrid

#: A zipper run breaks where two consecutive vertices land on the other chain farther apart along it than this
#: times the straight distance between their landings, plus the zipper's ``tol`` (:func:`_jumps`).
JUMP_RATIO = 3.0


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

    cut_length : length of the tiles' sections with the interior cuts (their edges lying on a cut), the mean of
        the two sides of each cut (a welded cut counts once)
    open_length : length of the boundary edges lying on an interior cut (cracks left after welding)
    open_share : open_length / cut_length
    welded_vertices : cut vertices joined to the other side by the zipper
    moved_max : largest move of a vertex: only where two sections end together (a hole's edge, a corner, the
        block's border), one side's end vertex is moved onto the other's (at most ``snap``)
    cut_line_length : xy length of the interior cuts over the grid, (nx - 1) ny + (ny - 1) nx tile sides
    strip_faces : faces the zipper added (in the cut planes)
    strip_area : their area
    rung_max : longest edge across a strip (the widest gap closed)
    rung_p99 : 99th percentile of the strip's cross edges
    """

    cut_length: float
    open_length: float
    open_share: float
    welded_vertices: int
    moved_max: float
    cut_line_length: float = 0.0
    strip_faces: int = 0
    strip_area: float = 0.0
    rung_max: float = 0.0
    rung_p99: float = 0.0


def boundary_edges(f: np.ndarray) -> np.ndarray:
    """(b, 3) directed boundary edges (u, v, face) of a triangle mesh: edges used by one face only."""
    f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    fid = np.tile(np.arange(len(f)), 3)
    if len(e) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    n = int(f.max()) + 1
    key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])  # one int64 per undirected edge
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    one = cnt[inv.ravel()] == 1
    return np.column_stack([e[one], fid[one]])


def _plane_boundary(v: np.ndarray, f: np.ndarray, axis: int, value: float) -> np.ndarray:
    """(b, 2) directed boundary edges of the faces ``f`` (global ids into ``v``) with both ends on the plane."""
    if len(f) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    on = v[f, axis] == value
    f = f[on.sum(axis=1) >= 2]
    if len(f) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    b = boundary_edges(f)[:, :2]
    keep = (v[b[:, 0], axis] == value) & (v[b[:, 1], axis] == value)
    return b[keep]


def _chains(edges: np.ndarray) -> list[tuple[np.ndarray, bool]]:
    """Directed edges (m, 2) linked into maximal paths through vertices of one edge in and one out:
    [(vertex ids in order, closed)], a closed loop listed once (its first vertex not repeated)."""
    succ: dict[int, list[int]] = defaultdict(list)
    indeg: dict[int, int] = defaultdict(int)
    for u, w in edges.tolist():
        succ[u].append(w)
        indeg[w] += 1

    def simple(x):
        return indeg.get(x, 0) == 1 and len(succ.get(x, ())) == 1

    used: set[tuple[int, int]] = set()
    out = []
    for u in list(succ):
        if simple(u):
            continue
        for w in succ[u]:
            if (u, w) in used:
                continue
            path = [u]
            a, b = u, w
            while True:
                used.add((a, b))
                path.append(b)
                if not simple(b):
                    break
                a, b = b, succ[b][0]
                if (a, b) in used:
                    break
            out.append((np.asarray(path, dtype=np.int64), False))
    for u in list(succ):  # what is left: loops of simple vertices
        w = succ[u][0] if succ[u] else None
        if w is None or (u, w) in used:
            continue
        path = [u]
        a, b = u, w
        while (a, b) not in used:
            used.add((a, b))
            if b == u:
                break
            path.append(b)
            a, b = b, succ[b][0]
        out.append((np.asarray(path, dtype=np.int64), True))
    return out


def _simple_loops(edges: np.ndarray) -> list[np.ndarray]:
    """Directed edges (m, 2) decomposed into simple loops (no vertex twice): a walk along unused edges cuts out a
    loop each time it comes back to a vertex already on it, so boundary loops that touch at a vertex (a bow-tie)
    come out as two. Edges on no loop (open paths) are left out. Returns [vertex ids in order] (first not
    repeated)."""
    succ: dict[int, list[int]] = defaultdict(list)
    for u, w in edges.tolist():
        succ[u].append(w)
    out = []
    for start in list(succ):
        while succ[start]:
            path = [start]
            at = {start: 0}
            cur = start
            while succ[cur]:
                w = succ[cur].pop()
                if w in at:
                    k = at[w]
                    out.append(np.asarray(path[k:], dtype=np.int64))
                    for x in path[k + 1:]:
                        del at[x]
                    path = path[:k + 1]
                    cur = w
                    if len(path) == 1 and not succ[cur]:
                        break
                    continue
                at[w] = len(path)
                path.append(w)
                cur = w
    return [loop for loop in out if len(loop) >= 3]


def _segments(chains, pos):
    """The chains' segments: start (s, 2), end (s, 2) positions, chain id (s,), index in the chain (s,)."""
    a, b, cid, k = [], [], [], []
    for c, (ids, closed) in enumerate(chains):
        ids_ = np.r_[ids, ids[:1]] if closed else ids
        if len(ids_) < 2:
            continue
        p = pos(ids_)
        a.append(p[:-1])
        b.append(p[1:])
        cid.append(np.full(len(ids_) - 1, c))
        k.append(np.arange(len(ids_) - 1))
    if not a:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.vstack(a), np.vstack(b), np.concatenate(cid), np.concatenate(k)


def _nearest_segment(q: np.ndarray, sa: np.ndarray, sb: np.ndarray, k: int = 8):
    """For points q (m, 2): distance to the nearest of the segments sa -> sb (searched among the ``k`` with the
    nearest midpoints), that segment's row and the parameter t in [0, 1] along it."""
    m = len(q)
    if len(sa) == 0 or m == 0:
        return np.full(m, np.inf), np.zeros(m, dtype=np.int64), np.zeros(m)
    mid = 0.5 * (sa + sb)
    kk = min(k, len(sa))
    _, idx = cKDTree(mid).query(q, k=kk)
    idx = np.asarray(idx).reshape(m, kk)
    a, b = sa[idx], sb[idx]
    ab = b - a
    den = np.maximum((ab * ab).sum(-1), 1e-300)
    t = np.clip(((q[:, None, :] - a) * ab).sum(-1) / den, 0.0, 1.0)
    d = np.linalg.norm(a + t[..., None] * ab - q[:, None, :], axis=-1)
    j = d.argmin(axis=1)
    r = np.arange(m)
    return d[r, j], idx[r, j], t[r, j]


def _zipper(a: np.ndarray, b: np.ndarray, pa: np.ndarray, pb: np.ndarray, order_a: np.ndarray | None = None,
            order_b: np.ndarray | None = None) -> tuple[list, list]:
    """Triangulate the strip between chains a (ids, positions pa) and b (pb), both running the same way;
    a's edges are used reversed (its faces hold a_i -> a_i+1), b's as they run. Returns faces and rung lengths.

    With ``order_a`` and ``order_b`` (each vertex's place along a common parameter, non-decreasing: e.g. its
    own index on A and B's vertices' projections onto A) the two sequences are merged by that parameter, which
    stays right however far the chains' shapes differ; without, the shorter next diagonal is taken (the classic
    rule, fine for two close small loops)."""
    faces = []
    rungs = [float(np.linalg.norm(pa[0] - pb[0]))]
    i = j = 0
    n, m = len(a) - 1, len(b) - 1
    while i < n or j < m:
        if order_a is not None:
            take_a = j >= m or (i < n and order_a[i + 1] <= order_b[j + 1])
        else:
            take_a = j >= m or (i < n and np.linalg.norm(pa[i + 1] - pb[j]) <= np.linalg.norm(pa[i] - pb[j + 1]))
        if take_a:
            faces.append((a[i + 1], a[i], b[j]))
            i += 1
        else:
            faces.append((b[j], b[j + 1], a[i]))
            j += 1
        rungs.append(float(np.linalg.norm(pa[i] - pb[j])))
    return faces, rungs


def _runs(n: int, closed: bool, ok: np.ndarray, tc: np.ndarray, tp: np.ndarray, o_len: list, o_closed: list,
          jumps: np.ndarray | None = None):
    """The runs of one chain (``n`` vertices, a loop where ``closed``) onto the other side's chains: each vertex
    ``k`` lands (``ok[k]``) on chain ``tc[k]`` at place ``tp[k]`` (segment index plus fraction). Consecutive
    vertices belong to one run while they land on one chain going forward (a loop's landings taken round it) and
    ``jumps[k]`` (the link from vertex k to the next, :func:`_jumps`) is False.
    Returns [(own indices (r,) in order (a loop's may wrap, and end where they began when the whole loop is one
    run), landings (r,) unwrapped along the target, target chain)] for runs of two or more vertices."""
    if n < 2:
        return []
    nxt = np.arange(1, n + (1 if closed else 0)) % n
    cur = np.arange(len(nxt))
    d = tp[nxt] - tp[cur]
    L = np.asarray(o_len, dtype=np.float64)[tc[cur]]
    loop = np.asarray(o_closed, dtype=bool)[tc[cur]]
    d = np.where(loop, np.mod(d + 0.5 * L, L) - 0.5 * L, d)
    link = ok[cur] & ok[nxt] & (tc[cur] == tc[nxt]) & (d >= -0.5)
    if jumps is not None:
        link &= ~jumps[cur]
    out = []
    if closed and link.all():
        idx = np.r_[np.arange(n), 0]
        par = tp[0] + np.r_[0.0, np.cumsum(d)]
        return [(idx, par, int(tc[0]))]
    if closed:  # start after a break, so that no run wraps past the start
        s0 = int(np.flatnonzero(~link)[0]) + 1
        order = (np.arange(n) + s0) % n
        lk = link[order]  # link of order[k] -> order[k] + 1
        lk = lk[:-1]
    else:
        order = np.arange(n)
        lk = link
    k = 0
    while k < len(order):
        e = k
        while e < len(lk) and lk[e]:
            e += 1
        if e > k:
            idx = order[k:e + 1]
            par = tp[idx[0]] + np.r_[0.0, np.cumsum(d[idx[:-1]])]
            out.append((idx, par, int(tc[idx[0]])))
        k = e + 1
    return out


def _jumps(chains, sa: np.ndarray, sb: np.ndarray, sc: np.ndarray, row: np.ndarray, t: np.ndarray,
           o_chains, slack: float) -> np.ndarray:
    """Per vertex of ``chains`` (concatenated in order): whether its landing and the next vertex's (``row``, ``t``
    on the other side's segments ``sa`` -> ``sb`` of chains ``sc``, :func:`_segments` of ``o_chains``) lie farther
    apart along that chain than ``JUMP_RATIO`` times the straight distance between them plus ``slack``. Such a link
    skips a stretch of the other chain (the two legs of a crown that one tile joins to the ground, landed on by a
    ground chain of the other tile passing under the crown), which must not be zippered to it."""
    seg = np.linalg.norm(sb - sa, axis=1)
    start = np.cumsum(seg) - seg  # each segment's start along all chains, then made per chain
    first = np.r_[0, np.flatnonzero(np.diff(sc)) + 1] if len(sc) else np.zeros(0, dtype=np.int64)
    chain_start = np.zeros(len(o_chains))
    chain_total = np.zeros(len(o_chains))
    if len(sc):
        chain_start[sc[first]] = start[first]
        np.add.at(chain_total, sc, seg)
    arc = start[row] - chain_start[sc[row]] + t * seg[row] if len(row) else np.zeros(0)
    land = sa[row] + t[:, None] * (sb[row] - sa[row]) if len(row) else np.zeros((0, 2))
    o_closed = np.asarray([closed for _, closed in o_chains], dtype=bool)
    out = []
    off = 0
    for ids, closed in chains:
        n = len(ids)
        cur = np.arange(n) + off
        nxt = (np.arange(1, n + 1) % n if closed else np.minimum(np.arange(1, n + 1), n - 1)) + off
        off += n
        if n == 0 or len(row) == 0:
            out.append(np.zeros(n, dtype=bool))
            continue
        c = sc[row[cur]]
        along = np.abs(arc[nxt] - arc[cur])
        along = np.where(o_closed[c], np.minimum(along, chain_total[c] - along), along)
        chord = np.linalg.norm(land[nxt] - land[cur], axis=1)
        out.append((sc[row[nxt]] == c) & (along > JUMP_RATIO * chord + slack))
    return np.concatenate(out) if out else np.zeros(0, dtype=bool)


def _edges_of(idx: np.ndarray) -> np.ndarray:
    """Edge ids (edge k joins vertex k and k + 1, a loop's last edge its last vertex and its first) of a stretch."""
    return np.asarray(idx[:-1], dtype=np.int64)


def _unused_parts(run: np.ndarray, used: np.ndarray) -> list:
    """The parts of a stretch whose edges are all unused (each of two or more vertices)."""
    free = ~used[_edges_of(run)]
    parts, k = [], 0
    while k < len(free):
        if not free[k]:
            k += 1
            continue
        e = k
        while e < len(free) and free[e]:
            e += 1
        parts.append(run[k:e + 1])
        k = e
    return parts


def _place(run: np.ndarray, v0: int) -> int:
    """The first place of vertex ``v0`` in a stretch."""
    return int(np.flatnonzero(run == v0)[0])


def _stretch(p0: float, p1: float, n: int, closed: bool) -> np.ndarray:
    """The vertices of a chain of ``n`` between places ``p0 <= p1`` (unwrapped along a loop, at most once round)."""
    j0, j1 = int(np.floor(p0)), int(np.ceil(p1))
    if closed:
        j1 = min(j1, j0 + n)
        return np.arange(j0, j1 + 1) % n
    return np.arange(max(j0, 0), min(j1, n - 1) + 1)


def _trim(idx: np.ndarray, used: np.ndarray):
    """A stretch with its ends moved off used edges; None where an edge inside it is used."""
    e = _edges_of(idx)
    i0, i1 = 0, len(idx) - 1
    while i0 < i1 and used[e[i0]]:
        i0 += 1
    while i1 > i0 and used[e[i1 - 1]]:
        i1 -= 1
    if used[e[i0:i1]].any():
        return None
    return idx[i0:i1 + 1]


def _extend(idx: np.ndarray, used: np.ndarray, closed: bool, n: int, off: int, ok: np.ndarray, tc: np.ndarray,
            tp: np.ndarray, cx: int, run: np.ndarray, nx: int, xclosed: bool) -> np.ndarray:
    """A stretch ``idx`` of a chain of ``n`` vertices (its landings ``ok``, ``tc``, ``tp`` from row ``off``) grown
    by the vertices before (after) it that land on chain ``cx`` at the start (end) of its stretch ``run``, over
    unused edges."""
    def lands_at(j, end):
        r = off + j
        if not ok[r] or tc[r] != cx:
            return False
        loc = _local(np.asarray([tp[r]], dtype=np.float64), run, nx, xclosed)[0]
        return bool(np.isfinite(loc) and (loc <= 0.5 if end == 0 else loc >= len(run) - 1.5))

    out = list(idx)
    for _ in range(n):
        j = out[0] - 1
        if closed:
            j %= n
        if j < 0 or j in out or used[j] or not lands_at(j, 0):
            break
        out.insert(0, j)
    for _ in range(n):
        j = out[-1] + 1
        if closed:
            j %= n
        if j >= n or j in out or used[out[-1]] or not lands_at(j, 1):
            break
        out.append(j)
    return np.asarray(out, dtype=np.int64)


def _mark(used: np.ndarray, idx: np.ndarray) -> None:
    used[_edges_of(idx)] = True


def _local(land: np.ndarray, run: np.ndarray, n: int, closed: bool) -> np.ndarray:
    """Places ``land`` (k,) on a chain of ``n`` (NaN: none), in the order of the other side's stretch, as places
    along the stretch ``run`` of the chain (NaN where outside it). On a loop the landings are unwrapped as they
    go, so that a stretch that runs all round keeps its places in order across the loop's start."""
    loc = land - float(run[0])
    known = np.isfinite(loc)
    if closed and known.any():
        seq = np.unwrap(loc[known], period=n)
        seq -= n * np.round((np.median(seq) - 0.5 * (len(run) - 1)) / n)
        loc[known] = seq
    return np.where((loc >= -0.5) & (loc <= len(run) - 0.5), loc, np.nan)


def zip_plane(v: np.ndarray, fa: np.ndarray, fb: np.ndarray, axis: int, value: float, tol: float, *,
              max_edge: float | None = None, cap: float = 0.0, meet: float = 0.0, keep: tuple = ()):
    """Zipper faces (k, 3) closing the cut plane ``v[axis] == value`` between side A (faces ``fa``, global ids
    into ``v``, the side below the plane) and side B (``fb``, above); returns (faces, rung lengths, joined
    vertex count, snaps); strip faces with an edge longer than ``max_edge`` are left out. ``snaps`` lists (B vertex, A vertex) pairs at the ends of two chains that end together,
    which the caller moves together (B's onto A's) so that no open rung is left there. See the module notes.

    ``meet``: B's zippered vertices within this of A's section move (in ``v``, in the plane) onto it, so that the
    two sections meet and the strip between them is a sliver rather than a curtain (a vertex on a perpendicular
    cut, at one of the values ``keep`` of the plane's other horizontal axis, keeps that coordinate). ``cap``: loops of the plane left open up to this across are capped (:func:`cap_loops`).
    """
    empty = (np.zeros((0, 3), dtype=np.int64), [], 0, [])
    ea = _plane_boundary(v, fa, axis, value)
    eb = _plane_boundary(v, fb, axis, value)
    if len(ea) == 0 or len(eb) == 0:
        caps = cap_loops(v, np.vstack([fa, fb]), axis, value, cap, ends_within=tol) if cap > 0 else empty[0]
        return caps, [], 0, []
    dims = [d for d in range(3) if d != axis]
    ca = _chains(ea)
    cb = _chains(eb[:, ::-1])  # B's edges reversed: both sides' chains run the same way

    def pos(ids):
        return v[ids][:, dims]

    sa_a, sa_b, sa_c, sa_k = _segments(ca, pos)
    sb_a, sb_b, sb_c, sb_k = _segments(cb, pos)
    # every vertex of each side: nearest segment of the other side
    a_ids = np.concatenate([ids for ids, _ in ca])
    b_ids = np.concatenate([ids for ids, _ in cb])
    da, rowa, ta = _nearest_segment(pos(a_ids), sb_a, sb_b)
    db, rowb, tb = _nearest_segment(pos(b_ids), sa_a, sa_b)
    ok = (da <= tol, db <= tol)
    jumps = (_jumps(ca, sb_a, sb_b, sb_c, rowa, ta, cb, tol), _jumps(cb, sa_a, sa_b, sa_c, rowb, tb, ca, tol))
    tc = (sb_c[rowa] if len(rowa) else rowa, sa_c[rowb] if len(rowb) else rowb)
    tp = (sb_k[rowa] + ta if len(rowa) else ta, sa_k[rowb] + tb if len(rowb) else tb)
    chains = (ca, cb)
    used = tuple([np.zeros(len(ids) - (0 if closed else 1), dtype=bool) for ids, closed in c] for c in chains)
    offs = tuple(np.concatenate([[0], np.cumsum([len(ids) for ids, _ in c])]).astype(np.int64) for c in chains)
    faces, rungs, snaps = [], [], []
    stretches: list[tuple[np.ndarray, np.ndarray]] = []
    joined = 0
    # A's runs first, then B's over the edges they left: a run is a stretch of one side's chain whose vertices
    # land one after another, going forward, on one chain of the other side; that chain's stretch between the
    # run's first and last landing is zippered to it (so a loop on one side may meet parts of several chains on
    # the other, and a loop against a loop closes all round)
    for side in (0, 1):
        other = 1 - side
        o_len = [len(ids) for ids, _ in chains[other]]
        o_closed = [closed for _, closed in chains[other]]
        for cx, (xids, xclosed) in enumerate(chains[side]):
            sl = slice(offs[side][cx], offs[side][cx + 1])
            for run, par, cy in _runs(len(xids), xclosed, ok[side][sl], tc[side][sl], tp[side][sl], o_len, o_closed,
                                      jumps[side][sl]):
                for run_x in _unused_parts(run, used[side][cx]):
                    k0 = _place(run, run_x[0])
                    px = par[k0:k0 + len(run_x)]
                    run_y = _stretch(px[0], px[-1], o_len[cy], o_closed[cy])
                    run_y = _trim(run_y, used[other][cy])
                    if run_y is None:
                        continue
                    # the other side's vertices just beyond the stretch that land at the run's ends join it (a
                    # chain that starts before this one, at the block's border or a hole, is zippered to its end)
                    run_y = _extend(run_y, used[other][cy], o_closed[cy], o_len[cy], offs[other][cy], ok[other],
                                    tc[other], tp[other], cx, run_x, len(xids), xclosed)
                    if len(run_x) < 2 and len(run_y) < 2:
                        continue
                    # the common parameter: the run's own place, and for the other side's vertices their landing
                    # on this chain (where they land within the run; else interpolated), made non-decreasing
                    own = np.arange(len(run_x), dtype=np.float64)
                    osl = offs[other][cy] + run_y
                    land = np.where(ok[other][osl] & (tc[other][osl] == cx), tp[other][osl], np.nan)
                    loc = _local(land, run_x, len(xids), xclosed)
                    known = np.flatnonzero(np.isfinite(loc))
                    if len(known) == 0:
                        lo = np.linspace(0.0, len(run_x) - 1.0, len(run_y))
                    else:
                        lo = np.interp(np.arange(len(run_y)), known, loc[known])
                    lo = np.maximum.accumulate(np.clip(lo, 0.0, len(run_x) - 1.0))
                    ia, ib = (cx, cy) if side == 0 else (cy, cx)
                    ra_, rb_ = (run_x, run_y) if side == 0 else (run_y, run_x)
                    oa, ob = (own, lo) if side == 0 else (lo, own)
                    aa, bb = ca[ia][0][ra_], cb[ib][0][rb_]
                    f, r = _zipper(aa, bb, pos(aa), pos(bb), oa, ob)
                    faces += f
                    rungs += r
                    stretches.append((aa, bb))
                    joined += len(aa) + len(bb)
                    _mark(used[0][ia], ra_)
                    _mark(used[1][ib], rb_)
                    # where both chains end together (a hole's edge, a corner, the block's border), B's end goes
                    # onto A's
                    if not ca[ia][1] and not cb[ib][1]:
                        if ra_[0] == 0 and rb_[0] == 0:
                            snaps.append((int(bb[0]), int(aa[0])))
                        if ra_[-1] == len(ca[ia][0]) - 1 and rb_[-1] == len(cb[ib][0]) - 1:
                            snaps.append((int(bb[-1]), int(aa[-1])))
    if meet > 0 and stretches:
        _meet(v, stretches, dims, meet, keep)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) and max_edge is not None:
        # a strip face with an edge far longer than the gap the pairing allows bridges two parts of a section
        # that do not face each other (a crown's loop on one side, the crown and the ground on the other):
        # it is dropped, and the cut is left open there (counted) rather than closed by a false curtain
        p = v[f]
        long_ = np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).max(axis=1) > max_edge
        f = f[~long_]
    if cap > 0:
        caps = cap_loops(v, np.vstack([fa, fb, f]), axis, value, cap, ends_within=tol)
        f = np.vstack([f, caps])
    return f, rungs, joined, snaps


def _inside(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(k,) bool: points q (k, 2) inside the polygon poly (m, 2) (even-odd rule)."""
    x, y = q[:, 0:1], q[:, 1:2]
    a, b = poly, np.roll(poly, -1, axis=0)
    cross = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return ((cross & (x < xs)).sum(axis=1) % 2) == 1


def _ear_fan(q: np.ndarray, p2: np.ndarray) -> list:
    """Triangles (m - 2) closing the polygon of vertex ids ``q`` (m,) at 2-D places ``p2`` (m, 2), each in the
    polygon's own order (so every polygon edge is used as it runs): ears cut one at a time, convex ones first,
    the shortest closing diagonal first (always a disk, whatever the polygon's shape)."""
    ids = list(range(len(q)))
    area = 0.5 * float(np.sum(p2[:, 0] * np.roll(p2[:, 1], -1) - np.roll(p2[:, 0], -1) * p2[:, 1]))
    sign = 1.0 if area >= 0 else -1.0
    out = []
    while len(ids) > 3:
        k = np.asarray(ids)
        a, b, c = p2[np.roll(k, 1)], p2[k], p2[np.roll(k, -1)]
        turn = sign * ((b[:, 0] - a[:, 0]) * (c[:, 1] - b[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - b[:, 0]))
        score = np.linalg.norm(c - a, axis=1) + np.where(turn > 0, 0.0, 1e300)
        if not np.isfinite(score).any() or score.min() >= 1e300:
            score = np.linalg.norm(c - a, axis=1)
        i = int(np.argmin(score))
        out.append((q[ids[i - 1]], q[ids[i]], q[ids[(i + 1) % len(ids)]]))
        del ids[i]
    out.append((q[ids[0]], q[ids[1]], q[ids[2]]))
    return out


def cap_loops(v: np.ndarray, f: np.ndarray, axis: int, value: float, max_size: float, *,
              ends_within: float = 0.0) -> np.ndarray:
    """Faces (c, 3) closing the holes a join leaves in the cut plane ``v[axis] == value``: every loop of boundary
    edges of ``f`` (global ids into ``v``) lying wholly in the plane, at most ``max_size`` across and holding no
    other such loop (nor held by one), is closed by a flat cap of its own vertices, in the plane, oriented with
    its neighbours (each of its edges used the other way). Such a loop is a crack where the two sides' sections
    differ, or a section one side has and the other not (a bubble on one side only): closed, the join is a
    manifold across the cut there. With ``ends_within`` > 0 an open chain of such edges that curls back (longer than
    twice the distance between its ends) to within that of its start is capped the same way, as if closed by the
    segment between its ends (left open): the section of a part one side has and the other not that reaches the
    data's edge (a crown at the border)."""
    empty = np.zeros((0, 3), dtype=np.int64)
    e = _plane_boundary(v, np.asarray(f, dtype=np.int64).reshape(-1, 3), axis, value)
    if len(e) < 2:
        return empty
    dims = [d for d in range(3) if d != axis]
    loops = _simple_loops(e)
    if ends_within > 0:
        on_loop = {(int(a), int(b)) for lp in loops for a, b in zip(lp, np.roll(lp, -1))}
        rest = np.asarray([ab for ab in e.tolist() if tuple(ab) not in on_loop], dtype=np.int64).reshape(-1, 2)
        for ids, closed in (_chains(rest) if len(rest) else []):
            if closed or len(ids) < 3 or len(set(ids.tolist())) < len(ids):
                continue
            q = v[ids][:, dims]
            gap = float(np.linalg.norm(q[0] - q[-1]))
            if gap <= ends_within and float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()) > 2 * gap:
                loops.append(ids)
    if not loops:
        return empty
    polys = [v[ids][:, dims] for ids in loops]
    size = np.asarray([float(np.linalg.norm(p.max(0) - p.min(0))) for p in polys])
    ok = size <= max_size
    lo = np.asarray([p.min(0) for p in polys])
    hi = np.asarray([p.max(0) for p in polys])
    for i in np.flatnonzero(ok):  # nested loops (a ring's two sides) are left open: one cap each would double
        for j in np.flatnonzero((lo <= hi[i]).all(1) & (hi >= lo[i]).all(1)):
            if j != i and (_inside(polys[j][:1], polys[i])[0] or _inside(polys[i][:1], polys[j])[0]):
                ok[i] = ok[j] = False
    out = []
    for i in np.flatnonzero(ok):
        q = loops[i][::-1]  # the loop's edges used the other way
        out += _ear_fan(q, v[q][:, dims])
    return np.asarray(out, dtype=np.int64).reshape(-1, 3) if out else empty


def _meet(v: np.ndarray, stretches: list, dims: list, meet: float, keep: tuple) -> None:
    """Move (in place) each zippered vertex of side B within ``meet`` of side A's stretch onto its nearest point
    there (in the plane's coordinates ``dims``). Only B's vertices move, as the end snaps do, so that a cut's moves
    stay with the tile right of (above) it (:mod:`pipelines.survey.join`). Vertices whose ``dims[0]`` coordinate is
    one of ``keep`` (on a perpendicular cut) keep it."""
    move: dict[int, np.ndarray] = {}
    for aa, bb in stretches:
        q = v[bb][:, dims]
        if len(aa) >= 2:
            sa, sb = v[aa[:-1]][:, dims], v[aa[1:]][:, dims]
            d, row, t = _nearest_segment(q, sa, sb)
            target = sa[row] + t[:, None] * (sb[row] - sa[row])
        else:
            target = np.repeat(v[aa][:, dims], len(bb), axis=0)
            d = np.linalg.norm(q - target, axis=1)
        for k in np.flatnonzero(d <= meet).tolist():
            move.setdefault(int(bb[k]), target[k])
    if not move:
        return
    ids = np.fromiter(move.keys(), dtype=np.int64, count=len(move))
    new = np.asarray(list(move.values()))
    fixed = np.isin(v[ids, dims[0]], np.asarray(keep, dtype=np.float64)) if len(keep) else np.zeros(len(ids), bool)
    new[fixed, 0] = v[ids[fixed], dims[0]]
    v[ids[:, None], np.asarray(dims)[None, :]] = new


def _snap(v: np.ndarray, snaps: list, limit: float) -> float:
    """Move each (b, a) pair's b onto a (in place) where they are at most ``limit`` apart; the largest move."""
    if not snaps:
        return 0.0
    b, a = np.asarray(snaps, dtype=np.int64).T
    d = np.linalg.norm(v[b] - v[a], axis=1)
    ok = d <= limit
    v[b[ok]] = v[a[ok]]
    return float(d[ok].max()) if ok.any() else 0.0


class CutPiece(NamedTuple):
    """What the join needs of one tile's clipped mesh (:func:`cut_piece`): its cut faces (two or more vertices on
    one of the tile's interior sides) and their vertices; the rest of the mesh stays where it is.

    ids : (c,) int64, those vertices' ids in the tile's mesh, sorted
    vertices : (c, 3) float64, their positions (local frame)
    faces : (k, 3) int64, the cut faces, indices into ``ids``
    n_vertices, n_faces : the tile mesh's sizes
    """

    ids: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    n_vertices: int
    n_faces: int


def cut_piece(vertices: np.ndarray, faces: np.ndarray, grid: TileGrid, tile: int, *, band: float = 0.0) -> CutPiece:
    """The :class:`CutPiece` of tile ``tile``'s mesh clipped to its core (:func:`clip_to_core`, local frame): its
    faces with two or more vertices on an interior side and, with ``band`` > 0, every face with a vertex within
    ``band`` of one (what :func:`fill_holes` sees; a boundary edge of the piece that the mesh's other faces share
    then has both ends farther than ``band`` from the sides)."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    on = np.zeros(len(v), dtype=bool)
    near = np.zeros(len(v), dtype=bool)
    ix, iy = grid.ij(tile)
    local = {"xmin": ix * grid.size, "xmax": (ix + 1) * grid.size, "ymin": iy * grid.size, "ymax": (iy + 1) * grid.size}
    for side in grid.interior_sides(tile):
        axis, _ = SIDES[side]
        on |= v[:, axis] == local[side]
        if band > 0:
            near |= np.abs(v[:, axis] - local[side]) <= band
    keep = (on[f].sum(axis=1) >= 2) | near[f].any(axis=1) if len(f) else np.zeros(0, dtype=bool)
    cf = f[keep]
    ids = np.unique(cf)
    return CutPiece(ids, v[ids], np.searchsorted(ids, cf).reshape(-1, 3), len(v), len(f))


def fill_holes(v: np.ndarray, f: np.ndarray, grid: TileGrid, fill: float, band: float, groups: list, *,
               edge: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Faces closing the holes a join leaves at its cuts: every loop of boundary edges of ``f`` (the pieces' faces
    and the strips, ids into ``v``, local frame) with a vertex on a cut, at most ``fill`` round, all its vertices
    within ``band`` of that cut and farther than ``band`` from every other cut line (so that it is whole in any
    two columns' pieces and lies away from the corners). Such a hole is one tile's trimmed gap that the other tile
    covers up to the cut, a neck of crown the two tiles trim differently: a crack across the cut. Each is closed by a
    fan of its own vertices (ears over the loop's best-fit plane, :func:`_ear_fan`), oriented with its neighbours.
    A loop with a vertex within ``edge`` of the ends of the data along its cut (the extent of the vertices of ``f``
    within ``band`` of it) is the data's edge, not a crack, and is left open.

    Returns (faces (h, 3), their tiles (h,): below a y cut, left of an x cut, their zip groups (h,) among
    ``groups``)."""
    empty = (np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    e = boundary_edges(f)[:, :2]
    xs = [i * grid.size for i in range(1, grid.nx)]
    ys = [j * grid.size for j in range(1, grid.ny)]
    near = np.zeros(len(v), dtype=bool)  # a loop with a vertex farther than band from every cut is never filled
    for c in xs:
        near |= np.abs(v[:, 0] - c) <= band
    for c in ys:
        near |= np.abs(v[:, 1] - c) <= band
    e = e[near[e].all(axis=1)]
    if len(e) < 3:
        return empty
    group_of = {(g.axis, g.column if g.axis == 1 else g.index, g.index): i for i, g in enumerate(groups)}
    held = v[np.unique(f)]
    out, tiles, gids = [], [], []
    for ids in _simple_loops(e):
        p = v[ids]
        if float(np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1).sum()) > fill:
            continue
        near = [(0, i + 1, c) for i, c in enumerate(xs) if (np.abs(p[:, 0] - c) <= band).all()]
        near += [(1, j + 1, c) for j, c in enumerate(ys) if (np.abs(p[:, 1] - c) <= band).all()]
        if len(near) != 1:
            continue
        axis, k, c = near[0]
        if edge > 0:  # the data's ends along this cut: of the vertices held within band of it (the same in a cut task)
            ends = held[np.abs(held[:, axis] - c) <= band, 1 - axis]
            if p[:, 1 - axis].min() - ends.min() <= edge or ends.max() - p[:, 1 - axis].max() <= edge:
                continue
        others = [x for x in xs if x != c] if axis == 0 else xs
        others_y = [y for y in ys if y != c] if axis == 1 else ys
        if any((np.abs(p[:, 0] - x) <= band).any() for x in others) or \
                any((np.abs(p[:, 1] - y) <= band).any() for y in others_y):
            continue
        if not (p[:, axis] == c).any():
            continue
        if axis == 0:
            iy = int(np.clip(np.floor(p[:, 1].mean() / grid.size), 0, grid.ny - 1))
            tile, key = iy * grid.nx + k - 1, (0, k, k)
        else:
            ix = int(np.clip(np.floor(p[:, 0].mean() / grid.size), 0, grid.nx - 1))
            tile, key = (k - 1) * grid.nx + ix, (1, ix, k)
        if key not in group_of:
            continue
        q = ids[::-1]  # the loop's edges used the other way
        pq = v[q] - v[q].mean(axis=0)
        _, _, vt = np.linalg.svd(pq, full_matrices=False)
        tri = _ear_fan(q, pq @ vt[:2].T)
        out += tri
        tiles += [tile] * len(tri)
        gids += [group_of[key]] * len(tri)
    if not out:
        return empty
    return (np.asarray(out, dtype=np.int64).reshape(-1, 3), np.asarray(tiles, dtype=np.int64),
            np.asarray(gids, dtype=np.int64))


class JoinPlan(NamedTuple):
    """The join of a block's tiles, computed from their :class:`CutPiece` s only (:func:`plan_join`).

    tiles : tile ids with faces, in order (the joined mesh lists their vertices and faces in this order, then the
        strips)
    start : (len(tiles) + 1,) int64, where each tile's cut vertices begin in ``positions``
    ids : per tile (same order), the cut vertices' ids in the tile's mesh
    positions : (c, 3) float64, the cut vertices after the end snaps (local frame)
    rep : (c,) int64, the cut vertex each one becomes (cut vertices of two tiles at exactly the same place become
        the first of them)
    strips : (s, 3) int64, the zipper's faces (indices into ``positions``, through ``rep``, none degenerate)
    strip_tile : (s,) int64, the tile below / left of each strip face's cut
    n_vertices : (len(tiles),) int64, each tile mesh's vertex count
    figures : the :class:`SeamFigures`
    strip_group : (s,) int64, the zipper call (index into ``groups``) each strip face came from
    groups : one :class:`ZipGroup` per zipper call (a y cut of one column, or an x cut of whole columns)
    """

    tiles: list
    start: np.ndarray
    ids: list
    positions: np.ndarray
    rep: np.ndarray
    strips: np.ndarray
    strip_tile: np.ndarray
    n_vertices: np.ndarray
    figures: SeamFigures
    strip_group: np.ndarray | None = None
    groups: list | None = None


class ZipGroup(NamedTuple):
    """One zipper call of :func:`plan_join`: ``axis`` 1 for the y cut ``index`` (its row) of column ``column``,
    0 for the x cut ``index`` (whole columns, ``column`` = index); its rung lengths, joined vertices and largest
    end-snap move."""

    axis: int
    column: int
    index: int
    rungs: np.ndarray
    joined: int
    moved: float


def plan_join(pieces: dict, grid: TileGrid, *, tol: float, snap: float | None = None,
              max_edge: float | None = None, cap: float = 0.0, meet: float = 0.0, fill: float = 0.0,
              band: float = 0.0, edge: float = 0.0) -> JoinPlan:
    """Zipper the cuts of a block whose tiles' meshes are clipped to their cores: ``pieces[tile]`` is the tile's
    :class:`CutPiece`. The tiles' meshes are not needed: only their cut faces take part (module notes), so the
    plan of a block of any size fits in memory, and :class:`JoinedMesh` applies it tile by tile.

    tol : largest gap between two tiles' sections that the zipper closes (module notes)
    snap : where two paired chains end together (a hole's edge, a corner, the block's border), B's end vertex is
        moved onto A's when they are at most this far apart (default ``tol / 2``), so that no open rung is left
    cap : loops of the cut plane left open by the zipper, at most this far across, are capped
        (:func:`cap_loops`); 0 caps none
    meet : the upper/right side's section vertices within this of the other's move onto it (:func:`zip_plane`);
        0 moves none
    fill, band : holes the join leaves at a cut, up to ``fill`` round, lying within ``band`` of that cut and
        farther from every other (the pieces must hold the faces within ``band`` of their cuts: :func:`cut_piece`),
        are filled (:func:`fill_holes`); 0 fills none
    edge : a hole with a vertex within this of the data's ends along its cut is the data's edge, not filled
    max_edge : strip faces with a longer edge are dropped (left open); default None keeps them all. On the 1M
        block (results/survey_scale.md) dropping those over 2 tol halved nothing that matters: the boundary left
        on the cuts went from 2.7% to 6.2% of the section while the doubled share along the cuts only went from
        3.8% to 3.2%
    """
    snap = tol / 2 if snap is None else float(snap)
    tiles = [t for t in sorted(pieces) if pieces[t].n_faces]
    sizes = [len(pieces[t].ids) for t in tiles]
    start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    empty = np.zeros((0, 3), dtype=np.int64)
    v = np.vstack([pieces[t].vertices for t in tiles]) if tiles else np.zeros((0, 3))
    cutf = {t: pieces[t].faces + start[i] for i, t in enumerate(tiles)}
    strips, strip_tile, rungs = [], [], []
    groups: list[ZipGroup] = []
    strip_group: list[np.ndarray] = []
    joined = 0
    moved_max = 0.0
    column_strips: dict[int, list] = defaultdict(list)
    x_cuts = tuple(i * grid.size for i in range(1, grid.nx))
    y_cuts = tuple(j * grid.size for j in range(1, grid.ny))
    # cuts across y, column by column (their end rungs join each column's x sides through the corners)
    for ix in range(grid.nx):
        for iy in range(1, grid.ny):
            ta, tb = (iy - 1) * grid.nx + ix, iy * grid.nx + ix
            if ta not in cutf or tb not in cutf:
                continue
            f, r, j, sn = zip_plane(v, cutf[ta], cutf[tb], 1, iy * grid.size, tol, max_edge=max_edge, cap=cap,
                                    meet=meet, keep=x_cuts)
            moved = _snap(v, sn, snap)
            moved_max = max(moved_max, moved)
            strip_group.append(np.full(len(f), len(groups), dtype=np.int64))
            groups.append(ZipGroup(1, ix, iy, np.asarray(r, dtype=np.float64), int(j), moved))
            column_strips[ix].append(f)
            strips.append(f)
            strip_tile.append(np.full(len(f), ta, dtype=np.int64))
            rungs += r
            joined += j
    # cuts across x, whole columns at once
    for ix in range(1, grid.nx):
        def side(col):
            parts = [cutf[t] for t in (iy * grid.nx + col for iy in range(grid.ny)) if t in cutf]
            return np.vstack(parts + column_strips[col]) if parts else empty
        fa, fb = side(ix - 1), side(ix)
        if len(fa) == 0 or len(fb) == 0:
            continue
        f, r, j, sn = zip_plane(v, fa, fb, 0, ix * grid.size, tol, max_edge=max_edge, cap=cap, meet=meet,
                                keep=y_cuts)
        moved = _snap(v, sn, snap)
        moved_max = max(moved_max, moved)
        strip_group.append(np.full(len(f), len(groups), dtype=np.int64))
        groups.append(ZipGroup(0, ix, ix, np.asarray(r, dtype=np.float64), int(j), moved))
        strips.append(f)
        if len(f):  # the tile left of the cut, by the strip's y
            cy = v[f, 1].mean(axis=1)
            iy = np.clip(np.floor(cy / grid.size), 0, grid.ny - 1).astype(np.int64)
            strip_tile.append(iy * grid.nx + ix - 1)
        rungs += r
        joined += j
    sf = np.vstack(strips) if strips else empty
    st = np.concatenate(strip_tile) if strip_tile else np.zeros(0, dtype=np.int64)
    sg = np.concatenate(strip_group) if strip_group else np.zeros(0, dtype=np.int64)
    # cut vertices of two tiles at exactly the same place (the same section point) become one; the zipper's
    # faces between them fall away
    rep = np.arange(len(v), dtype=np.int64)
    if len(v):
        _, first, inv = np.unique(v, axis=0, return_index=True, return_inverse=True)
        rep = first[inv.ravel()].astype(np.int64)
    sf = rep[sf]
    good = _not_degenerate(sf)
    sf, st, sg = sf[good], st[good], sg[good]
    cf = rep[np.vstack(list(cutf.values()))] if cutf else empty
    if fill > 0 and band > 0 and len(cf):
        ff, ft, fg = fill_holes(v, np.vstack([cf[_not_degenerate(cf)], sf]), grid, fill, band, groups, edge=edge)
        sf, st, sg = np.vstack([sf, ff]), np.concatenate([st, ft]), np.concatenate([sg, fg])
    section = seam_section(v, cf, grid)
    _, open_ = seam_lengths(v, np.vstack([cf[_not_degenerate(cf)], sf]), grid)
    cut_line = grid.size * ((grid.nx - 1) * grid.ny + (grid.ny - 1) * grid.nx)
    from adafit.geometry.support import _face_areas

    r = np.asarray(rungs) if rungs else np.zeros(1)
    figures = SeamFigures(section, open_, open_ / section if section > 0 else 0.0, int(joined), moved_max, float(cut_line),
                          len(sf), float(_face_areas(v, sf).sum()) if len(sf) else 0.0, float(r.max()),
                          float(np.quantile(r, 0.99)))
    return JoinPlan(tiles, start, [pieces[t].ids for t in tiles], v, rep, sf, st,
                    np.asarray([pieces[t].n_vertices for t in tiles], dtype=np.int64), figures, sg, groups)


def _not_degenerate(f: np.ndarray) -> np.ndarray:
    return (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])


class JoinedMesh:
    """The joined mesh of a :class:`JoinPlan`, produced tile by tile so that no process holds the block's mesh.

    Its vertices are the tiles' vertices in tile order (each tile's in its own order), the cut vertices at their
    snapped positions, minus those merged into another tile's and any no face uses; its faces are the tiles'
    faces in the same order (renumbered; faces left degenerate by a merge dropped), then the strips. Two passes
    over the tiles' faces: :meth:`count` each tile's faces (any order of tiles), then :meth:`vertices` and
    :meth:`faces` of each tile; :attr:`n_vertices` and :attr:`n_faces` are known between the two (a file header).

    Example (in memory; :func:`weld_tiles`)::

        plan = plan_join({t: cut_piece(v, f, grid, t) for t, (v, f) in meshes.items()}, grid, tol=tol)
        join = JoinedMesh(plan)
        for t in plan.tiles:
            join.count(t, meshes[t][1])
        parts = [join.vertices(t, meshes[t][0]) for t in plan.tiles]
    """

    def __init__(self, plan: JoinPlan):
        self.plan = plan
        self._row = {t: i for i, t in enumerate(plan.tiles)}
        self._old_start = np.concatenate([[0], np.cumsum(plan.n_vertices)]).astype(np.int64)
        tile_of_cut = np.repeat(np.arange(len(plan.tiles)), np.diff(plan.start))
        ids = np.concatenate(plan.ids) if plan.ids else np.zeros(0, dtype=np.int64)
        self._cut_old = self._old_start[tile_of_cut] + ids  # old global id of each cut vertex
        self._used = np.zeros(int(self._old_start[-1]), dtype=bool)
        self._kept_faces = np.zeros(len(plan.tiles), dtype=np.int64)
        self._counted = np.zeros(len(plan.tiles), dtype=bool)
        self._new_start: np.ndarray | None = None
        self._cut_new: np.ndarray | None = None
        self._used[self._cut_old[plan.strips.ravel()]] = True

    def _keys(self, tile: int, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Faces as old global vertex ids (cut vertices as their representative's) and which entries are cut
        vertices (their index into the plan's cut vertices, -1 if not)."""
        i = self._row[tile]
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(f) and (f.min() < 0 or f.max() >= self.plan.n_vertices[i]):
            raise ValueError(f"tile {tile}: expected face indices in [0, {self.plan.n_vertices[i]}), got "
                             f"{f.min()} .. {f.max()}")
        ids = self.plan.ids[i]
        pos = np.searchsorted(ids, f)
        is_cut = pos < len(ids)
        is_cut[is_cut] = ids[pos[is_cut]] == f[is_cut]
        cut = np.where(is_cut, self.plan.start[i] + pos, -1)
        cut[is_cut] = self.plan.rep[cut[is_cut]]
        key = f + self._old_start[i]
        key[is_cut] = self._cut_old[cut[is_cut]]
        return key, cut, i

    def count(self, tile: int, faces: np.ndarray) -> None:
        """First pass: note which vertices tile ``tile``'s faces (its clipped mesh's, as in its :class:`CutPiece`)
        use and how many faces it keeps."""
        key, _, i = self._keys(tile, faces)
        good = _not_degenerate(key)
        self._used[key[good].ravel()] = True
        self._kept_faces[i] = int(good.sum())
        self._counted[i] = True

    def _finish(self) -> None:
        if self._new_start is not None:
            return
        if not self._counted.all():
            missing = [t for t, c in zip(self.plan.tiles, self._counted) if not c]
            raise ValueError(f"JoinedMesh: expected count() for every tile first, missing {missing[:5]}")
        per = np.add.reduceat(self._used, self._old_start[:-1]) if len(self.plan.tiles) else np.zeros(0, np.int64)
        per = np.where(self.plan.n_vertices > 0, per, 0)
        self._new_start = np.concatenate([[0], np.cumsum(per)]).astype(np.int64)
        self._cut_new = np.full(len(self._cut_old), -1, dtype=np.int64)
        for i in range(len(self.plan.tiles)):
            sl = slice(self.plan.start[i], self.plan.start[i + 1])
            if sl.start == sl.stop:
                continue
            used = self._used[self._old_start[i]:self._old_start[i + 1]]
            local_new = np.cumsum(used) - 1
            ids = self.plan.ids[i]
            self._cut_new[sl] = np.where(used[ids], self._new_start[i] + local_new[ids], -1)

    @property
    def n_vertices(self) -> int:
        self._finish()
        return int(self._new_start[-1])

    @property
    def n_faces(self) -> int:
        self._finish()
        return int(self._kept_faces.sum()) + len(self.plan.strips)

    def vertices(self, tile: int, vertices: np.ndarray) -> np.ndarray:
        """Second pass: tile ``tile``'s vertices in the joined mesh (m, 3), in order."""
        self._finish()
        i = self._row[tile]
        v = np.array(vertices, dtype=np.float64).reshape(-1, 3)
        if len(v) != self.plan.n_vertices[i]:
            raise ValueError(f"tile {tile}: expected {self.plan.n_vertices[i]} vertices, got {len(v)}")
        v[self.plan.ids[i]] = self.plan.positions[self.plan.start[i]:self.plan.start[i + 1]]
        return v[self._used[self._old_start[i]:self._old_start[i + 1]]]

    def faces(self, tile: int, faces: np.ndarray) -> np.ndarray:
        """Second pass: tile ``tile``'s faces in the joined mesh's vertex ids (k, 3)."""
        self._finish()
        key, cut, i = self._keys(tile, faces)
        good = _not_degenerate(key)
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)[good]
        cut = cut[good]
        local_new = np.cumsum(self._used[self._old_start[i]:self._old_start[i + 1]]) - 1
        out = self._new_start[i] + local_new[f]
        is_cut = cut >= 0
        out[is_cut] = self._cut_new[cut[is_cut]]
        return out

    def cut_vertices(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids (c,) sorted, positions (c, 3) local frame) of the cut vertices in the joined mesh: the only vertices
        a tile's faces or the strips can share with another tile."""
        self._finish()
        keep = self._cut_new >= 0
        ids = self._cut_new[keep]
        order = np.argsort(ids)
        return ids[order], self.plan.positions[keep][order]

    def strip_faces(self) -> np.ndarray:
        """The zipper's faces (s, 3) in the joined mesh's vertex ids (they come after every tile's faces)."""
        self._finish()
        return self._cut_new[self.plan.strips].reshape(-1, 3)


def weld_tiles(meshes: dict, grid: TileGrid, *, tol: float, snap: float | None = None,
               max_edge: float | None = None, cap: float = 0.0, meet: float = 0.0, fill: float = 0.0,
               band: float = 0.0, edge: float = 0.0):
    """Join per-tile meshes clipped to their cores (:func:`clip_to_core`, local frame) in memory:
    ``meshes[tile] = (v, f)``; :func:`plan_join` and :class:`JoinedMesh` (which a block too large to hold uses
    tile by tile), with their ``tol``, ``snap`` and ``max_edge``.

    Returns (vertices, faces, tile_of_face, SeamFigures), vertices in the local frame; the zipper's faces have
    the tile below / left of their cut in ``tile_of_face``.
    """
    pieces = {t: cut_piece(v, f, grid, t, band=band) for t, (v, f) in meshes.items()}
    plan = plan_join(pieces, grid, tol=tol, snap=snap, max_edge=max_edge, cap=cap, meet=meet, fill=fill, band=band,
                     edge=edge)
    join = JoinedMesh(plan)
    for t in plan.tiles:
        join.count(t, meshes[t][1])
    vs = [join.vertices(t, meshes[t][0]) for t in plan.tiles]
    fs = [join.faces(t, meshes[t][1]) for t in plan.tiles]
    tf = [np.full(len(f), t, dtype=np.int64) for t, f in zip(plan.tiles, fs)]
    v = np.vstack(vs) if vs else np.zeros((0, 3))
    faces = np.vstack(fs + [join.strip_faces()]) if fs else np.zeros((0, 3), dtype=np.int64)
    tile_face = np.concatenate(tf + [plan.strip_tile]) if tf else np.zeros(0, dtype=np.int64)
    return v, faces, tile_face, plan.figures


def cut_edges(v: np.ndarray, f: np.ndarray, grid: TileGrid) -> tuple[np.ndarray, np.ndarray]:
    """(unique edges (e, 2) lying on an interior cut, their face counts (e,)) of faces ``f``."""
    if len(f) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    planes = [(0, i * grid.size) for i in range(1, grid.nx)] + [(1, j * grid.size) for j in range(1, grid.ny)]
    on_v = np.zeros(len(v), dtype=bool)  # vertices on any cut, then the faces with two of them (memory: no v[f])
    for axis, c in planes:
        on_v |= v[:, axis] == c
    f = f[on_v[f].sum(axis=1) >= 2]
    on_any = np.zeros(len(f), dtype=bool)
    for axis, c in planes:
        on_any |= (v[f, axis] == c).sum(axis=1) >= 2
    f = f[on_any]
    if len(f) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    ue, cnt = np.unique(e, axis=0, return_counts=True)
    a, b = v[ue[:, 0]], v[ue[:, 1]]
    on = np.zeros(len(ue), dtype=bool)
    for axis, c in planes:
        on |= (a[:, axis] == c) & (b[:, axis] == c)
    return ue[on], cnt[on]


def seam_section(v: np.ndarray, f: np.ndarray, grid: TileGrid) -> float:
    """Length of the tiles' sections with the interior cuts, one side's worth: half the length of the edges of
    the tile faces ``f`` (before welding) that lie on a cut, each side's edge counted once."""
    ue, _ = cut_edges(v, f, grid)
    return 0.5 * float(np.linalg.norm(v[ue[:, 1]] - v[ue[:, 0]], axis=1).sum()) if len(ue) else 0.0


def seam_lengths(v: np.ndarray, f: np.ndarray, grid: TileGrid) -> tuple[float, float]:
    """(cut_length, open_length) of a mesh in the grid's local frame: the length of its edges lying on an interior
    cut (x = i * size or y = j * size, 0 < i < nx, 0 < j < ny), and of those that are boundary edges."""
    ue, cnt = cut_edges(v, np.asarray(f, dtype=np.int64).reshape(-1, 3), grid)
    if len(ue) == 0:
        return 0.0, 0.0
    length = np.linalg.norm(v[ue[:, 1]] - v[ue[:, 0]], axis=1)
    return float(length.sum()), float(length[cnt == 1].sum())


def doubled_area(v: np.ndarray, f: np.ndarray, distance: float, *, samples: int = 200_000, seed: int = 0,
                 where=None) -> tuple[float, int]:
    """Share of a mesh's area with another sheet of the same mesh within ``distance`` along its normal: area-
    weighted random samples, each casting a ray both ways along its face's normal; a hit on a face that shares
    no vertex with the sample's face, farther than ``distance / 20`` and within ``distance``, makes the sample
    doubled. ``where``: optional (f,) bool, the faces to sample (e.g. those near the cuts); every face can be hit.
    Returns (share, samples used)."""
    from adafit.geometry.support import _face_areas

    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
    area = _face_areas(v, f)
    pick = area > 0 if where is None else (np.asarray(where) & (area > 0))
    if not pick.any():
        return 0.0, 0
    rng = np.random.default_rng(seed)
    cand = np.flatnonzero(pick)
    w = area[cand] / area[cand].sum()
    src = cand[rng.choice(len(cand), size=samples, p=w)]
    r1, r2 = rng.random((2, samples))
    s1 = np.sqrt(r1)
    tri = v[f[src]]
    p = (1 - s1)[:, None] * tri[:, 0] + (s1 * (1 - r2))[:, None] * tri[:, 1] + (s1 * r2)[:, None] * tri[:, 2]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    # candidate faces: bounding spheres meeting the ray's reach; faces binned by their sphere's radius (quantiles),
    # each bin in its own tree searched as far as its largest radius needs
    cen = v[f].mean(axis=1)
    rad = np.linalg.norm(v[f] - cen[:, None, :], axis=2).max(axis=1)
    edges = np.unique(np.quantile(rad, [0.5, 0.9, 0.99, 0.999]))
    bins = np.searchsorted(edges, rad)
    doubled = np.zeros(samples, dtype=bool)
    eps = distance / 20.0
    for b in range(len(edges) + 1):
        gid = np.flatnonzero(bins == b)
        if len(gid) == 0:
            continue
        tree = cKDTree(cen[gid])
        reach = distance + float(rad[gid].max())
        for s0 in range(0, samples, 20_000):
            sl = slice(s0, min(samples, s0 + 20_000))
            pairs = cKDTree(p[sl]).sparse_distance_matrix(tree, reach, output_type="ndarray")
            if len(pairs) == 0:
                continue
            qi = sl.start + pairs["i"].astype(np.int64)
            fi = gid[pairs["j"]]
            # a face the ray meets within ``distance`` has its bounding sphere across the ray's line, its centre at
            # most rad from the line and at most distance + rad along it: the rest cannot be hit
            dc = cen[fi] - p[qi]
            along = (dc * nrm[qi]).sum(axis=1)
            r_f = rad[fi] * (1.0 + 1e-9) + 1e-12
            near = ((dc * dc).sum(axis=1) - along * along <= r_f * r_f) & (np.abs(along) <= distance + r_f)
            qi, fi = qi[near], fi[near]
            share = (f[fi][:, :, None] == f[src[qi]][:, None, :]).any(axis=(1, 2))
            qi, fi = qi[~share], fi[~share]
            if len(qi) == 0:
                continue
            t = _ray_hit(p[qi], nrm[qi], v[f[fi]])
            hit = np.isfinite(t) & (np.abs(t) > eps) & (np.abs(t) <= distance)
            doubled[qi[hit]] = True
    return float(doubled.mean()), int(samples)


def _ray_hit(o: np.ndarray, d: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Signed distance along the line o + t d to triangle tri (m, 3, 3) (Moller-Trumbore), inf where it misses."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pv = np.cross(d, e2)
    det = (e1 * pv).sum(1)
    ok = np.abs(det) > 1e-12 * np.maximum((e1 * e1).sum(1), 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o - tri[:, 0]
    u = (tv * pv).sum(1) * inv
    qv = np.cross(tv, e1)
    w = (d * qv).sum(1) * inv
    t = (e2 * qv).sum(1) * inv
    inside = ok & (u >= 0) & (w >= 0) & (u + w <= 1)
    return np.where(inside, t, np.inf)
