"""The noise floor (research/floor.py) against a naive loop, analytic surfaces and its own inequality."""

import numpy as np
import pytest

from research.floor import posterior_normals, rms_angle_bound


def naive_posterior(q, pts, nrm, h):
    """Box membership, mean n n^T and its top eigenpair, one query at a time."""
    out_n, out_s, out_c = [], [], []
    for p in q:
        inside = np.all(np.abs(pts - p) <= h, axis=1)
        m = sum(np.outer(n, n) for n in nrm[inside]) / inside.sum()
        w, v = np.linalg.eigh(m)
        out_n.append(v[:, -1])
        out_s.append(1 - w[-1])
        out_c.append(inside.sum())
    return np.array(out_n), np.array(out_s), np.array(out_c)


def test_matches_a_naive_loop():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (3000, 3))
    nrm = rng.normal(size=(3000, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    q = rng.uniform(-0.8, 0.8, (40, 3))
    got = posterior_normals(q, pts, nrm, 0.3, chunk=7)
    n, s, c = naive_posterior(q, pts, nrm, 0.3)
    np.testing.assert_array_equal(got.counts, c)
    np.testing.assert_allclose(got.expected_sin2, s, atol=1e-12)
    np.testing.assert_allclose(np.abs((got.normals * n).sum(1)), 1.0, atol=1e-9)


def test_plane_has_no_floor():
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-1, 1, (20000, 2)), np.zeros(20000)]
    q = pts[:200] + rng.uniform(-0.02, 0.02, (200, 3))
    got = posterior_normals(q, pts, np.tile([0, 0, -1.0], (20000, 1)), 0.02)
    np.testing.assert_allclose(np.abs(got.normals[:, 2]), 1.0, atol=1e-12)
    assert got.expected_sin2.max() < 1e-12
    assert rms_angle_bound(got.expected_sin2) < 1e-4


def test_right_angled_crease_at_its_edge():
    """A box centred on the edge of two perpendicular half-planes holds equal areas of both: the least expected
    squared sine is 1/2, and the least RMS angle 45 degrees (the bisector's)."""
    rng = np.random.default_rng(2)
    n = 400000
    top = np.c_[rng.uniform(0, 1, n), rng.uniform(-1, 1, n), np.zeros(n)]       # z = 0, x >= 0
    side = np.c_[np.zeros(n), rng.uniform(-1, 1, n), rng.uniform(-1, 0, n)]     # x = 0, z <= 0
    pts = np.r_[top, side]
    nrm = np.r_[np.tile([0, 0, 1.0], (n, 1)), np.tile([1.0, 0, 0], (n, 1))]
    q = np.c_[np.zeros(20), np.linspace(-0.5, 0.5, 20), np.zeros(20)]
    got = posterior_normals(q, pts, nrm, 0.05)
    np.testing.assert_allclose(got.expected_sin2, 0.5, atol=0.03)
    assert rms_angle_bound(got.expected_sin2) == pytest.approx(45.0, abs=1.5)


def test_no_estimate_beats_the_bound():
    """For random normal sets and random estimates, the mean squared angle stays above the bound's square."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        nrm = rng.normal(size=(50, 3)) + rng.uniform(0, 3) * np.array([0, 0, 1.0])
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        got = posterior_normals(np.zeros((1, 3)), rng.uniform(-0.1, 0.1, (50, 3)), nrm, 1.0)
        bound = np.radians(rms_angle_bound(got.expected_sin2))
        for m in np.r_[rng.normal(size=(200, 3)), got.normals, nrm]:
            m = m / np.linalg.norm(m)
            theta = np.arccos(np.clip(np.abs(nrm @ m), 0, 1))
            assert np.sqrt(np.mean(theta**2)) >= bound - 1e-9


def test_empty_box_keeps_a_lower_bound():
    pts = np.array([[0, 0, 0.0], [1, 0, 0]])
    nrm = np.array([[0, 0, 1.0], [0, 1, 0]])
    got = posterior_normals(np.array([[0.9, 0.5, 0], [0.02, 0, 0]]), pts, nrm, 0.05)
    np.testing.assert_array_equal(got.counts, [0, 1])
    np.testing.assert_allclose(got.expected_sin2, [0, 0], atol=1e-12)
    np.testing.assert_allclose(np.abs(got.normals), [[0, 1, 0], [0, 0, 1]], atol=1e-12)


def test_bad_input_raises():
    pts, nrm = np.zeros((4, 3)), np.tile([0, 0, 1.0], (4, 1))
    with pytest.raises(ValueError, match="half-width"):
        posterior_normals(pts, pts, nrm, 0.0)
    with pytest.raises(ValueError, match="chunk"):
        posterior_normals(pts, pts, nrm, 0.1, chunk=0)
    with pytest.raises(ValueError, match="normals"):
        posterior_normals(pts, pts, nrm[:3], 0.1)
    with pytest.raises(ValueError, match="squared sines"):
        rms_angle_bound(np.array([1.5]))
    with pytest.raises(ValueError, match="squared sines"):
        rms_angle_bound(np.array([]))
