"""Poisson on analytic surfaces, normal-guided denoising, orientation and surface distances."""

import numpy as np
import pytest

from adafit.geometry.poisson import poisson_reconstruct
from tests.conftest import fibonacci_sphere, torus_samples


def test_poisson_sphere_close_to_analytic(rng):
    pts, nrm = fibonacci_sphere(20000, radius=2.0, rng=rng)
    mesh = poisson_reconstruct(pts, nrm, depth=7, trim_quantile=0.0)
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(r - 2.0).max() < 0.02 * 4  # within 2% of the diagonal (4)
    assert np.abs(r - 2.0).mean() < 0.005 * 4


def test_poisson_torus_close_to_analytic(rng):
    pts, nrm, (big, small) = torus_samples(40000, rng)
    mesh = poisson_reconstruct(pts, nrm, depth=7, trim_quantile=0.0)
    v = mesh.vertices
    ring = np.linalg.norm(v[:, :2], axis=1)
    dist = np.sqrt((ring - big) ** 2 + v[:, 2] ** 2) - small
    diag = np.linalg.norm([2 * (big + small)] * 2 + [2 * small])
    assert np.abs(dist).mean() < 0.003 * diag and np.abs(dist).max() < 0.02 * diag
    with pytest.raises(ValueError, match="depth"):
        poisson_reconstruct(pts, nrm, depth=20)


def test_lattice_cube_holds_the_box_on_the_lattice(rng):
    from adafit.geometry.poisson import LATTICE_FREE_LEVELS, LATTICE_MARGIN, lattice_cube

    for _ in range(50):
        lo = rng.uniform(-1e3, 1e3, 3)
        hi = lo + rng.uniform(0.0, 50.0, 3)
        cell = float(rng.uniform(0.05, 1.0))
        c = lattice_cube(lo, hi, cell)
        pad = LATTICE_MARGIN * (hi - lo).max()
        assert (c.origin <= lo - pad + 1e-9).all() and (c.origin + c.side >= hi + pad - 1e-9).all()
        assert np.isclose(c.side, cell * 2 ** c.depth)
        unit = cell * 2 ** (c.depth - LATTICE_FREE_LEVELS)
        assert np.allclose(c.origin / unit, np.rint(c.origin / unit), atol=1e-6)
        # the smallest such cube: one level less would not hold the box on its lattice
        if c.depth > max(1, LATTICE_FREE_LEVELS):
            s, u = c.side / 2, unit / 2
            o = np.floor((lo - pad) / u) * u
            assert not (o + s >= hi + pad).all()
    with pytest.raises(ValueError, match="cell"):
        lattice_cube(np.zeros(3), np.ones(3), 0.0)
    big = lattice_cube(np.zeros(3), np.full(3, 1e5), 1.0)  # beyond 12 levels of 1.0: cells of 2 ** m on the lattice
    fine = big.side / 2 ** big.depth
    assert big.depth == 12 and fine > 1.0 and np.log2(fine) == np.rint(np.log2(fine))
    assert (big.origin <= -5e3).all() and (big.origin + big.side >= 1.05e5).all()


def test_poisson_cube_anchors_change_nothing_but_the_cube(rng):
    """The zero-normal corner samples only set the cube: a cube equal to the one Open3D would pick from the points
    (their bounding cube times the scale) gives the very same mesh."""
    from adafit.geometry.poisson import Cube

    pts, nrm = fibonacci_sphere(5000, radius=1.0, rng=rng)
    plain = poisson_reconstruct(pts, nrm, depth=6, trim_quantile=0.0)
    lo, hi = pts.min(0), pts.max(0)
    side = 1.1 * float((hi - lo).max())
    cube = Cube((lo + hi) / 2 - side / 2, side, 6)
    anchored = poisson_reconstruct(pts, nrm, depth=6, trim_quantile=0.0, cube=cube)
    assert plain.vertices.shape == anchored.vertices.shape
    np.testing.assert_allclose(anchored.vertices, plain.vertices, atol=1e-6 * side)
    np.testing.assert_array_equal(anchored.faces, plain.faces)
    with pytest.raises(ValueError, match="inside"):
        poisson_reconstruct(pts, nrm, cube=Cube(np.zeros(3), 1.0, 6))


def test_overlapping_solves_agree_on_one_lattice(rng):
    """Two overlapping windows of one wavy surface, solved apart: on one lattice of cells their meshes agree over
    the overlap more closely than with each window's own cube (which puts the cells elsewhere)."""
    from scipy.spatial import cKDTree

    from adafit.geometry.poisson import lattice_cube

    n = 40000
    xy = rng.random((n, 2)) * [3.0, 1.0]
    def height(x, y):
        return 0.15 * np.sin(7 * x) * np.cos(6 * y)
    z = height(xy[:, 0], xy[:, 1])
    gx = 1.05 * np.cos(7 * xy[:, 0]) * np.cos(6 * xy[:, 1])
    gy = -0.9 * np.sin(7 * xy[:, 0]) * np.sin(6 * xy[:, 1])
    p = np.c_[xy, z]
    nr = np.c_[-gx, -gy, np.ones(n)]
    nr /= np.linalg.norm(nr, axis=1, keepdims=True)
    windows = [(p[:, 0] < 1.8), (p[:, 0] > 1.2)]  # overlap 1.2 .. 1.8
    gaps = {}
    for way in ("own", "lattice"):
        meshes = []
        for w in windows:
            q, m = p[w], nr[w]
            cube = lattice_cube(q.min(0), q.max(0), 1.0 / 64) if way == "lattice" else None
            meshes.append(poisson_reconstruct(q, m, depth=7, trim_quantile=0.0, cube=cube))
        (va, _), (vb, _) = [(mm.vertices, mm.faces) for mm in meshes]
        mid = (va[:, 0] > 1.4) & (va[:, 0] < 1.6) & (va[:, 1] > 0.1) & (va[:, 1] < 0.9)
        gaps[way] = float(np.quantile(cKDTree(vb).query(va[mid])[0], 0.9))
    # on one lattice the two solves put their vertices at (nearly) the same places; apart they sit up to a cell off
    assert gaps["lattice"] < 0.25 * gaps["own"], gaps


def test_poisson_cube_anchors_leave_no_warning(capfd):
    """The solver's warning about the cube's two anchors is dropped; one about the caller's own bad samples is not."""
    from adafit.geometry.poisson import lattice_cube

    pts, nrm = fibonacci_sphere(3000)
    cube = lattice_cube(pts.min(0), pts.max(0), 1.0 / 32)
    poisson_reconstruct(pts, nrm, trim_quantile=0.0, cube=cube)
    assert "bad data" not in capfd.readouterr().err
    nrm = nrm.copy()
    nrm[:3] = 0.0
    poisson_reconstruct(pts, nrm, trim_quantile=0.0, cube=cube)
    assert "Found bad data: 5" in capfd.readouterr().err
