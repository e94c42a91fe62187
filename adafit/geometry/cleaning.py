"""Cleaning a raw scan into a cloud the estimators accept: :func:`clean_cloud`.

Scanners write NaN rows (organised clouds keep one row per pixel), exact duplicates (several
returns, merged scans, float32 quantisation far from the origin), isolated outliers and more
points than a reconstruction needs. The steps, in order, each counted:

1. ``non_finite``: rows with a NaN or infinite coordinate are dropped;
2. ``duplicates``: exact duplicate rows are merged (the first row of each is kept);
3. ``thinned``: above ``max_points``, one point per voxel of a grid sized to keep at most that many
   (the point nearest the voxel's centroid, so attributes stay with real points);
4. ``near_duplicates``: points closer than ``merge_tolerance`` spacings are merged (the first kept);
5. ``outliers``: points whose mean distance to their ``outlier_k`` neighbours exceeds
   ``outlier_ratio`` times the median of the same figure over those neighbours (a density-relative
   test, so sparse far-range returns are not taken for outliers), or ``outlier_global_ratio`` times
   its median over the cloud (a scatter of outliers that are each other's neighbours).

Every output point is an input row (``index``), so colours and normals follow with ``attr[index]``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from adafit.geometry.knn import query_tree
from adafit.geometry.support import point_spacing
from adafit.geometry.validate import as_points

#: Points closer than this many spacings are near duplicates (coincident up to rounding: at 0.01 the
#: lidar terrain in data/real loses 10% of its points, at 0.001 none; results/real_scans.md).
MERGE_TOLERANCE = 0.001
#: Neighbours of the outlier test.
OUTLIER_K = 16
#: A point is an outlier when its mean neighbour distance is this many times its neighbours' median.
OUTLIER_RATIO = 3.0
#: ... or when it exceeds this many times the cloud's median (outliers that neighbour each other).
OUTLIER_GLOBAL_RATIO = 8.0
#: Above this many points a cloud is thinned (see ``results/large_scans.md``).
MAX_POINTS = 500_000
#: Fewest points a cleaned cloud may keep.
MIN_POINTS = 16

STEPS = ("non_finite", "duplicates", "thinned", "near_duplicates", "outliers")


class CleanedCloud(NamedTuple):
    """Result of :func:`clean_cloud`.

    points : (m, 3) float64, the kept rows (same coordinates as the input)
    index : (m,) int64, the input row of each kept point
    removed : points removed by each step, in order (``STEPS``)
    spacing : the cleaned cloud's spacing (median 8th-neighbour distance)
    voxel : the thinning voxel size (0 when the cloud was not thinned)
    """

    points: np.ndarray
    index: np.ndarray
    removed: dict
    spacing: float
    voxel: float


def clean_cloud(points, *, merge_tolerance: float = MERGE_TOLERANCE, outlier_ratio: float = OUTLIER_RATIO,
                outlier_global_ratio: float = OUTLIER_GLOBAL_RATIO, outlier_k: int = OUTLIER_K,
                max_points: int = MAX_POINTS, min_points: int = MIN_POINTS) -> CleanedCloud:
    """A raw scan (n, 3), NaN rows, duplicates and outliers allowed, as a cloud the estimators accept.

    merge_tolerance : near-duplicate distance in spacings (0: exact duplicates only)
    outlier_ratio : outlier threshold against the neighbours (0: no outlier removal)
    outlier_global_ratio : outlier threshold against the whole cloud (0: off)
    outlier_k : neighbours of the outlier test
    max_points : thin above this many points (0: never)
    min_points : raise ``ValueError`` when fewer points remain
    """
    arr = as_points(points, name="clean_cloud", min_points=0, finite=False)
    for name, val in (("merge_tolerance", merge_tolerance), ("outlier_ratio", outlier_ratio),
                      ("outlier_global_ratio", outlier_global_ratio)):
        if not np.isfinite(val) or val < 0:
            raise ValueError(f"clean_cloud: expected {name} >= 0, got {val}")
    if outlier_ratio and outlier_ratio <= 1:
        raise ValueError(f"clean_cloud: expected outlier_ratio 0 (off) or above 1, got {outlier_ratio}")
    if max_points and max_points < min_points:
        raise ValueError(f"clean_cloud: expected max_points 0 or at least {min_points}, got {max_points}")
    removed = dict.fromkeys(STEPS, 0)
    n_in = len(arr)
    index = np.flatnonzero(np.isfinite(arr).all(axis=1))
    removed["non_finite"] = n_in - len(index)
    _enough(len(index), min_points, n_in, removed)
    _, first = np.unique(arr[index], axis=0, return_index=True)
    keep = np.sort(first)
    removed["duplicates"] = len(index) - len(keep)
    index = index[keep]
    _enough(len(index), min_points, n_in, removed)
    voxel = 0.0
    if max_points and len(index) > max_points:
        sel, voxel = thin_to(arr[index], max_points)
        removed["thinned"] = len(index) - len(sel)
        index = index[sel]
    pts = arr[index]
    tree = cKDTree(pts)
    spacing = _spacing(pts, tree)
    if merge_tolerance > 0:
        sel = merge_near_duplicates(pts, merge_tolerance * spacing, tree=tree)
        removed["near_duplicates"] = len(pts) - len(sel)
        if len(sel) < len(pts):
            index, pts = index[sel], pts[sel]
            tree = cKDTree(pts)
    _enough(len(index), min_points, n_in, removed)
    if outlier_ratio:
        out = outlier_mask(pts, k=min(outlier_k, len(pts) - 1), ratio=outlier_ratio, global_ratio=outlier_global_ratio,
                           tree=tree)
        removed["outliers"] = int(out.sum())
        index, pts = index[~out], pts[~out]
    _enough(len(index), min_points, n_in, removed)
    spacing = _spacing(pts, None)
    return CleanedCloud(pts, index.astype(np.int64), removed, spacing, voxel)


def _enough(n: int, min_points: int, n_in: int, removed: dict) -> None:
    if n < min_points:
        steps = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in removed.items() if v)
        raise ValueError(f"clean_cloud: expected at least {min_points} usable points, got {n} of {n_in} rows "
                         f"({steps or 'nothing removed'})")


def _spacing(pts: np.ndarray, tree: cKDTree | None) -> float:
    try:
        return point_spacing(pts, tree=tree)
    except ValueError:  # more than half the points have 8 coincident neighbours within float rounding
        raise ValueError("clean_cloud: expected distinct points after merging duplicates, got a zero spacing") from None


def merge_near_duplicates(points: np.ndarray, tolerance: float, *, tree: cKDTree | None = None) -> np.ndarray:
    """Indices (sorted) of the points kept when every group of points joined by gaps under ``tolerance``
    is merged into its first point. points : (n, 3)."""
    tree = cKDTree(points) if tree is None else tree
    pairs = tree.query_pairs(tolerance, output_type="ndarray")
    if len(pairs) == 0:
        return np.arange(len(points))
    n = len(points)
    g = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(g, directed=False)
    _, first = np.unique(label, return_index=True)
    return np.sort(first)


def outlier_mask(points: np.ndarray, *, k: int = OUTLIER_K, ratio: float = OUTLIER_RATIO,
                 global_ratio: float = OUTLIER_GLOBAL_RATIO, tree: cKDTree | None = None) -> np.ndarray:
    """(n,) bool, True where a point's mean distance to its ``k`` neighbours exceeds ``ratio`` times the
    median of that figure over those neighbours (an isolated point), or ``global_ratio`` times its median
    over the whole cloud (a scatter of outliers that are each other's neighbours; 0 turns this off).
    points : (n, 3), n > k."""
    tree = cKDTree(points) if tree is None else tree
    d, idx = query_tree(tree, points, k=k + 1)
    mean = d[:, 1:].mean(axis=1)
    ref = np.median(mean[idx[:, 1:]], axis=1)
    out = mean > ratio * np.maximum(ref, 1e-300)
    if global_ratio:
        out |= mean > global_ratio * np.median(mean)
    return out


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """(n,) int64 label of each point's voxel (same label, same voxel). points : (n, 3)."""
    ijk = np.floor((points - points.min(0)) / voxel).astype(np.int64)
    dims = ijk.max(0) + 1
    return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]


def thin_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices (sorted) of one point per occupied voxel: the one nearest the voxel's centroid. points : (n, 3)."""
    if not voxel > 0:
        raise ValueError(f"thin_voxel: expected a positive voxel size, got {voxel}")
    _, inv, counts = np.unique(voxel_keys(points, voxel), return_inverse=True, return_counts=True)
    centroid = np.stack([np.bincount(inv, weights=points[:, d]) for d in range(3)], axis=1) / counts[:, None]
    dist = np.linalg.norm(points - centroid[inv], axis=1)
    order = np.lexsort((dist, inv))
    first = order[np.r_[0, np.flatnonzero(np.diff(inv[order])) + 1]]
    return np.sort(first)


def thin_to(points: np.ndarray, max_points: int) -> tuple[np.ndarray, float]:
    """Voxel thinning to at most ``max_points`` points (and at least 90% of that where the grid allows):
    the kept indices (sorted) and the voxel size."""
    spacing = point_spacing(points, samples=5000)
    voxel = spacing * np.sqrt(len(points) / max_points)
    lo = hi = None
    best = None
    for _ in range(40):  # geometric bisection on the voxel size; the count falls as the voxel grows
        sel = thin_voxel(points, voxel)
        if len(sel) <= max_points:
            best, hi = (sel, voxel), voxel
            if len(sel) >= 0.9 * max_points:
                break
        else:
            lo = voxel
        if lo is not None and hi is not None and hi / lo < 1.001:
            break
        voxel = hi / 1.25 if lo is None else lo * 1.25 if hi is None else float(np.sqrt(lo * hi))
    if best is None:
        raise ValueError(f"thin_to: could not thin {len(points)} points to {max_points}")
    return best
