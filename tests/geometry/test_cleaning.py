"""Real-scan handling: the PCD reader, cleaning, the local frame, support trimming and metrics,
orientation toward a viewpoint, and every bad input of a scan (one clear line, exit 2, nothing written)."""


import numpy as np
import pytest

from adafit import clean_cloud, estimate_normals
from adafit.geometry.support import point_spacing
from tests.conftest import fibonacci_sphere


def plane_grid(n: int = 50, step: float = 0.02) -> np.ndarray:
    g = np.arange(n) * step
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)


def test_clean_cloud_counts_each_defect():
    plane = plane_grid()  # 2,500 points, spacing 0.02
    rng = np.random.default_rng(3)
    nan_rows = np.full((100, 3), np.nan)
    dups = plane[rng.choice(len(plane), 200, replace=False)]
    near = plane[rng.choice(len(plane), 50, replace=False)] + [1e-7, 0, 0]
    gx, gy = np.meshgrid(np.arange(5) * 0.24 + 0.01, [0.05, 0.95])
    layer = np.stack([gx.ravel(), gy.ravel(), np.full(10, 0.3)], axis=1)
    outliers = np.concatenate([layer, layer * [1, 1, -1]])  # 15 spacings off the plane, farther from each other
    raw = np.concatenate([plane, nan_rows, dups, near, outliers])
    order = rng.permutation(len(raw))
    c = clean_cloud(raw[order])
    assert c.removed == {"non_finite": 100, "duplicates": 200, "thinned": 0, "near_duplicates": 50, "outliers": 20}
    assert len(c.points) == 2500 and np.array_equal(c.points, raw[order][c.index])
    assert np.allclose(np.sort(c.points, axis=0), np.sort(plane, axis=0))
    assert c.spacing == pytest.approx(point_spacing(plane))
    # a switched-off step removes nothing
    c0 = clean_cloud(raw[order], outlier_ratio=0, merge_tolerance=0)
    assert c0.removed["outliers"] == 0 and c0.removed["near_duplicates"] == 0 and len(c0.points) == 2570


def test_outlier_test_spares_sparse_regions():
    """Density falls by 16x across the cloud; the density-relative test removes no point of it."""
    a = plane_grid(40, 0.01)
    b = plane_grid(10, 0.04) + [0.5, 0, 0]
    assert clean_cloud(np.concatenate([a, b])).removed["outliers"] == 0


def test_thinning_keeps_input_rows_and_bounds_the_count(rng):
    pts = rng.random((20000, 3)) * [1, 1, 0.01]
    c = clean_cloud(pts, max_points=3000)
    assert 2700 <= len(c.points) <= 3000 and c.voxel > 0 and c.removed["thinned"] == 20000 - len(c.points)
    assert np.array_equal(c.points, pts[c.index]) and len(np.unique(c.index)) == len(c.index)


def test_clean_cloud_bad_input():
    with pytest.raises(ValueError, match=r"expected shape \(N, 3\)"):
        clean_cloud(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="expected at least 16 usable points, got 0 of 30 rows"):
        clean_cloud(np.full((30, 3), np.nan))
    with pytest.raises(ValueError, match="got 1 of 40 rows"):
        clean_cloud(np.zeros((40, 3)))


def test_estimate_normals_names_the_cleaning_function():
    pts, _ = fibonacci_sphere(200)
    with pytest.raises(ValueError, match="adafit.clean_cloud"):
        estimate_normals(np.concatenate([pts, pts[:3]]), "pca", k=16)
    pts[4] = np.nan
    with pytest.raises(ValueError, match="adafit.clean_cloud"):
        estimate_normals(pts, "pca", k=16)
