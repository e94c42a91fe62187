"""Poisson on analytic surfaces, normal-guided denoising, orientation and surface distances."""

import numpy as np
import pytest

from adafit.geometry.poisson import poisson_reconstruct
from tests.conftest import fibonacci_sphere


def torus_samples(n, rng, big=1.0, small=0.35):
    u, v = rng.uniform(0, 2 * np.pi, (2, n))
    # area-uniform: accept v with probability proportional to (big + small cos v)
    keep = rng.uniform(0, big + small, n) < big + small * np.cos(v)
    u, v = u[keep], v[keep]
    c = np.stack([np.cos(u), np.sin(u), np.zeros_like(u)], 1)
    nrm = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], 1)
    return big * c + small * nrm, nrm, (big, small)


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
