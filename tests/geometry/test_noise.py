"""The no-ground-truth noise estimate that decides whether the pipelines denoise."""

import numpy as np
import pytest

from adafit.geometry.noise import estimate_noise
from tests.conftest import fibonacci_sphere


def grid_plane(n_side=120, spacing=1.0):
    u, v = np.meshgrid(np.arange(n_side) * spacing, np.arange(n_side) * spacing)
    return np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], 1)


def test_clean_plane_has_zero_thickness():
    est = estimate_noise(grid_plane() + np.array([0.0, 0.0, 3.0]))
    assert est.thickness < 1e-9 and est.relative < 1e-9
    assert est.diagonal == pytest.approx(119 * np.sqrt(2))


def test_small_normal_noise_thickness_is_its_std(rng):
    # spacing 1, k = 64 neighbours span radius ~4.5 >> sigma: the plane fit leaves the noise itself
    pts = grid_plane()
    sigma = 0.05
    pts[:, 2] = rng.normal(0.0, sigma, len(pts))
    est = estimate_noise(pts, k=64)
    assert est.thickness == pytest.approx(sigma, rel=0.1)


def test_relative_thickness_is_scale_and_translation_free(rng):
    pts, _ = fibonacci_sphere(20000, radius=1.0, rng=rng)
    noisy = pts + rng.uniform(-0.01, 0.01, pts.shape)
    a = estimate_noise(noisy)
    b = estimate_noise(noisy * 7.5 + np.array([10.0, -4.0, 2.0]))
    assert b.relative == pytest.approx(a.relative, rel=1e-6)
    assert b.thickness == pytest.approx(7.5 * a.thickness, rel=1e-6)


def test_noise_raises_relative_thickness_over_the_auto_threshold(rng):
    from pipelines.config import DenoiseConfig

    pts, _ = fibonacci_sphere(20000, radius=1.0, rng=rng)
    clean = estimate_noise(pts).thickness_per_diagonal
    noisy = estimate_noise(pts + rng.uniform(-0.03, 0.03, pts.shape)).thickness_per_diagonal  # 3% of the radius
    assert clean < DenoiseConfig().auto_threshold < noisy


def test_too_few_points_raise():
    with pytest.raises(ValueError, match="at least 16"):
        estimate_noise(np.random.default_rng(0).normal(size=(10, 3)))
