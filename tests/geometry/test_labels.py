"""Training-label geometry against naive loops on surfaces whose answer is known."""

import numpy as np
import pytest

from adafit.geometry.labels import nearest_reference_normals, normal_variation


def crease(n=2000, seed=0):
    """Two half-planes meeting at a right angle along the y axis: z = 0 for x < 0, x = 0 for z > 0."""
    rng = np.random.default_rng(seed)
    a = np.c_[-rng.random(n), rng.random(n), np.zeros(n)]
    b = np.c_[np.zeros(n), rng.random(n), rng.random(n)]
    nrm = np.r_[np.tile([0.0, 0, 1], (n, 1)), np.tile([1.0, 0, 0], (n, 1))]
    return np.r_[a, b], nrm


def test_nearest_reference_normals_match_a_loop_and_swap_sides():
    ref, ref_n = crease(500)
    rng = np.random.default_rng(1)
    pts = ref + rng.uniform(-0.2, 0.2, ref.shape)
    got = nearest_reference_normals(pts, ref, ref_n)
    want = np.array([ref_n[np.argmin(((ref - p) ** 2).sum(1))] for p in pts])
    np.testing.assert_array_equal(got, want)
    # a point moved from the floor to beside the wall takes the wall's normal
    near_wall = nearest_reference_normals([[0.01, 0.5, 0.5]], ref, ref_n)
    np.testing.assert_allclose(near_wall, [[1.0, 0, 0]])


def test_normal_variation_is_zero_on_a_plane_and_high_at_a_crease_and_matches_a_loop():
    pts, nrm = crease(1000)
    v = normal_variation(pts, nrm, k=16)
    flat = (pts[:, 0] < -0.3) | (pts[:, 2] > 0.3)
    assert v.shape == (2000,) and np.all(v[flat] == 0)
    edge = np.abs(pts[:, 0]) + pts[:, 2] < 0.01
    assert v[edge].min() > 0.2  # a right angle: sin² = 1 for the neighbours across it
    k = 16
    want = []
    for p, n in zip(pts, nrm):
        idx = np.argsort(((pts - p) ** 2).sum(1), kind="stable")[:k]
        want.append(np.mean(1 - (nrm[idx] @ n) ** 2))
    np.testing.assert_allclose(v, want, atol=1e-12)


def test_label_geometry_rejects_bad_input():
    pts, nrm = crease(10)
    with pytest.raises(ValueError, match="reference normals"):
        nearest_reference_normals(pts, pts, nrm[:5])
    with pytest.raises(ValueError, match="1 <= k"):
        normal_variation(pts, nrm, k=0)
    with pytest.raises(ValueError, match="points"):
        normal_variation(np.full((20, 3), np.nan), nrm, k=4)
