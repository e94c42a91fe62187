"""Shared fixtures: analytic surfaces with exact normals, and the data root when present."""

from __future__ import annotations

import numpy as np
import pytest


def fibonacci_sphere(n: int, *, radius: float = 1.0, centre=(0.0, 0.0, 0.0), rng=None):
    """Near-uniform points on a sphere and their exact outward normals, (n, 3) each."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    nrm = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    if rng is not None:  # jitter along the sphere so the sampling is irregular
        nrm = nrm + rng.normal(scale=0.3 / np.sqrt(n), size=nrm.shape)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return np.asarray(centre) + radius * nrm, nrm


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def shared_root():
    from adafit.data.root import data_root

    try:
        root = data_root()
    except ValueError:
        pytest.skip("no data root (../shared/data) on this machine")
    if not (root / "meshes").is_dir():
        pytest.skip("data root has no meshes/")
    return root
