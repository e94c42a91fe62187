"""Poisson on analytic surfaces, normal-guided denoising, orientation and surface distances."""

import numpy as np
import pytest

from adafit.geometry.denoise import normal_guided_update
from tests.conftest import fibonacci_sphere


def test_denoising_reduces_radial_error(rng):
    pts, nrm = fibonacci_sphere(5000, rng=rng)
    noisy = pts + rng.normal(scale=0.01, size=pts.shape)
    before = np.abs(np.linalg.norm(noisy, axis=1) - 1)
    after = np.abs(np.linalg.norm(normal_guided_update(noisy, nrm, k=15, iterations=15), axis=1) - 1)
    assert after.mean() < 0.5 * before.mean()
    # flipping normal signs changes nothing (the update uses n n^T)
    flipped = nrm * rng.choice([-1, 1], size=(5000, 1))
    np.testing.assert_allclose(normal_guided_update(noisy, flipped), normal_guided_update(noisy, nrm))


def test_denoise_update_matches_the_formula(rng):
    p = rng.normal(size=(30, 3))
    n = rng.normal(size=(30, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    idx = np.argsort(((p[:, None] - p[None]) ** 2).sum(-1), axis=1)[:, :5]
    out = normal_guided_update(p, n, neighbours=idx, iterations=1)
    ref = p.copy()
    for i in range(30):
        acc = sum((np.outer(n[j], n[j]) + np.outer(n[i], n[i])) @ (p[j] - p[i]) for j in idx[i])
        ref[i] = p[i] + acc / (3 * 5)
    np.testing.assert_allclose(out, ref, atol=1e-12)


def test_feature_safe_update_keeps_a_thin_slab_apart_and_smooths_a_single_sheet(rng):
    """Two noisy parallel sheets 0.1 apart (a thin slab): the wide update pulls them together, the
    feature-safe one keeps the narrow result there; on one noisy sheet it smooths like the wide one."""
    from adafit.geometry.denoise import feature_safe_update, normal_guided_update

    xy = rng.uniform(0, 1, size=(8000, 2))
    side = np.where(np.arange(8000) < 4000, 0.05, -0.05)
    noise = rng.uniform(-0.02, 0.02, size=8000)
    slab = np.column_stack([xy, side + noise])
    nz = np.tile([0.0, 0.0, 1.0], (8000, 1))
    gap = lambda p: p[:4000, 2].mean() - p[4000:, 2].mean()
    kw = {"k": 15, "iterations": 15}
    narrow = normal_guided_update(slab, nz, **kw)
    wide = normal_guided_update(slab, nz, k=120, iterations=15)
    safe = feature_safe_update(slab, nz, k_wide=120, scale=0.012, max_disagreement=1.5, **kw)
    assert gap(wide) < 0.08 < gap(narrow)  # the wide neighbourhood reaches across the slab
    assert abs(gap(safe) - gap(narrow)) < 0.005
    sheet = np.column_stack([xy, noise])
    err = lambda p: np.abs(p[:, 2]).mean()
    safe_sheet = feature_safe_update(sheet, nz, k_wide=120, scale=0.012, max_disagreement=1.5, **kw)
    assert err(safe_sheet) == pytest.approx(err(normal_guided_update(sheet, nz, k=120, iterations=15)), rel=0.05)
    assert err(safe_sheet) < err(normal_guided_update(sheet, nz, **kw))
    with pytest.raises(ValueError, match="k_wide"):
        feature_safe_update(sheet, nz, k_wide=10, scale=0.01, max_disagreement=1.5, **kw)
    with pytest.raises(ValueError, match="scale"):
        feature_safe_update(sheet, nz, k_wide=30, scale=float("nan"), max_disagreement=1.5, **kw)
