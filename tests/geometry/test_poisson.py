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
    (their bounding cube times the scale) gives the same mesh: the same vertices to the solver's single precision
    (the cube's solve runs in the cube's own frame), the same area and topology (a cell's polygon may be split into
    triangles along the other diagonal)."""
    from adafit.geometry.poisson import Cube

    pts, nrm = fibonacci_sphere(5000, radius=1.0, rng=rng)
    plain = poisson_reconstruct(pts, nrm, depth=6, trim_quantile=0.0)
    lo, hi = pts.min(0), pts.max(0)
    side = 1.1 * float((hi - lo).max())
    cube = Cube((lo + hi) / 2 - side / 2, side, 6)
    anchored = poisson_reconstruct(pts, nrm, depth=6, trim_quantile=0.0, cube=cube)
    from scipy.spatial import cKDTree

    assert plain.vertices.shape == anchored.vertices.shape and plain.faces.shape == anchored.faces.shape
    d, same = cKDTree(plain.vertices).query(anchored.vertices)
    assert d.max() < 0.01 * side / 2**6 and len(np.unique(same)) == len(same)
    from adafit.geometry.support import _face_areas

    a0, a1 = _face_areas(plain.vertices, plain.faces).sum(), _face_areas(anchored.vertices, anchored.faces).sum()
    assert abs(a1 - a0) < 1e-3 * a0

    def euler(f):
        e = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
        return len(np.unique(f)) - len(e) + len(f)

    assert euler(anchored.faces) == euler(plain.faces) == 2  # one closed sphere both ways
    with pytest.raises(ValueError, match="inside"):
        poisson_reconstruct(pts, nrm, cube=Cube(np.zeros(3), 1.0, 6))


def test_overlapping_solves_agree_on_one_lattice(rng):
    """Two overlapping windows of one wavy surface (30 x 10 m at survey coordinates: a UTM northing), solved apart:
    on one lattice of cells their meshes put their vertices at the same places over the overlap (to the solver's
    single precision); each window's own cube puts its cells elsewhere. Fails too if the cube's solve is not run in
    its own frame (Open3D then places the cube in single precision, a fifth of a cell off here)."""
    from scipy.spatial import cKDTree

    from adafit.geometry.poisson import lattice_cube

    n, size, cell = 40000, 10.0, 10.0 / 64
    xy = rng.random((n, 2)) * [3.0, 1.0]
    z = 0.15 * np.sin(7 * xy[:, 0]) * np.cos(6 * xy[:, 1])
    gx = 1.05 * np.cos(7 * xy[:, 0]) * np.cos(6 * xy[:, 1])
    gy = -0.9 * np.sin(7 * xy[:, 0]) * np.sin(6 * xy[:, 1])
    p = np.c_[xy, z] * size
    nr = np.c_[-gx, -gy, np.ones(n)]
    nr /= np.linalg.norm(nr, axis=1, keepdims=True)
    windows = [(p[:, 0] < 18.0), (p[:, 0] > 12.0)]  # overlap 12 .. 18
    offset = np.array([500_000.3, 5_400_000.7, 200.0])
    gaps = {}
    for way in ("own", "lattice"):
        va, vb = [], []
        for w, out in zip(windows, (va, vb)):
            q = p[w] + offset
            cube = lattice_cube(q.min(0), q.max(0), cell) if way == "lattice" else None
            out.append(poisson_reconstruct(q, nr[w], depth=7, trim_quantile=0.0, cube=cube).vertices - offset)
        va, vb = va[0], vb[0]
        mid = (va[:, 0] > 14.0) & (va[:, 0] < 16.0) & (va[:, 1] > 1.0) & (va[:, 1] < 9.0)
        gaps[way] = float(np.quantile(cKDTree(vb).query(va[mid])[0], 0.9)) / cell
    assert gaps["lattice"] < 0.02 and gaps["own"] > 0.1, gaps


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
