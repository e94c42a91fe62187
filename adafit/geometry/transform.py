"""Linear maps of oriented point clouds: points and their normals moved together."""

from __future__ import annotations

import numpy as np

from adafit.geometry.validate import as_normals, as_points


def linear_map(points: np.ndarray, normals: np.ndarray, matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and unit normals of the surface mapped by ``x -> matrix @ x``.

    Parameters
    ----------
    points : (n, 3) float
    normals : (n, 3) float unit normals of the surface at ``points``
    matrix : (3, 3) float invertible

    Returns
    -------
    points : (n, 3) ``points @ matrix.T``
    normals : (n, 3) unit normals of the mapped surface, ``normalise(normals @ inv(matrix))``
        (the inverse transpose keeps them orthogonal to the mapped tangent planes)
    """
    pts = as_points(points, name="linear_map: points")
    nrm = as_normals(normals, len(pts), name="linear_map: normals")
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (3, 3) or not np.isfinite(m).all():
        raise ValueError(f"linear_map: expected a finite (3, 3) matrix, got shape {m.shape}")
    if abs(np.linalg.det(m)) < 1e-12:
        raise ValueError(f"linear_map: expected an invertible matrix, got determinant {np.linalg.det(m):.3g}")
    n = nrm @ np.linalg.inv(m)
    return pts @ m.T, n / np.linalg.norm(n, axis=1, keepdims=True)


def random_stretch(rng: np.random.Generator, amount: float) -> np.ndarray:
    """(3, 3) stretch along three random orthogonal axes by factors drawn log-uniformly from
    ``[1 / (1 + amount), 1 + amount]`` (the identity for ``amount`` 0)."""
    if amount < 0:
        raise ValueError(f"random_stretch: expected amount >= 0, got {amount}")
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))  # a uniformly random rotation or reflection
    s = np.exp(rng.uniform(-np.log1p(amount), np.log1p(amount), size=3))
    return (q * s) @ q.T
