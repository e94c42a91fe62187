"""Linear maps of oriented clouds against the analytic normals of an ellipsoid."""

import numpy as np
import pytest

from adafit.geometry.transform import linear_map, random_stretch


def test_sphere_maps_to_the_ellipsoids_normals(rng):
    p = rng.standard_normal((2000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    axes = np.array([3.0, 1.0, 0.4])
    m = q @ np.diag(axes) @ q.T  # the unit sphere onto an ellipsoid with these semi-axes along q's columns
    pts, nrm = linear_map(p, p, m)
    local = pts @ q  # ellipsoid coordinates: sum (x_i / a_i)^2 = 1, gradient x_i / a_i^2
    np.testing.assert_allclose(((local / axes) ** 2).sum(1), 1.0, atol=1e-12)
    exact = (local / axes**2) @ q.T
    exact /= np.linalg.norm(exact, axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs((nrm * exact).sum(1)), 1.0, atol=1e-12)
    assert (nrm * exact).sum(1).min() > 0  # outward stays outward


def test_random_stretch_is_a_bounded_symmetric_stretch(rng):
    np.testing.assert_allclose(random_stretch(rng, 0.0), np.eye(3), atol=1e-12)
    for _ in range(20):
        m = random_stretch(rng, 0.3)
        np.testing.assert_allclose(m, m.T, atol=1e-12)
        ev = np.linalg.eigvalsh(m)
        assert ev.min() >= 1 / 1.3 - 1e-12 and ev.max() <= 1.3 + 1e-12


def test_bad_input():
    p = np.zeros((4, 3))
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    with pytest.raises(ValueError, match="invertible"):
        linear_map(p, n, np.diag([1.0, 1.0, 0.0]))
    with pytest.raises(ValueError, match=r"\(3, 3\) matrix"):
        linear_map(p, n, np.eye(2))
    with pytest.raises(ValueError, match="amount >= 0"):
        random_stretch(np.random.default_rng(0), -0.1)
