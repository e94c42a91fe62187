"""Normal-based point position update of Lu et al. 2020 ("Low rank matrix approximation for 3D
geometry filtering", TVCG), as their reference implementation applies it.

With normals fixed, each of T iterations moves every point by

    p_i <- p_i + 1 / (3 |N_i|) * sum_{j in N_i} (n_j n_j^T + n_i n_i^T) (p_j - p_i)

over its K nearest neighbours N_i (itself included, contributing nothing); neighbourhoods are
found once per call on the input positions.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from adafit.geometry.knn import query_threads

#: Neighbours of the update, the point itself included (Lu et al. use 15; 20 was better with AdaFit normals on the
#: train meshes at medium noise, ``research/reports/pipeline_tuning_rounds_adafit.md``).
UPDATE_K = 20
#: Iterations of the update per call (Lu et al.'s default).
UPDATE_ITERATIONS = 15


def normal_guided_update(points: np.ndarray, normals: np.ndarray, *, k: int = UPDATE_K, iterations: int = UPDATE_ITERATIONS,
                         neighbours: np.ndarray | None = None) -> np.ndarray:
    """T iterations of the update above.

    points : (n, 3); normals : (n, 3) unit (sign does not matter); k : neighbours including the
    point; iterations : T; neighbours : (n, k) indices to use instead of a kNN search.
    Returns the moved (n, 3) points.
    """
    p = np.array(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if p.shape != n.shape or p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"normal_guided_update: expected points and normals of equal shape (N, 3), got {p.shape} and {n.shape}")
    if not 1 <= k <= len(p):
        raise ValueError(f"normal_guided_update: expected 1 <= k <= {len(p)}, got {k}")
    idx = cKDTree(p).query(p, k=k, workers=query_threads())[1] if neighbours is None else neighbours
    if idx.ndim == 1:
        idx = idx[:, None]
    nj = n[idx]  # (n, k, 3)
    for _ in range(iterations):
        d = p[idx] - p[:, None, :]  # (n, k, 3)
        move = (nj * (nj * d).sum(-1, keepdims=True)).sum(1) + n * (n[:, None, :] * d).sum(-1).sum(1, keepdims=True)
        p = p + move / (3.0 * idx.shape[1])
    return p


def feature_safe_update(points: np.ndarray, normals: np.ndarray, *, k: int, k_wide: int, iterations: int,
                        scale: float, max_disagreement: float) -> np.ndarray:
    """The update with ``k_wide`` neighbours, except where it moves a point farther than
    ``max_disagreement * scale`` from where the update with ``k`` neighbours puts it; there the
    ``k`` result is kept.

    points : (n, 3); normals : (n, 3) unit; scale : a length, the cloud's noise thickness. A wide
    neighbourhood smooths noise better, but where it reaches the other side of a thin part it pulls
    the two sides together and the two results part. Returns the moved (n, 3) points.
    """
    if not (np.isfinite(scale) and scale >= 0 and max_disagreement > 0):
        raise ValueError(f"feature_safe_update: expected scale >= 0 and max_disagreement > 0, got {scale} and {max_disagreement}")
    if k_wide <= k:
        raise ValueError(f"feature_safe_update: expected k_wide > k = {k}, got {k_wide}")
    narrow = normal_guided_update(points, normals, k=k, iterations=iterations)
    wide = normal_guided_update(points, normals, k=min(k_wide, len(points)), iterations=iterations)
    agree = np.linalg.norm(wide - narrow, axis=1) <= max_disagreement * scale
    return np.where(agree[:, None], wide, narrow)


def cgal_jet_smooth(points: np.ndarray, *, k: int = 30) -> np.ndarray:
    """CGAL's ``jet_smooth_point_set`` (project each point onto its local 2-jet): (n, 3) -> (n, 3)."""
    from adafit.baselines import cgal_available, cgal_point_set, cgal_vectors

    if not cgal_available():
        raise ValueError("cgal jet smoothing: the optional 'cgal' package is not installed (pip install cgal)")
    from CGAL import CGAL_Point_set_processing_3 as psp

    ps = cgal_point_set(points)
    psp.jet_smooth_point_set(ps, k)
    return cgal_vectors(ps.points())


def cgal_bilateral_smooth(points: np.ndarray, normals: np.ndarray, *, k: int = 15, iterations: int = 3,
                          sharpness_angle: float = 25.0) -> np.ndarray:
    """CGAL's ``bilateral_smooth_point_set`` (Huang et al. 2013), ``iterations`` passes: (n, 3) -> (n, 3)."""
    from adafit.baselines import cgal_available, cgal_vectors

    if not cgal_available():
        raise ValueError("cgal bilateral smoothing: the optional 'cgal' package is not installed (pip install cgal)")
    from CGAL import CGAL_Point_set_processing_3 as psp
    from CGAL.CGAL_Kernel import Point_3, Vector_3
    from CGAL.CGAL_Point_set_3 import Point_set_3

    ps = Point_set_3()
    ps.add_normal_map()
    for p, n in zip(np.asarray(points, dtype=float), np.asarray(normals, dtype=float)):
        ps.insert(Point_3(*p), Vector_3(*n))
    for _ in range(iterations):
        psp.bilateral_smooth_point_set(ps, k, sharpness_angle=sharpness_angle)
    return cgal_vectors(ps.points())
