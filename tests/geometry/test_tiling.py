"""Tiles of a survey block (adafit/geometry/tiling.py) and the tile store (pipelines/survey/store.py), each checked
against brute force (clipping and welding: tests/geometry/test_weld.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from adafit.geometry.tiling import TileGrid, halo_members, halo_width, plan_grid, tile_of, tiles_holding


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


def test_halo_width():
    assert halo_width(1.0) == pytest.approx(1.5 * (math.sqrt(64) + 4))
    assert halo_width(2.0, k=8, poisson_cells=0, margin=1) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="spacing"):
        halo_width(0.0)


# ---- the tile store ---------------------------------------------------------------------------------------


def test_partition_store_holds_cores_and_halos(tmp_path):
    from pipelines.survey.plan import open_block
    from pipelines.survey.store import load_tile, partition

    p = _cloud(n=4000, seed=3)
    p[::97] = np.nan  # non-finite rows are left out
    block = open_block(p)
    grid = plan_grid(block.lo, block.hi, 1.0, n_points=len(p), budget=700, halo=6.0)
    store = partition(block, grid, tmp_path, {"a": 1}, chunk_size=1000, classes=None)
    finite = np.flatnonzero(np.isfinite(p).all(1))
    seen = []
    for t in range(grid.n_tiles):
        pts, rows = load_tile(store, t)
        assert np.array_equal(np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0])), np.arange(len(pts)))  # by position
        assert np.array_equal(pts, p[rows])
        expect = finite[_brute_halo(p[finite], grid, t)]
        assert np.array_equal(np.sort(rows), expect)
        seen.append(rows[tile_of(pts, grid) == t])
    allrows = np.concatenate(seen)
    assert np.array_equal(np.sort(allrows), finite)  # every kept row in exactly one core
    # the same settings reuse the store, others never do
    assert partition(block, grid, tmp_path, {"a": 1}, chunk_size=1000, classes=None) == store
    assert partition(block, grid, tmp_path, {"a": 2}, chunk_size=1000, classes=None) != store
    other = TileGrid(grid.origin, grid.size, 5.0, grid.nx, grid.ny)
    assert partition(block, other, tmp_path, {"a": 1}, chunk_size=1000, classes=None) != store
