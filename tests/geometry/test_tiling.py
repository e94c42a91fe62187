"""Tiles of a survey block (adafit/geometry/tiling.py), clipping and welding (adafit/geometry/weld.py) and the
tile store (pipelines/tiled.py), each checked against brute force or an analytic truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from adafit.geometry.tiling import TileGrid, halo_members, halo_width, plan_grid, poisson_depth, tile_of, tiles_holding
from adafit.geometry.weld import _boundary_edges, clip_halfplane, seam_lengths, weld_tiles


def _cloud(n=3000, seed=0, side=100.0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, side, (n, 2)) + np.array([500_000.0, 5_400_000.0])
    z = rng.normal(0, 1, n)
    pts = np.column_stack([xy, z])
    # points on the cuts and far outside the planned bounds too
    return pts


def _brute_core(p, grid):
    """(n, tiles) bool: the half-open core rule, border cores open outward, by a loop."""
    out = np.zeros((len(p), grid.n_tiles), dtype=bool)
    for t in range(grid.n_tiles):
        xmin, ymin, xmax, ymax = grid.core_bounds(t, open_border=True)
        for i, (x, y) in enumerate(p[:, :2]):
            out[i, t] = (xmin <= x < xmax or (xmax == math.inf and x >= xmin)) and \
                        (ymin <= y < ymax or (ymax == math.inf and y >= ymin))
    return out


def _brute_halo(p, grid, t):
    xmin, ymin, xmax, ymax = grid.core_bounds(t, open_border=True)
    m = np.zeros(len(p), dtype=bool)
    for i, (x, y) in enumerate(p[:, :2]):
        dx = max(xmin - x, 0.0, x - xmax)
        dy = max(ymin - y, 0.0, y - ymax)
        m[i] = math.sqrt(dx * dx + dy * dy) <= grid.halo
    return m


def test_every_point_in_exactly_one_core():
    p = _cloud()
    grid = plan_grid(p.min(0), p.max(0), 1.0, n_points=len(p), budget=400, halo=3.0)
    assert grid.n_tiles > 4
    # points exactly on interior cuts and outside the grid
    cuts = np.array([[grid.origin[0] + grid.size, grid.origin[1] + 2 * grid.size, 0.0],
                     [grid.origin[0] - 50, grid.origin[1] + 1e9, 0.0],
                     [grid.origin[0] + grid.size * grid.nx + 7, grid.origin[1] - 3, 0.0]])
    p = np.vstack([p, cuts])
    brute = _brute_core(p, grid)
    assert (brute.sum(1) == 1).all()
    assert np.array_equal(tile_of(p, grid), brute.argmax(1))
    # a point on a cut belongs to the tile above / right of it
    assert grid.ij(int(tile_of(cuts[:1], grid)[0])) == (1, 2)


def test_halo_members_match_brute_force():
    p = _cloud(n=1500, seed=1)
    grid = plan_grid(p.min(0), p.max(0), 1.0, n_points=len(p), budget=200, halo=4.5)
    rows, tiles = tiles_holding(p, grid)
    for t in range(grid.n_tiles):
        m = halo_members(p, grid, t)
        assert np.array_equal(m, _brute_halo(p, grid, t))
        assert np.array_equal(np.sort(rows[tiles == t]), np.flatnonzero(m))
    # a halo wider than a tile reaches two tiles away
    wide = TileGrid(grid.origin, grid.size, 1.7 * grid.size, grid.nx, grid.ny)
    rows, tiles = tiles_holding(p, wide)
    for t in range(wide.n_tiles):
        assert np.array_equal(np.sort(rows[tiles == t]), np.flatnonzero(_brute_halo(p, wide, t)))


def test_halo_holds_every_core_points_512_neighbourhood():
    """The derivation's claim on an airborne block: every core point's 512 nearest points (the normals' patch)
    lie in its tile (core + halo), walls, roof edges and trees included."""
    from adafit.data.synthetic_survey import make_points
    from adafit.geometry.support import point_spacing

    pts, _ = make_points(40_000, seed=2)
    s = point_spacing(pts)
    assert 0.6 < s < 0.9  # 4 points per m^2: 8 points within sqrt(8 / (4 pi)) = 0.80 m
    grid = plan_grid(pts.min(0), pts.max(0), s, n_points=len(pts), budget=8000)
    assert grid.halo == pytest.approx(1.5 * s * (8 + 4))
    assert grid.n_tiles >= 4
    _, nn = cKDTree(pts).query(pts, k=512, workers=-1)
    core = tile_of(pts, grid)
    rows, tiles = tiles_holding(pts, grid)
    held = np.zeros((len(pts), grid.n_tiles), dtype=bool)
    held[rows, tiles] = True
    assert held[nn, core[:, None]].all()
    # and a halo of a third of it would not do (the test can fail)
    small = TileGrid(grid.origin, grid.size, grid.halo / 3, grid.nx, grid.ny)
    rows, tiles = tiles_holding(pts, small)
    held = np.zeros((len(pts), grid.n_tiles), dtype=bool)
    held[rows, tiles] = True
    assert not held[nn, core[:, None]].all()


def test_halo_width_and_depth():
    assert halo_width(1.0) == pytest.approx(1.5 * (math.sqrt(64) + 4))
    assert halo_width(2.0, k=8, poisson_cells=0, margin=1) == pytest.approx(2.0)
    assert poisson_depth(280.0, 0.8) == 9  # 350 spacings -> 512 cells
    assert poisson_depth(10.0, 1.0) == 6 and poisson_depth(1e6, 1.0) == 12
    with pytest.raises(ValueError, match="spacing"):
        halo_width(0.0)


# ---- clipping and welding ---------------------------------------------------------------------------------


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


def test_clip_halfplane_splits_exactly():
    v, f = _grid_mesh(21, 11, 0.0, 2.0, 0.0, 1.0, lambda x, y: 0 * x, jitter=0.3)
    below = clip_halfplane(v, f, 0, 0.73, keep_below=True)
    above = clip_halfplane(v, f, 0, 0.73, keep_below=False)
    assert _area(*below) == pytest.approx(0.73, rel=1e-12)
    assert _area(*above) == pytest.approx(2.0 - 0.73, rel=1e-12)
    assert below[0][:, 0].max() == 0.73 and above[0][:, 0].min() == 0.73
    # the new boundary lies on the plane and is as long as the cut
    b = _boundary_edges(below[1])
    on = (below[0][b[:, 0], 0] == 0.73) & (below[0][b[:, 1], 0] == 0.73)
    assert np.linalg.norm(below[0][b[on, 0]] - below[0][b[on, 1]], axis=1).sum() == pytest.approx(1.0)


@pytest.mark.parametrize("res_b", [(13, 17), (31, 40)])
def test_weld_two_different_meshes_of_one_surface(res_b):
    """A and B triangulate the same surface at different resolutions; clipped at the cut and welded, the cut is
    closed (no boundary edge on it) and the area is the surface's."""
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
    assert seams.cut_length > 1.0
    assert seams.moved_max < 0.05
    # watertight along the cut: every edge on x = 1 has two faces
    b = _boundary_edges(f)
    assert not ((v[b[:, 0], 0] == 1.0) & (v[b[:, 1], 0] == 1.0)).any()
    assert set(tile_face.tolist()) == {0, 1}
    # the surface's area (a fine reference mesh), sliver triangles included
    vr, fr = _grid_mesh(400, 400, -0.1, 2.0, 0.0, 1.0, height)
    assert _area(v, f) == pytest.approx(_area(vr, fr), rel=2e-3)


def test_weld_leaves_a_real_gap_open():
    """Sections farther apart than the tolerance are not zipped (the figure reports them)."""
    grid = TileGrid((0.0, 0.0), 1.0, 0.2, 2, 1)
    va, fa = _grid_mesh(11, 11, 0.0, 1.0, 0.0, 1.0, lambda x, y: 0 * x)
    vb, fb = _grid_mesh(11, 11, 1.0, 2.0, 0.0, 1.0, lambda x, y: 0 * x + 0.5)
    _, _, _, seams = weld_tiles({0: (va, fa), 1: (vb, fb)}, grid, tol=0.1)
    assert seams.open_length == pytest.approx(2.0)


def _join(va, fa, vb, fb):
    return np.vstack([va, vb]), np.vstack([fa, fb + len(va)])


# ---- the tile store ---------------------------------------------------------------------------------------


def test_partition_store_holds_cores_and_halos(tmp_path):
    from pipelines.tiled import load_tile, open_block, partition

    p = _cloud(n=4000, seed=3)
    p[::97] = np.nan  # non-finite rows are left out
    block = open_block(p)
    grid = plan_grid(block.lo, block.hi, 1.0, n_points=len(p), budget=700, halo=6.0)
    store = partition(block, grid, tmp_path, {"a": 1}, chunk_size=1000, classes=None)
    finite = np.flatnonzero(np.isfinite(p).all(1))
    seen = []
    for t in range(grid.n_tiles):
        pts, rows = load_tile(store, t)
        assert np.array_equal(rows, np.sort(rows))  # input row order
        assert np.array_equal(pts, p[rows])
        expect = finite[_brute_halo(p[finite], grid, t)]
        assert np.array_equal(rows, expect)
        seen.append(rows[tile_of(pts, grid) == t])
    allrows = np.concatenate(seen)
    assert np.array_equal(np.sort(allrows), finite)  # every kept row in exactly one core
    # the same settings reuse the store, others never do
    assert partition(block, grid, tmp_path, {"a": 1}, chunk_size=1000, classes=None) == store
    assert partition(block, grid, tmp_path, {"a": 2}, chunk_size=1000, classes=None) != store
    other = TileGrid(grid.origin, grid.size, 5.0, grid.nx, grid.ny)
    assert partition(block, other, tmp_path, {"a": 1}, chunk_size=1000, classes=None) != store
