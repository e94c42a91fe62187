"""Clipping per-tile meshes to their cores and zippering them along the cuts (adafit/geometry/weld.py): exact
clips, hand-made meshes of one surface, real Poisson tiles of a bumpy terrain (two tiles and a 2 x 2 corner) and
of a sphere (the cut's section a closed loop), a real gap left open, and the doubled-area figure."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest

from adafit.geometry.tiling import TileGrid
from adafit.geometry.weld import (
    SIDES,
    SeamFigures,
    _snap,
    boundary_edges,
    clip_halfplane,
    clip_to_core,
    doubled_area,
    seam_lengths,
    seam_section,
    weld_tiles,
    zip_plane,
)


def _grid_mesh(nx, ny, x0, x1, y0, y1, f, jitter=0.0, seed=0):
    """A triangulated height field z = f(x, y) on a regular (jittered inside) grid."""
    xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
    X, Y = np.meshgrid(xs, ys)
    if jitter:
        rng = np.random.default_rng(seed)
        inner = np.zeros_like(X, dtype=bool)
        inner[1:-1, 1:-1] = True
        X = X + inner * rng.uniform(-jitter, jitter, X.shape) * (xs[1] - xs[0])
        Y = Y + inner * rng.uniform(-jitter, jitter, Y.shape) * (ys[1] - ys[0])
    v = np.column_stack([X.ravel(), Y.ravel(), f(X.ravel(), Y.ravel())])
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return v, faces


def _area(v, f):
    t = v[f]
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()


def _join(va, fa, vb, fb):
    return np.vstack([va, vb]), np.vstack([fa, fb + len(va)])


def _open_on_cuts(v, f, grid):
    """Boundary edges of the mesh lying on an interior cut (count), by the definition itself."""
    b = boundary_edges(f)
    on = np.zeros(len(b), dtype=bool)
    for axis, n in ((0, grid.nx), (1, grid.ny)):
        for i in range(1, n):
            c = i * grid.size
            on |= (v[b[:, 0], axis] == c) & (v[b[:, 1], axis] == c)
    return int(on.sum())


def _edge_uses(f):
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, cnt = np.unique(e, axis=0, return_counts=True)
    return cnt


def _consistently_oriented(f):
    """Every interior edge is used once in each direction (a consistently oriented manifold)."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    _, cnt = np.unique(e, axis=0, return_counts=True)
    return cnt.max() == 1


def _clip_box(v, f, lo, hi):
    for axis in (0, 1):
        v, f = clip_halfplane(v, f, axis, lo[axis], keep_below=False)
        v, f = clip_halfplane(v, f, axis, hi[axis], keep_below=True)
    return v, f


# ---- exact clips and hand-made meshes --------------------------------------------------------------------


def test_clip_halfplane_splits_exactly():
    v, f = _grid_mesh(21, 11, 0.0, 2.0, 0.0, 1.0, lambda x, y: 0 * x, jitter=0.3)
    below = clip_halfplane(v, f, 0, 0.73, keep_below=True)
    above = clip_halfplane(v, f, 0, 0.73, keep_below=False)
    assert _area(*below) == pytest.approx(0.73, rel=1e-12)
    assert _area(*above) == pytest.approx(2.0 - 0.73, rel=1e-12)
    assert below[0][:, 0].max() == 0.73 and above[0][:, 0].min() == 0.73
    # the new boundary lies on the plane and is as long as the cut
    b = boundary_edges(below[1])
    on = (below[0][b[:, 0], 0] == 0.73) & (below[0][b[:, 1], 0] == 0.73)
    assert np.linalg.norm(below[0][b[on, 0]] - below[0][b[on, 1]], axis=1).sum() == pytest.approx(1.0)


@pytest.mark.parametrize("res_b", [(13, 17), (31, 40)])
def test_weld_two_different_meshes_of_one_surface(res_b):
    """A and B triangulate the same surface at different resolutions; clipped at the cut and welded, the cut is
    closed (no boundary edge on it), the result is one consistently oriented manifold, the area the surface's."""
    height = lambda x, y: 0.2 * x + 0.3 * np.sin(2 * y)
    grid = TileGrid((0.0, 0.0), 1.0, 0.2, 2, 1)
    va, fa = _grid_mesh(23, 29, -0.1, 1.3, 0.0, 1.0, height, jitter=0.3, seed=1)
    vb, fb = _grid_mesh(*res_b, 0.7, 2.0, 0.0, 1.0, height, jitter=0.3, seed=2)
    va, fa = clip_halfplane(va, fa, 0, 1.0, keep_below=True)
    vb, fb = clip_halfplane(vb, fb, 0, 1.0, keep_below=False)
    _, open_a = seam_lengths(*_join(va, fa, vb, fb), grid)
    assert open_a > 1.5  # both sides open before welding
    v, f, tile_face, seams = weld_tiles({0: (va, fa), 1: (vb, fb)}, grid, tol=0.05)
    assert seams.open_length == pytest.approx(0.0, abs=1e-9)
    y = np.linspace(0, 1, 10_001)
    section = np.trapezoid(np.sqrt(1 + (0.6 * np.cos(2 * y)) ** 2), y)  # the curve z = 0.2 + 0.3 sin 2y
    assert seams.cut_length == pytest.approx(section, rel=1e-3)  # the section, one side's worth
    assert seams.cut_line_length == 1.0
    assert _open_on_cuts(v, f, grid) == 0
    assert _edge_uses(f).max() == 2 and _consistently_oriented(f)
    assert set(tile_face.tolist()) == {0, 1}
    # the surface's area (a fine reference mesh), the zipper's slivers included
    vr, fr = _grid_mesh(400, 400, -0.1, 2.0, 0.0, 1.0, height)
    assert _area(v, f) == pytest.approx(_area(vr, fr), rel=2e-3)


def test_weld_closes_a_step_within_tol_and_leaves_a_real_gap_open():
    """Sections farther apart than the tolerance are not zipped (the figure reports them); within it the strip
    between them (a curtain in the cut plane) closes the cut."""
    grid = TileGrid((0.0, 0.0), 1.0, 0.2, 2, 1)
    va, fa = _grid_mesh(11, 11, 0.0, 1.0, 0.0, 1.0, lambda x, y: 0 * x)
    vb, fb = _grid_mesh(11, 11, 1.0, 2.0, 0.0, 1.0, lambda x, y: 0 * x + 0.5)
    _, _, _, seams = weld_tiles({0: (va, fa), 1: (vb, fb)}, grid, tol=0.1)
    assert seams.open_length == pytest.approx(2.0)
    # within the tolerance: closed along the cut, only the two end rungs (at the block's border) left open ...
    v, f, _, seams = weld_tiles({0: (va, fa), 1: (vb, fb)}, grid, tol=0.6)
    assert seams.open_length == pytest.approx(1.0) and _open_on_cuts(v, f, grid) == 2
    assert seams.strip_area == pytest.approx(0.5) and 0.5 <= seams.rung_max <= math.hypot(0.5, 0.1) + 1e-9
    assert seams.moved_max == 0.0 and _consistently_oriented(f)
    # ... which close too where the ends may move that far (B's two end vertices onto A's)
    v, f, _, seams = weld_tiles({0: (va, fa), 1: (vb, fb)}, grid, tol=0.6, snap=0.6)
    assert seams.open_length == pytest.approx(0.0, abs=1e-9) and _open_on_cuts(v, f, grid) == 0
    assert seams.moved_max == pytest.approx(0.5) and _consistently_oriented(f)


def test_sections_within_meet_meet_and_the_strip_is_a_sliver():
    """Two sheets 0.04 apart in z across the cut: zippered as they are the strip is a 0.04 curtain; with ``meet``
    B's section moves onto A's (z = 0 on the cut) and the strip has no area; a vertex on the perpendicular cut
    (a 2 x 2 block's corner) keeps its place along it."""
    grid = TileGrid((0.0, 0.0), 1.0, 0.2, 2, 1)
    va, fa = _grid_mesh(11, 13, 0.0, 1.0, 0.0, 1.0, lambda x, y: 0 * x)
    vb, fb = _grid_mesh(17, 9, 1.0, 2.0, 0.0, 1.0, lambda x, y: 0 * x + 0.04)
    _, _, _, seams = weld_tiles({0: (va, fa), 1: (vb, fb)}, grid, tol=0.1, snap=0.0)
    assert seams.strip_area == pytest.approx(0.04, rel=1e-6)
    v, f, _, seams = weld_tiles({0: (va, fa), 1: (vb, fb)}, grid, tol=0.1, meet=0.05, snap=0.0)
    assert seams.strip_area == pytest.approx(0.0, abs=1e-12) and seams.open_length == pytest.approx(0.0, abs=1e-12)
    on = v[:, 0] == 1.0
    assert np.allclose(v[on, 2], 0.0) and _consistently_oriented(f)
    assert np.allclose(v[~on & (v[:, 0] < 1.0), 2], 0.0) and np.allclose(v[~on & (v[:, 0] > 1.0), 2], 0.04)
    # beyond meet nothing moves
    v, f, _, seams = weld_tiles({0: (va, fa), 1: (vb, fb)}, grid, tol=0.1, meet=0.03, snap=0.0)
    assert seams.strip_area == pytest.approx(0.04, rel=1e-6)
    # a 2 x 2 block of sheets at four heights: the corner vertices stay on both cuts
    grid = TileGrid((0.0, 0.0), 1.0, 0.2, 2, 2)
    meshes = {}
    for t, z in enumerate((0.0, 0.01, 0.02, 0.03)):
        ix, iy = grid.ij(t)
        meshes[t] = _grid_mesh(9 + t, 7 + t, ix, ix + 1.0, iy, iy + 1.0, lambda x, y, z=z: 0 * x + z)
    v, f, _, seams = weld_tiles(meshes, grid, tol=0.1, meet=0.05)
    assert seams.open_length == pytest.approx(0.0, abs=1e-12) and _open_on_cuts(v, f, grid) == 0
    assert ((v[:, 0] == 1.0) & (v[:, 1] == 1.0)).any()  # the corner is still on both cuts
    assert _edge_uses(f).max() == 2 and _consistently_oriented(f)


def _with_hole(v, f, centre, radius):
    """The mesh without its faces whose centroid lies within ``radius`` (xy) of ``centre``; the removed area."""
    c = v[f].mean(axis=1)
    out = np.hypot(c[:, 0] - centre[0], c[:, 1] - centre[1]) > radius
    return f[out], _area(v, f[~out])


def test_a_hole_one_tile_has_at_the_cut_is_filled_and_others_are_not():
    """Tile 0 has a half-disc hole against the cut that tile 1 covers: joined, the hole and the unmatched part of
    tile 1's section are one loop across the cut; filled, the cut is closed and the fill has the hole's area. A hole
    larger than ``fill`` and one at a corner (near two cuts) stay open."""
    flat = lambda x, y: 0 * x
    grid = TileGrid((0.0, 0.0), 1.0, 0.2, 2, 1)
    va, fa = _grid_mesh(41, 41, 0.0, 1.0, 0.0, 1.0, flat)
    vb, fb = _grid_mesh(37, 37, 1.0, 2.0, 0.0, 1.0, flat)
    fa, hole = _with_hole(va, fa, (1.0, 0.5), 0.15)
    meshes = {0: (va, fa), 1: (vb, fb)}
    v, f, _, seams = weld_tiles(meshes, grid, tol=0.05)
    assert seams.open_length == pytest.approx(0.3, abs=0.05)  # tile 1's section across the hole
    v, f, _, seams = weld_tiles(meshes, grid, tol=0.05, fill=2.0, band=0.4)
    assert seams.open_length == pytest.approx(0.0, abs=1e-12) and _open_on_cuts(v, f, grid) == 0
    b = boundary_edges(f)
    assert np.linalg.norm(v[b[:, 1]] - v[b[:, 0]], axis=1).sum() == pytest.approx(6.0)  # the block's border only
    assert _consistently_oriented(f) and _edge_uses(f).max() == 2
    assert _area(v, f) == pytest.approx(2.0, rel=1e-9)  # the fill covers the hole exactly, once
    assert hole == pytest.approx(np.pi * 0.15 ** 2 / 2, rel=0.1)
    # larger than fill: left open
    _, _, _, seams = weld_tiles(meshes, grid, tol=0.05, fill=0.5, band=0.4)
    assert seams.open_length == pytest.approx(0.3, abs=0.05)
    # at a corner of a 2 x 2 block (within band of both cuts): left open
    grid = TileGrid((0.0, 0.0), 1.0, 0.2, 2, 2)
    meshes = {}
    for t in range(4):
        ix, iy = grid.ij(t)
        vt, ft = _grid_mesh(21 + 2 * t, 21 + t, ix, ix + 1.0, iy, iy + 1.0, flat)
        if t == 0:
            ft, _ = _with_hole(vt, ft, (1.0, 0.45), 0.1)  # on the x cut, away from the corner
            ft, _ = _with_hole(vt, ft, (0.9, 0.9), 0.08)  # near the corner
        meshes[t] = (vt, ft)
    v, f, _, seams = weld_tiles(meshes, grid, tol=0.05, fill=2.0, band=0.2)
    b = boundary_edges(f)
    mid = 0.5 * (v[b[:, 0]] + v[b[:, 1]])
    assert (np.hypot(mid[:, 0] - 1.0, mid[:, 1] - 0.45) < 0.12).sum() == 0  # filled
    assert (np.hypot(mid[:, 0] - 0.9, mid[:, 1] - 0.9) < 0.1).sum() > 10  # left open


# ---- real Poisson tiles ----------------------------------------------------------------------------------


def _terrain(x, y):
    return 0.15 * np.sin(3.0 * x) * np.cos(2.5 * y) + 0.05 * x


def _terrain_cloud(n, lo, hi, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(lo, hi, (n, 2))
    z = _terrain(xy[:, 0], xy[:, 1])
    gx = 0.45 * np.cos(3.0 * xy[:, 0]) * np.cos(2.5 * xy[:, 1]) + 0.05
    gy = -0.375 * np.sin(3.0 * xy[:, 0]) * np.sin(2.5 * xy[:, 1])
    nrm = np.column_stack([-gx, -gy, np.ones(n)])
    return np.column_stack([xy, z]), nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _poisson_tiles(pts, nrm, grid, *, depth=7, trim=True):
    """Each tile: Poisson of its core + halo points, trimmed to the data, clipped to its core (local frame)."""
    from adafit.geometry.poisson import poisson_reconstruct
    from adafit.geometry.support import trim_unsupported
    from adafit.geometry.tiling import tiles_holding

    rows, tiles = tiles_holding(pts, grid)
    shift = np.array([grid.origin[0], grid.origin[1], 0.0])
    meshes = {}
    for t in range(grid.n_tiles):
        sel = rows[tiles == t]
        m = poisson_reconstruct(pts[sel], nrm[sel], depth=depth, trim_quantile=0.0, threads=1)
        v, f = m.vertices, m.faces
        if trim:
            tr = trim_unsupported(v, f, pts[sel], factor=2.0)
            v, f = tr.vertices, tr.faces
        meshes[t] = clip_to_core(v - shift, f, grid, t)
    return meshes


def _terrain_area(lo, hi, n=1200):
    """Area of the height field over the box (a fine grid mesh)."""
    v, f = _grid_mesh(n, n, lo[0], hi[0], lo[1], hi[1], _terrain)
    return _area(v, f)


@pytest.mark.parametrize("shape", [(2, 1), (2, 2)])
def test_poisson_tiles_of_a_terrain_weld_without_a_crack(shape):
    """Two overlapping Poisson tiles of a bumpy terrain, and a 2 x 2 block whose four tiles meet at a corner:
    welded, no boundary edge lies on a cut (the corner included), the mesh is a consistently oriented manifold
    along the cuts, and its area over an inner box is the terrain's."""
    nx, ny = shape
    grid = TileGrid((0.0, 0.0), 1.0, 0.3, nx, ny)
    pts, nrm = _terrain_cloud(9000 * nx * ny, (-0.05, -0.05), (nx + 0.05, ny + 0.05), seed=nx + ny)
    meshes = _poisson_tiles(pts, nrm, grid)
    before = sum(seam_lengths(*m, grid)[1] for m in meshes.values())
    assert before > 0.9 * (nx - 1 + ny - 1) * 2  # both sides of every cut open before the weld
    v, f, tile_face, seams = weld_tiles(meshes, grid, tol=0.05)
    assert _open_on_cuts(v, f, grid) == 0
    assert seams.open_length == 0.0
    assert seams.cut_line_length == pytest.approx((nx - 1) * ny + (ny - 1) * nx)
    # the two solves agree to about a cell (1/128 of the 1.6 tile with halo): the strip is a sliver
    assert seams.rung_p99 < 0.02 and seams.rung_max < 0.05 and seams.strip_area < 1e-3 * seams.cut_length
    # along the cuts every edge is used by two faces, in opposite directions
    near = np.zeros(len(f), dtype=bool)
    for axis, n in ((0, nx), (1, ny)):
        for i in range(1, n):
            near |= (np.abs(v[f, axis] - i) < 0.05).any(axis=1)
    sub = f[near]
    e = np.concatenate([sub[:, [0, 1]], sub[:, [1, 2]], sub[:, [2, 0]]])
    _, cnt = np.unique(e, axis=0, return_counts=True)
    assert cnt.max() == 1
    lo, hi = (0.1, 0.1), (nx - 0.1, ny - 0.1)
    assert _area(*_clip_box(v, f, lo, hi)) == pytest.approx(_terrain_area(lo, hi), rel=2e-3)
    assert set(tile_face.tolist()) == set(range(grid.n_tiles))


def test_poisson_tiles_of_a_sphere_weld_into_a_closed_surface():
    """A sphere cut through its centre: each half's section is a closed loop; welded, the two Poisson halves make
    a closed surface (no boundary edge anywhere) with the sphere's area."""
    rng = np.random.default_rng(3)
    p = rng.normal(size=(30_000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    grid = TileGrid((-1.5, -1.5), 1.5, 0.35, 2, 1)  # the cut is x = 0
    meshes = _poisson_tiles(p, p.copy(), grid, depth=6, trim=False)
    for m in meshes.values():  # each half is open at the cut only
        assert len(boundary_edges(m[1])) > 20
    v, f, _, seams = weld_tiles(meshes, grid, tol=0.05)
    assert len(boundary_edges(f)) == 0
    assert _consistently_oriented(f)
    assert seams.open_length == 0.0 and seams.cut_length == pytest.approx(2 * math.pi, rel=0.02)
    assert _area(v, f) == pytest.approx(4 * math.pi, rel=0.01)


# ---- the tile-by-tile join against the join in one array ----------------------------------------------------


def _weld_in_one_array(meshes: dict, grid: TileGrid, *, tol: float, snap: float | None = None,
                       max_edge: float | None = None):
    """The join as first written: every tile's mesh in one vertex array, zippered and merged there (the slow,
    obviously-equal version of the tile-by-tile join)."""
    snap = tol / 2 if snap is None else float(snap)
    tiles = [t for t in sorted(meshes) if len(meshes[t][1])]
    vs, fs, tf, cutf = [], [], [], {}
    n = 0
    for t in tiles:
        v, f = np.asarray(meshes[t][0], dtype=np.float64), np.asarray(meshes[t][1], dtype=np.int64)
        on = np.zeros(len(v), dtype=bool)
        ix, iy = grid.ij(t)
        local = {"xmin": ix * grid.size, "xmax": (ix + 1) * grid.size, "ymin": iy * grid.size, "ymax": (iy + 1) * grid.size}
        for side in grid.interior_sides(t):
            axis, _ = SIDES[side]
            on |= v[:, axis] == local[side]
        cutf[t] = f[on[f].sum(axis=1) >= 2] + n
        vs.append(v)
        fs.append(f + n)
        tf.append(np.full(len(f), t, dtype=np.int64))
        n += len(v)
    v = np.vstack(vs) if vs else np.zeros((0, 3))
    del vs
    strips, strip_tile, rungs = [], [], []
    joined = 0
    moved_max = 0.0
    column_strips: dict[int, list] = defaultdict(list)
    empty = np.zeros((0, 3), dtype=np.int64)
    # cuts across y, column by column (their end rungs join each column's x sides through the corners)
    for ix in range(grid.nx):
        for iy in range(1, grid.ny):
            ta, tb = (iy - 1) * grid.nx + ix, iy * grid.nx + ix
            if ta not in cutf or tb not in cutf:
                continue
            f, r, j, sn = zip_plane(v, cutf[ta], cutf[tb], 1, iy * grid.size, tol, max_edge=max_edge)
            moved_max = max(moved_max, _snap(v, sn, snap))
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
        f, r, j, sn = zip_plane(v, fa, fb, 0, ix * grid.size, tol, max_edge=max_edge)
        moved_max = max(moved_max, _snap(v, sn, snap))
        strips.append(f)
        # the tile left of the cut, by the strip's y
        if len(f):
            cy = v[f, 1].mean(axis=1)
            iy = np.clip(np.floor(cy / grid.size), 0, grid.ny - 1).astype(np.int64)
            strip_tile.append(iy * grid.nx + ix - 1)
        rungs += r
        joined += j
    sf = np.vstack(strips) if strips else empty
    faces = np.vstack(fs + [sf]) if fs else empty
    tile_face = np.concatenate(tf + strip_tile) if tf else np.zeros(0, dtype=np.int64)
    # cut vertices of two tiles at exactly the same place (the same section point) become one; the zipper's
    # faces between them fall away
    cut_v = np.unique(np.concatenate([c.ravel() for c in cutf.values()])) if cutf else np.zeros(0, dtype=np.int64)
    if len(cut_v):
        _, first, inv = np.unique(v[cut_v], axis=0, return_index=True, return_inverse=True)
        rep = cut_v[first][inv.ravel()]
        if (rep != cut_v).any():
            remap = np.arange(len(v))
            remap[cut_v] = rep
            faces = remap[faces]
            sf = remap[sf]
            good = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
            faces, tile_face = faces[good], tile_face[good]
            sf = sf[(sf[:, 0] != sf[:, 1]) & (sf[:, 1] != sf[:, 2]) & (sf[:, 0] != sf[:, 2])]
            used = np.zeros(len(v), dtype=bool)
            used[faces.ravel()] = True
            keep_map = np.cumsum(used) - 1
            v, faces, sf = v[used], keep_map[faces], keep_map[sf]
            cutf = {t: keep_map[remap[c]] for t, c in cutf.items()}
    section = seam_section(v, np.vstack([c for c in cutf.values()]) if cutf else empty, grid)
    _, open_ = seam_lengths(v, faces, grid)
    cut_line = grid.size * ((grid.nx - 1) * grid.ny + (grid.ny - 1) * grid.nx)
    from adafit.geometry.support import _face_areas

    r = np.asarray(rungs) if rungs else np.zeros(1)
    figures = SeamFigures(section, open_, open_ / section if section > 0 else 0.0, int(joined), moved_max, float(cut_line),
                          len(sf), float(_face_areas(v, sf).sum()) if len(sf) else 0.0, float(r.max()),
                          float(np.quantile(r, 0.99)))
    return v, faces, tile_face, figures


@pytest.mark.parametrize("shape,tol,snap", [((2, 2), 0.05, None), ((3, 2), 0.05, None), ((3, 2), 0.3, 0.3)])
def test_tile_by_tile_join_equals_the_join_in_one_array(shape, tol, snap):
    """The join from the tiles' cut pieces only (plan_join + JoinedMesh, as the tiled job runs it) gives exactly the
    mesh of the first version, which held every tile's mesh in one array: same vertices, faces, tiles of faces and
    figures (the 3 x 2 case with a wide snap merges vertices of two tiles)."""
    nx, ny = shape
    grid = TileGrid((0.0, 0.0), 1.0, 0.3, nx, ny)
    pts, nrm = _terrain_cloud(6000 * nx * ny, (-0.05, -0.05), (nx + 0.05, ny + 0.05), seed=nx + ny)
    meshes = _poisson_tiles(pts, nrm, grid, depth=6)
    ref = _weld_in_one_array(meshes, grid, tol=tol, snap=snap)
    got = weld_tiles(meshes, grid, tol=tol, snap=snap)
    for a, b in zip(ref[:3], got[:3]):
        assert a.shape == b.shape and np.array_equal(a, b)
    assert tuple(ref[3]) == tuple(got[3])
    if snap:
        assert len(got[0]) < sum(len(m[0]) for m in meshes.values())  # some cut vertices were merged


# ---- the doubled-area figure -----------------------------------------------------------------------------


def test_doubled_area_finds_a_second_sheet_and_not_a_folded_one():
    flat = lambda x, y: 0 * x
    va, fa = _grid_mesh(41, 41, 0.0, 2.0, 0.0, 2.0, flat)
    # a second sheet 0.1 above one quarter of it: that quarter and the sheet itself are doubled
    vb, fb = _grid_mesh(21, 21, 0.0, 1.0, 0.0, 1.0, lambda x, y: 0 * x + 0.1)
    v, f = _join(va, fa, vb, fb)
    share, n = doubled_area(v, f, 0.2, samples=40_000)
    assert n == 40_000 and share == pytest.approx(2.0 / 5.0, abs=0.01)
    assert doubled_area(v, f, 0.05, samples=20_000)[0] == 0.0  # farther apart than the distance
    # one sheet, bumpy and folded at right angles (a wall on the ground): nothing doubled
    vw, fw = _grid_mesh(41, 11, 0.0, 2.0, 0.0, 0.5, lambda x, y: 0 * x)
    vw = np.column_stack([vw[:, 0], np.full(len(vw), 2.0), vw[:, 1]])  # the wall x in [0, 2], y = 2, z in [0, .5]
    vg, fg = _grid_mesh(41, 41, 0.0, 2.0, 0.0, 2.0, lambda x, y: 0.02 * np.sin(5 * x))
    v, f = _join(vg, fg, vw, fw)
    assert doubled_area(v, f, 0.2, samples=20_000)[0] < 0.002


def _doubled_by_brute_force(v, f, distance, samples, seed=0):
    """doubled_area by its definition: the same samples (the same draws from the same generator), each ray tested
    against every face that shares no vertex with its own, by solving o + t d = a + u (b - a) + w (c - a)."""
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    rng = np.random.default_rng(seed)
    cand = np.flatnonzero(area > 0)
    src = cand[rng.choice(len(cand), size=samples, p=area[cand] / area[cand].sum())]
    r1, r2 = rng.random((2, samples))
    s1 = np.sqrt(r1)
    tri = v[f[src]]
    p = (1 - s1)[:, None] * tri[:, 0] + (s1 * (1 - r2))[:, None] * tri[:, 1] + (s1 * r2)[:, None] * tri[:, 2]
    d = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a, e1, e2 = v[f[:, 0]], v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    doubled = 0
    for i in range(samples):
        other = ~np.isin(f, f[src[i]]).any(axis=1)
        m = np.stack([-np.broadcast_to(d[i], e1.shape), e1, e2], axis=2)[other]  # (k, 3, 3): [t, u, w]
        ok = np.abs(np.linalg.det(m)) > 1e-12
        tuw = np.linalg.solve(m[ok], (p[i] - a[other][ok])[:, :, None])[:, :, 0]
        t, u, w = tuw.T
        inside = (u >= 0) & (w >= 0) & (u + w <= 1) & (np.abs(t) > distance / 20) & (np.abs(t) <= distance)
        doubled += bool(inside.any())
    return doubled / samples


def test_doubled_area_equals_its_definition_on_crossing_sheets():
    # three bumpy sheets at odd angles crossing and running close to each other, and a few large triangles: every
    # face size and direction the candidate search has to keep
    rng = np.random.default_rng(4)
    v, f = _grid_mesh(15, 15, 0.0, 1.0, 0.0, 1.0, lambda x, y: 0.03 * np.sin(7 * x) * np.cos(5 * y), jitter=0.3)
    for k in range(2):
        vb, fb = _grid_mesh(11, 9, -0.2, 1.2, -0.1, 0.9, lambda x, y: 0.02 * np.cos(6 * x + y), jitter=0.3, seed=k)
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)) * [1.0, 1.0, 0.15] + np.eye(3) * 3)
        v, f = _join(v, f, vb @ q.T + rng.uniform(-0.05, 0.1, 3), fb)
    big = rng.uniform(-0.2, 1.2, (6, 3)) * [1, 1, 0.2] + [0, 0, 0.08]
    v, f = _join(v, f, big, np.array([[0, 1, 2], [3, 4, 5]]))
    for distance in (0.06, 0.15):
        got, n = doubled_area(v, f, distance, samples=1500, seed=3)
        assert n == 1500 and 0.02 < got < 0.98  # a real test: some rays hit another sheet and some do not
        assert got == pytest.approx(_doubled_by_brute_force(v, f, distance, 1500, seed=3), abs=1.5 / 1500)


def _revolved(profile, centre, sections=96):
    """The surface of revolution of an (r, z) ``profile`` about the vertical line through ``centre`` (x, y), faces
    turned to face away from the axis."""
    import trimesh

    m = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    t = v[f]
    outward = np.einsum("ij,ij->i", np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), t.mean(axis=1) * [1, 1, 0])
    return v + [centre[0], centre[1], 0.0], (f if outward.sum() > 0 else f[:, ::-1])


def test_a_ground_chain_under_a_crown_is_not_zippered_round_it(monkeypatch):
    """Tile A closes a crown into a bubble above its ground; tile B joins the same crown to the ground by a trunk
    (the two solves differing in topology, as at autzen's trees). A's ground passes under the crown within ``tol``
    of B's trunk on both sides: its run must not jump from one side of the trunk to the other and take B's whole
    crown outline with it (a curtain over the crown's section, A's crown loop then capped over it: a second sheet).
    The crown's outlines meet, and the join's faces cover no more than the gap under the crown."""
    import trimesh

    from adafit.geometry import weld

    grid = TileGrid((0.0, 0.0), 1.0, 0.2, 2, 1)
    c = np.array([1.0, 0.5])
    gv, gf = _grid_mesh(101, 51, 0.0, 2.0, 0.0, 1.0, lambda x, y: 0 * x)
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.2)
    va = np.vstack([gv, np.asarray(ball.vertices) + [c[0], c[1], 0.4]])
    fa = np.vstack([gf, np.asarray(ball.faces) + len(gv)])
    a = np.linspace(-0.5 * np.pi + 0.6, 0.5 * np.pi, 40)
    crown = np.column_stack([0.2 * np.cos(a), 0.4 + 0.2 * np.sin(a)])
    crown[-1, 0] = 0.0
    tv, tf = _revolved(np.vstack([[[0.06, 0.0], [0.05, 0.1], [0.04, 0.2]], crown]), c)
    away = np.linalg.norm(gv[gf].mean(axis=1)[:, :2] - c, axis=1) > 0.07  # B's ground: a hole round the trunk
    vb, fb = np.vstack([gv, tv]), np.vstack([gf[away], tf + len(gv)])
    meshes = {0: clip_to_core(va, fa, grid, 0), 1: clip_to_core(vb, fb, grid, 1)}
    section = math.pi * 0.2 ** 2
    _, f, _, seams = weld_tiles(meshes, grid, tol=0.1, cap=1.0)
    assert seams.strip_area < 0.25 * section
    assert _edge_uses(f).max() == 2
    monkeypatch.setattr(weld, "JUMP_RATIO", 1e9)  # runs that may jump: the curtain and the cap come back
    _, _, _, jumped = weld_tiles(meshes, grid, tol=0.1, cap=1.0)
    assert jumped.strip_area > section


def test_a_part_only_one_tile_has_at_the_data_edge_is_capped_in_the_plane_and_not_filled_along_the_edge():
    """Tile B has a ball cut open by the data's edge (y = 0) where the cut (x = 1) crosses it; tile A has only the
    ground. B's section of the ball is an open arc whose ends lie at the edge 0.12 apart: capped as if closed by
    the segment between them (left open), not left as an open arc; the ball's opening along the data's edge is not
    a crack the cut made, and the fill leaves it open."""
    import trimesh

    grid = TileGrid((0.0, 0.0), 1.0, 0.2, 2, 1)
    gv, gf = _grid_mesh(41, 21, 0.0, 2.0, 0.0, 1.0, lambda x, y: 0 * x)
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    bv, bf = clip_halfplane(np.asarray(ball.vertices) + [1.0, 0.08, 0.5], np.asarray(ball.faces), 1, 0.0,
                            keep_below=False)
    meshes = {0: clip_to_core(gv, gf, grid, 0), 1: clip_to_core(*_join(gv, gf, bv, bf), grid, 1)}

    def open_on_cut(v, f):
        e = boundary_edges(f)[:, :2]
        on = (v[e[:, 0], 0] == 1.0) & (v[e[:, 1], 0] == 1.0)
        return float(np.linalg.norm(v[e[on, 1]] - v[e[on, 0]], axis=1).sum())

    v, f, _, uncapped = weld_tiles(meshes, grid, tol=0.15, cap=0.0)
    arc = open_on_cut(v, f)
    assert arc > 0.3  # the ball's section, minus its part beyond the edge
    v, f, _, capped = weld_tiles(meshes, grid, tol=0.15, cap=1.0)
    ends = 2 * math.sqrt(0.1 ** 2 - 0.08 ** 2)
    assert open_on_cut(v, f) == pytest.approx(ends, rel=0.05)  # only the closing segment
    assert _edge_uses(f).max() == 2 and _consistently_oriented(f)
    segment = 0.1 ** 2 * math.acos(-0.08 / 0.1) + 0.08 * math.sqrt(0.1 ** 2 - 0.08 ** 2)  # the section's area
    assert capped.strip_area - uncapped.strip_area == pytest.approx(segment, rel=0.05)
    _, _, _, filled = weld_tiles(meshes, grid, tol=0.15, cap=1.0, fill=1.0, band=0.5, edge=0.05)
    assert filled.strip_area == pytest.approx(capped.strip_area, rel=1e-9)  # the opening along the edge stays open
