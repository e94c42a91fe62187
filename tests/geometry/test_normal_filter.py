"""Normal filtering against a naive loop, a noisy sphere and a sharp crease whose normals are known."""

import numpy as np
import pytest

from adafit.geometry.normal_filter import filter_normals
from adafit.normals import estimate_normals


def angles_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.abs((a * b).sum(1)), 0, 1)))


def noisy_sphere(n=6000, noise=0.01, seed=0):
    rng = np.random.default_rng(seed)
    truth = rng.normal(size=(n, 3))
    truth /= np.linalg.norm(truth, axis=1, keepdims=True)
    return truth + rng.normal(scale=noise, size=truth.shape), truth


def crease(n=3000, noise=0.003, seed=0):
    """Two unit squares meeting at a right angle along the y axis, with exact normals."""
    rng = np.random.default_rng(seed)
    a = np.c_[-rng.random(n), rng.random(n), np.zeros(n)]
    b = np.c_[np.zeros(n), rng.random(n), rng.random(n)]
    truth = np.r_[np.tile([0.0, 0, 1], (n, 1)), np.tile([1.0, 0, 0], (n, 1))]
    return np.r_[a, b] + rng.normal(scale=noise, size=(2 * n, 3)), truth


def naive_filter(points, normals, i, k, sigma, mode, sources=None):
    """The filter of point i, written out; ``sources``: the indices its neighbours are drawn from."""
    pool = np.arange(len(points)) if sources is None else np.asarray(sources)
    d_all = np.linalg.norm(points[pool] - points[i], axis=1)
    order = np.argsort(d_all, kind="stable")[:k]
    nb, d = pool[order], d_all[order]
    radius = d.max()
    angle = np.arccos(np.clip(np.abs(normals[nb] @ normals[i]), 0, 1))
    w = np.exp(-(d / radius) ** 2 - (angle / sigma) ** 2)
    if mode == "average":
        s = np.where(normals[nb] @ normals[i] < 0, -1.0, 1.0)
        v = (w * s) @ normals[nb] + (0.0 if i in nb else 1.0) * normals[i]
    else:
        mean = w @ points[nb] / w.sum()
        c = points[nb] - mean
        v = np.linalg.eigh((c * w[:, None]).T @ c)[1][:, 0]
    v /= np.linalg.norm(v)
    return v if v @ normals[i] >= 0 else -v


@pytest.mark.parametrize("mode", ["average", "pca"])
def test_filter_matches_a_naive_loop(mode):
    pts, _ = noisy_sphere(800)
    n0 = estimate_normals(pts, "pca", k=16)
    n0[::3] *= -1  # signs must not matter
    query = np.arange(0, 800, 37)
    got = filter_normals(pts, n0, k=40, sigma_angle=0.3, mode=mode, query=query, batch_size=7)
    want = np.array([naive_filter(pts, n0, i, 40, 0.3, mode) for i in query])
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert np.all((got * n0[query]).sum(1) > 0)


@pytest.mark.parametrize("mode", ["average", "pca"])
def test_filter_over_sources_matches_a_naive_loop_and_widens_the_support(mode):
    """Neighbours drawn from a random quarter of the cloud; queries inside and outside the sources."""
    from adafit.geometry.knn import random_sources

    pts, truth = noisy_sphere(3000, noise=0.03)
    n0 = estimate_normals(pts, "pca", k=16)
    n0[::3] *= -1
    src = random_sources(len(pts), 0.25, seed=4)
    assert len(src) == 750 and np.all(np.diff(src) > 0)
    query = np.arange(0, 3000, 97)
    assert 0 < np.isin(query, src).sum() < len(query)
    got = filter_normals(pts, n0, k=30, sigma_angle=0.5, mode=mode, query=query, sources=src, batch_size=5)
    want = np.array([naive_filter(pts, n0, i, 30, 0.5, mode, sources=src) for i in query])
    np.testing.assert_allclose(got, want, atol=1e-9)
    if mode == "average":  # 30 neighbours from a quarter span what 120 do: fewer votes over the same support
        rms = {(s is None, k): np.sqrt(np.mean(angles_deg(filter_normals(pts, n0, k=k, sources=s), truth) ** 2))
               for s, k in ((src, 30), (None, 30), (None, 120))}
        assert rms[(True, 120)] < rms[(False, 30)] < rms[(True, 30)]
    with pytest.raises(ValueError, match="the sources"):
        filter_normals(pts, n0, k=751, sources=src)
    with pytest.raises(ValueError, match="fraction"):
        random_sources(10, 0.0)


@pytest.mark.parametrize("mode", ["average", "pca"])
def test_filter_lowers_the_error_of_small_support_normals_on_a_noisy_sphere(mode):
    pts, truth = noisy_sphere()
    n0 = estimate_normals(pts, "pca", k=16)
    before = np.sqrt(np.mean(angles_deg(n0, truth) ** 2))
    after = np.sqrt(np.mean(angles_deg(filter_normals(pts, n0, k=96, mode=mode), truth) ** 2))
    assert after < 0.6 * before


@pytest.mark.parametrize("mode", ["average", "pca"])
def test_filter_keeps_a_sharp_crease_that_a_plain_wide_fit_rounds(mode):
    pts, truth = crease()
    near = np.abs(pts[:, 0]) + np.abs(pts[:, 2]) < 0.05  # within a few spacings of the edge
    n0 = estimate_normals(pts, "pca", k=12)
    filtered = filter_normals(pts, n0, k=128, sigma_angle=0.3, mode=mode)
    wide = estimate_normals(pts, "pca", k=128)
    kept = np.median(angles_deg(filtered, truth)[near])
    rounded = np.median(angles_deg(wide, truth)[near])
    assert kept < 10 < rounded
    # without the range kernel (a huge sigma) the filter rounds the edge too
    blurred = filter_normals(pts, n0, k=128, sigma_angle=1e3, mode=mode)
    assert np.median(angles_deg(blurred, truth)[near]) > 2 * kept


def test_filter_rejects_bad_input():
    pts, _ = noisy_sphere(100)
    n0 = estimate_normals(pts, "pca", k=16)
    with pytest.raises(ValueError, match="k with 2 <= k"):
        filter_normals(pts, n0, k=1)
    with pytest.raises(ValueError, match="k with 2 <= k"):
        filter_normals(pts, n0, k=101)
    with pytest.raises(ValueError, match="sigma_angle"):
        filter_normals(pts, n0, k=10, sigma_angle=0.0)
    with pytest.raises(ValueError, match="sigma_angle"):
        filter_normals(pts, n0, k=10, sigma_angle=float("nan"))
    with pytest.raises(ValueError, match="mode"):
        filter_normals(pts, n0, k=10, mode="median")
    with pytest.raises(ValueError, match="normals"):
        filter_normals(pts, n0[:50], k=10)


def test_smooth_auto_filters_a_noisy_cloud_and_leaves_a_clean_one_alone():
    from adafit.normals import smoothing_applies

    clean, truth = noisy_sphere(20000, noise=0.0)
    noisy, _ = noisy_sphere(20000, noise=0.06)
    assert not smoothing_applies(clean) and smoothing_applies(noisy)
    np.testing.assert_array_equal(estimate_normals(clean, "pca", k=32, smooth="auto"),
                                  estimate_normals(clean, "pca", k=32, smooth="never"))
    query = np.arange(0, 20000, 97)
    plain = estimate_normals(noisy, "pca", k=64, query=query, smooth="never")
    smoothed = estimate_normals(noisy, "pca", k=64, query=query, smooth="auto")
    rms = lambda n: np.sqrt(np.mean(angles_deg(n, truth[query]) ** 2))
    assert rms(smoothed) < 0.6 * rms(plain)


def test_smoothing_at_query_points_equals_smoothing_everywhere():
    pts, _ = noisy_sphere(3000, noise=0.03)
    query = np.array([5, 17, 2999, 400, 17])
    everywhere = estimate_normals(pts, "pca", k=24, smooth="always")
    np.testing.assert_allclose(estimate_normals(pts, "pca", k=24, smooth="always", query=query), everywhere[query],
                               atol=1e-12)


def test_smooth_rejects_an_unknown_choice():
    pts, _ = noisy_sphere(500)
    with pytest.raises(ValueError, match="smooth"):
        estimate_normals(pts, "pca", k=16, smooth="on")
    doubled = np.r_[pts, pts[:5]]
    for query in (None, [0, 3]):  # the smoothed path keeps the plain path's duplicate check
        with pytest.raises(ValueError, match="clean_cloud"):
            estimate_normals(doubled, "pca", k=16, smooth="always", query=query)


def test_smooth_auto_leaves_a_thin_clean_plate_alone():
    from adafit.geometry.noise import estimate_noise
    from adafit.normals import smoothing_applies

    rng = np.random.default_rng(0)
    n = 20000
    faces = [np.c_[rng.random((n, 2)), np.full(n, z)] for z in (0.0, 0.03)]  # a plate 0.03 thick, 4x the spacing
    plate = np.r_[faces[0], faces[1]]
    # its 256-neighbourhoods span both faces and look as thick as a noisy surface's
    assert estimate_noise(plate, k=256).relative > 0.22
    assert not smoothing_applies(plate)
    noisy = plate + rng.normal(scale=0.01, size=plate.shape)
    assert smoothing_applies(noisy)

