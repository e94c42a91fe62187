"""Boundary checks for point clouds and normals; each raises ``ValueError`` naming what was
expected and what came."""

from __future__ import annotations

import numpy as np

from adafit.constants import DUPLICATE_REL_TOL


def as_points(points, *, name: str = "points", min_points: int = 1, finite: bool = True) -> np.ndarray:
    """Validate a cloud and return it as a C-contiguous float64 array.

    Parameters
    ----------
    points : (n, 3) array-like of float, or a cloud object: an Open3D ``PointCloud`` (its ``points``),
        a trimesh ``PointCloud`` or ``Trimesh`` (its ``vertices``)
    name : what to call the array in error messages
    min_points : smallest acceptable n
    finite : require every coordinate to be finite (off: a raw scan, NaN rows allowed)

    Returns
    -------
    (n, 3) float64 ndarray
    """
    points = cloud_coordinates(points)
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected an (N, 3) array of numbers, got {type(points).__name__} ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name}: expected a non-empty cloud, got 0 points")
    if arr.shape[0] < min_points:
        raise ValueError(f"{name}: expected at least {min_points} points, got {arr.shape[0]}")
    bad = ~np.isfinite(arr).all(axis=1)
    if finite and bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}: expected finite coordinates, got {int(bad.sum())} non-finite rows (first at index {first}); "
                         "adafit.clean_cloud(points) drops them")
    return np.ascontiguousarray(arr)


def cloud_coordinates(cloud):
    """The coordinate array of an Open3D ``PointCloud`` (``points``) or a trimesh ``PointCloud`` /
    ``Trimesh`` (``vertices``); anything else is returned as it came."""
    if isinstance(cloud, np.ndarray):
        return cloud
    for attr in ("points", "vertices"):
        if hasattr(cloud, attr):
            return np.asarray(getattr(cloud, attr))
    return cloud


def as_normals(normals, n_points: int, *, name: str = "normals") -> np.ndarray:
    """Validate normals matching a cloud of ``n_points`` points; returns (n, 3) float64 unit vectors."""
    arr = np.asarray(normals, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {arr.shape}")
    if arr.shape[0] != n_points:
        raise ValueError(f"{name}: expected {n_points} normals (one per point), got {arr.shape[0]}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite values, got {int((~np.isfinite(arr)).any(axis=1).sum())} non-finite rows")
    norm = np.linalg.norm(arr, axis=1)
    if (norm < 1e-12).any():
        raise ValueError(f"{name}: expected non-zero vectors, got {int((norm < 1e-12).sum())} zero rows")
    return arr / norm[:, None]


def as_indices(indices, n_points: int, *, name: str = "query") -> np.ndarray:
    """Validate an index array into a cloud of ``n_points``; returns (m,) int64."""
    arr = np.asarray(indices)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of indices, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: expected integer indices, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    if arr.size and (arr.min() < 0 or arr.max() >= n_points):
        raise ValueError(f"{name}: expected indices in [0, {n_points}), got range [{arr.min()}, {arr.max()}]")
    return arr


def check_no_duplicates(points: np.ndarray, *, name: str = "points") -> None:
    """Raise if two points coincide (exactly, or within ``DUPLICATE_REL_TOL`` of the diagonal)."""
    if DUPLICATE_REL_TOL > 0:
        diag = float(np.linalg.norm(points.max(0) - points.min(0)))
        keys = np.round(points / (DUPLICATE_REL_TOL * diag))
    else:
        keys = points
    uniq, counts = np.unique(keys, axis=0, return_counts=True)
    if len(uniq) != len(points):
        n_dup = int((counts - 1).sum())
        raise ValueError(
            f"{name}: expected distinct points, got {n_dup} duplicate(s) "
            f"(adafit.clean_cloud(points) merges them)"
        )
