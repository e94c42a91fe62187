"""Two overlapping Poisson tiles of a scene whose cut crosses a tree (a sphere on a stick), a wall and an overhang,
joined by adafit/geometry/weld.py: a manifold across the cut, consistently oriented, with no boundary edge left on
the cut where the data is continuous. One case has the two tiles' solves differ in topology by construction: a
bubble (a floating ball of points) only one tile holds, whose section the other tile lacks."""

from __future__ import annotations

import numpy as np
import pytest

from adafit.geometry.tiling import TileGrid
from adafit.geometry.weld import boundary_edges, weld_tiles
from tests.conftest import box_surface

#: Points per unit area of every surface (about 0.01 apart; the tiles' Poisson cells are 1.6 / 128).
DENSITY = 9000
CELL = 1.6 / 128
GRID = TileGrid((0.0, 0.0), 1.0, 0.3, 2, 1)  # the cut is x = 1


def _ground(rng, n_per_area=DENSITY):
    lo, hi = np.array([-0.05, -0.05]), np.array([2.05, 1.05])
    n = int(n_per_area * np.prod(hi - lo))
    xy = rng.uniform(lo, hi, (n, 2))
    return np.column_stack([xy, 0.02 * np.sin(3 * xy[:, 0])]), np.tile([0.0, 0.0, 1.0], (n, 1))


def _sphere(rng, c, r):
    n = int(DENSITY * 4 * np.pi * r * r)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.asarray(c) + r * d, d


def _cylinder(rng, c, r, z0, z1):
    n = int(DENSITY * 2 * np.pi * r * (z1 - z0))
    a = rng.uniform(0, 2 * np.pi, n)
    d = np.column_stack([np.cos(a), np.sin(a), np.zeros(n)])
    return np.column_stack([c[0] + r * d[:, 0], c[1] + r * d[:, 1], rng.uniform(z0, z1, n)]), d


def _box(rng, lo, hi, *, bottom=True):
    """Points on the faces of an axis-aligned box (the bottom face left out where it stands on the ground)."""
    p, n = box_surface(lo, hi, DENSITY, rng)
    keep = bottom | (n[:, 2] > -0.5)
    return p[keep], n[keep]


def _scene(kind, seed=0):
    rng = np.random.default_rng(seed)
    parts = [_ground(rng)]
    if kind == "tree":
        parts += [_cylinder(rng, (1.0, 0.5), 0.04, 0.0, 0.3), _sphere(rng, (1.0, 0.5, 0.42), 0.15)]
    elif kind == "wall":
        parts += [_box(rng, (0.6, 0.47, 0.0), (1.4, 0.53, 0.3), bottom=False)]
    elif kind == "overhang":  # a deck on two piers, one each side of the cut, its span across it
        parts += [_box(rng, (0.55, 0.3, 0.25), (1.45, 0.7, 0.31)),
                  _box(rng, (0.6, 0.45, 0.0), (0.7, 0.55, 0.25), bottom=False),
                  _box(rng, (1.3, 0.45, 0.0), (1.4, 0.55, 0.25), bottom=False)]
    p = np.vstack([a for a, _ in parts])
    n = np.vstack([b for _, b in parts])
    return p, n


def _tiles(pts, nrm, extra_a=None, lattice=True):
    """Each tile: Poisson of its core + halo points (tile 0 also gets ``extra_a``) on one lattice of cells (or, not
    ``lattice``, in its own cube), trimmed to the data and clipped to its core, as the survey tiles are."""
    from adafit.geometry.poisson import lattice_cube, poisson_reconstruct
    from adafit.geometry.support import trim_unsupported
    from adafit.geometry.tiling import tiles_holding
    from adafit.geometry.weld import clip_to_core

    rows, tiles = tiles_holding(pts, GRID)
    meshes = {}
    for t in range(GRID.n_tiles):
        sel = rows[tiles == t]
        p, n = pts[sel], nrm[sel]
        if t == 0 and extra_a is not None:
            p, n = np.vstack([p, extra_a[0]]), np.vstack([n, extra_a[1]])
        cube = lattice_cube(p.min(0), p.max(0), CELL) if lattice else None
        m = poisson_reconstruct(p, n, depth=7, trim_quantile=0.0, threads=1, cube=cube)
        tr = trim_unsupported(m.vertices, m.faces, p, factor=2.0)
        meshes[t] = clip_to_core(tr.vertices, tr.faces, GRID, t)
    return meshes


def _on_cut(v, e):
    return (v[e[:, 0], 0] == 1.0) & (v[e[:, 1], 0] == 1.0)


def _open_in_data(v, b):
    """Boundary edges on the cut within the data's extent (y in [-0.05, 1.05]; beyond it the block ends)."""
    y = 0.5 * (v[b[:, 0], 1] + v[b[:, 1], 1])
    return int((_on_cut(v, b) & (y >= -0.05) & (y <= 1.05)).sum())


def _edges(f):
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def _check_join(meshes, cap):
    """The join, its boundary edges, its figures, and the most faces any edge of the join's own faces (the strips
    and caps) has (2 in a manifold) and has in one direction (1 where consistently oriented)."""
    v, f, _, seams = weld_tiles(meshes, GRID, tol=0.03, cap=cap)
    b = boundary_edges(f)
    e = _edges(f)
    joins = np.unique(np.sort(_edges(f[len(f) - seams.strip_faces:]), axis=1), axis=0)
    u, undirected = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    d, directed = np.unique(e, axis=0, return_counts=True)
    at = np.isin(u.view([("a", u.dtype), ("b", u.dtype)]), joins.view([("a", u.dtype), ("b", u.dtype)])).ravel()
    dk = np.sort(d, axis=1)
    at_d = np.isin(dk.view([("a", u.dtype), ("b", u.dtype)]), joins.view([("a", u.dtype), ("b", u.dtype)])).ravel()
    assert seams.strip_faces > 0
    return v, f, b, seams, int(directed[at_d].max()), int(undirected[at].max())


def _sections_differ(meshes):
    """Whether the two tiles' sections on the cut differ in how many pieces they have (a topology difference)."""
    from adafit.geometry.weld import _chains, _plane_boundary

    counts = []
    for t in (0, 1):
        v, f = meshes[t]
        counts.append(len(_chains(_plane_boundary(v, f, 0, 1.0))))
    return counts[0] != counts[1]


@pytest.mark.parametrize("lattice", [True, False], ids=["one lattice", "own cubes"])
@pytest.mark.parametrize("kind", ["tree", "wall", "overhang"])
def test_a_cut_across_a_tree_a_wall_and_an_overhang_is_closed(kind, lattice):
    meshes = _tiles(*_scene(kind), lattice=lattice)
    for v, f in meshes.values():  # each side open on the cut before the join, the object's section included
        b = boundary_edges(f)
        on = _on_cut(v, b)
        assert on.sum() > 120
        assert v[b[on, 0], 2].max() > 0.2  # the section reaches up into the object, not the ground alone
    v, f, b, _, directed, undirected = _check_join(meshes, cap=0.3)
    assert _open_in_data(v, b) == 0
    assert undirected == 2 and directed == 1  # a manifold along the join, consistently oriented
    # nothing is left open near the cut but what each tile has away from it (the trims at the block's border)
    mid = 0.5 * (v[b[:, 0]] + v[b[:, 1]])
    near = np.abs(mid[:, 0] - 1.0) < 0.01
    assert (np.abs(mid[near, 1] - 0.5) < 0.45).sum() == 0


def test_a_bubble_one_tile_has_and_the_other_not_is_capped():
    """The tiles' solves differ in topology by construction: a ball of points across the cut only tile 0 holds (as
    where a halo's noise or a crown's underside is seen by one tile): its section is a loop on one side of the cut
    with nothing to zip it to. Left open without a cap (the test can fail); capped, the join is a closed manifold
    on the cut."""
    rng = np.random.default_rng(5)
    bubble = _sphere(rng, (1.02, 0.18, 0.3), 0.08)
    meshes = _tiles(*_scene("tree"), extra_a=bubble)
    assert _sections_differ(meshes)
    v, f, b, _, _, _ = _check_join(meshes, cap=0.0)
    assert _open_in_data(v, b) > 20  # the bubble's loop, open
    v, f, b, _, directed, undirected = _check_join(meshes, cap=0.3)
    assert _open_in_data(v, b) == 0
    assert undirected == 2 and directed == 1
    # the cap is flat, in the cut plane, and closes the half-bubble: its area is the bubble's section
    caps = f[(v[f, 0] == 1.0).all(axis=1)]
    y, z = v[caps][..., 1], v[caps][..., 2]
    in_bubble = (np.hypot(y - 0.18, z - 0.3) < 0.1).all(axis=1)
    t = v[caps[in_bubble]]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()
    r = np.sqrt(0.08 ** 2 - 0.02 ** 2)  # the section of the ball at x = 1
    assert area == pytest.approx(np.pi * r * r, rel=0.1)


def test_on_one_lattice_the_two_sections_nearly_coincide():
    """On one lattice of cells the two tiles' solves agree at the cut: the strips the zipper lays between their
    sections cover under half the area they cover when each tile solves in its own cube (about a quarter here)."""
    pts, nrm = _scene("tree")
    area = {}
    for lattice in (True, False):
        _, _, _, seams = weld_tiles(_tiles(pts, nrm, lattice=lattice), GRID, tol=0.03, cap=0.3)
        area[lattice] = seams.strip_area
    assert area[True] < 0.5 * area[False], area
