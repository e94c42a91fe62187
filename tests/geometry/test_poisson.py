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
