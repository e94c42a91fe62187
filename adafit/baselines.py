"""Classical normal estimators over patches (pure tensor functions) and over whole clouds
(Open3D and CGAL wrappers)."""

from __future__ import annotations

import numpy as np
import torch

from adafit.geometry.frames import height_field_rotation, pca_frames, to_height_field_frame
from adafit.geometry.jet import fit_jet_robust


def pca_patch_normals(patches: torch.Tensor) -> torch.Tensor:
    """PCA normals of patches (B, N, 3) -> (B, 3): the eigenvector of the smallest covariance eigenvalue."""
    return pca_frames(patches).axes[..., 0]


def jet_patch_normals(patches: torch.Tensor, *, order: int = 3, weights: torch.Tensor | None = None,
                      refit: int = 0) -> torch.Tensor:
    """n-jet normals of patches (B, N, 3) centred on their query point -> (B, 3) in the same frame.

    The jet is fitted in the patch's PCA height-field frame and its normal at the query rotated back;
    ``refit`` > 0: that many robust re-weighted re-fits (:func:`adafit.geometry.jet.fit_jet_robust`).
    """
    frame = pca_frames(patches)
    local = to_height_field_frame(patches, frame.axes)
    fit = fit_jet_robust(local, weights, order=order, iterations=refit)
    return torch.einsum("bij,bj->bi", height_field_rotation(frame.axes), fit.normals)


def open3d_normals(points: np.ndarray, k: int) -> np.ndarray:
    """Open3D's ``estimate_normals`` with a kNN search of ``k``: (n, 3) -> (n, 3) unit normals."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=k))
    return np.asarray(pcd.normals, dtype=np.float64)


def cgal_available() -> bool:
    """Whether the optional ``cgal`` package imports."""
    try:
        from CGAL import CGAL_Point_set_processing_3  # noqa: F401
    except ImportError:
        return False
    return True


def cgal_normals(points: np.ndarray, k: int, *, variant: str = "jet") -> np.ndarray:
    """CGAL's ``jet_estimate_normals`` / ``pca_estimate_normals`` / ``vcm_estimate_normals``: (n, 3) -> (n, 3).

    For ``vcm`` the offset radius is ``k``-th neighbour based: the mean distance to the ``k``-th
    neighbour, and the convolution radius the same (CGAL's recommended pairing).
    """
    if not cgal_available():
        raise ValueError("cgal normals: the optional 'cgal' package is not installed (pip install cgal)")
    from CGAL import CGAL_Point_set_processing_3 as psp

    ps = cgal_point_set(points)
    if variant == "jet":
        psp.jet_estimate_normals(ps, k, degree_fitting=2)
    elif variant == "pca":
        psp.pca_estimate_normals(ps, k)
    elif variant == "vcm":
        from adafit.geometry.knn import knn_points

        sample = points[:: max(1, len(points) // 2000)]
        r = float(np.mean(knn_points(points, sample, k).dists[:, -1]))
        psp.vcm_estimate_normals(ps, r, r)
    else:
        raise ValueError(f"cgal normals: expected variant 'jet', 'pca' or 'vcm', got {variant!r}")
    out = cgal_vectors(ps.normals())
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def cgal_point_set(points: np.ndarray):
    """A CGAL ``Point_set_3`` holding (n, 3) points and an empty normal map."""
    from CGAL.CGAL_Point_set_3 import Point_set_3

    ps = Point_set_3()
    ps.insert_range(np.ascontiguousarray(points, dtype=np.float64).ravel())
    ps.add_normal_map()
    return ps


def cgal_vectors(seq) -> np.ndarray:
    """(n, 3) float64 array from a CGAL range of points or vectors."""
    return np.array([[v.x(), v.y(), v.z()] for v in seq], dtype=np.float64).reshape(-1, 3)
