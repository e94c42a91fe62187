"""Poisson on analytic surfaces, normal-guided denoising, orientation and surface distances."""

import numpy as np
import pytest

from adafit.geometry.denoise import (
    HELD_CLASS,
    HELD_FEW,
    HELD_GRAZING,
    HELD_NOT_SURFACE,
    MOVED,
    group_neighbours,
    guarded_update,
    neighbourhood_shape,
    noise_histogram,
    noise_level,
    normal_guided_update,
    surface_test,
)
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


UP = np.array([0.0, 0.0, 1.0])
TEST = {"k": 20, "max_noise_ratio": 2.0, "quantile": 0.1, "max_move": 3.0}


def noisy_plane(rng, n=6000, side=40.0, sigma=0.03):
    """A jittered grid of about 0.5 spacing on z = 0 with vertical noise: (points, true heights)."""
    xy = rng.uniform(0, side, size=(n, 2))
    return np.column_stack([xy, rng.normal(0, sigma, n)]), np.zeros(n)


def denoise(points, normals, groups=None, directions=None, **kw):
    groups = np.zeros(len(points), dtype=int) if groups is None else groups
    t = surface_test(points, groups, normals=normals, directions=directions, **{**TEST, **kw})
    return guarded_update(points, normals, t.neighbours, t.limit, directions=directions), t


def test_group_neighbours_match_brute_force_within_each_group(rng):
    p = rng.normal(size=(200, 3))
    g = rng.integers(-1, 3, 200)
    idx = group_neighbours(p, g, 6)
    for i in range(200):
        if g[i] < 0:
            assert (idx[i] == i).all()
            continue
        same = np.flatnonzero(g == g[i])
        ref = same[np.argsort(np.linalg.norm(p[same] - p[i], axis=1))[:6]]
        assert set(idx[i]) == set(ref)


def test_neighbourhood_shape_is_the_plane_residual_and_tells_a_line_from_a_patch(rng):
    patch = np.column_stack([rng.uniform(-1, 1, (500, 2)), rng.normal(0, 0.01, 500)])
    line = np.column_stack([np.linspace(-1, 1, 500), rng.normal(0, 0.01, (500, 2))])
    all_of = np.tile(np.arange(500), (1, 1))
    shape = neighbourhood_shape(patch, all_of)
    assert shape.noise[0] == pytest.approx(0.01, rel=0.1) and shape.spread[0] > 0.8
    assert abs(shape.normal[0, 2]) > 0.999  # the plane z = 0
    assert neighbourhood_shape(line, all_of).spread[0] < 0.05


def test_noise_level_is_the_quantile_to_a_bin_and_adds_up_over_parts(rng):
    v = rng.lognormal(-3, 0.5, 10000)
    h = noise_histogram(v)
    assert noise_level(h, 0.1) == pytest.approx(np.quantile(v, 0.1), rel=0.011)
    assert (noise_histogram(v[:4000]) + noise_histogram(v[4000:]) == h).all()
    assert noise_level(np.zeros_like(h), 0.1) == 0.0


def test_guarded_update_matches_a_slow_reference(rng):
    p = rng.normal(size=(40, 3))
    n = rng.normal(size=(40, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    r = rng.normal(size=(40, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    idx = np.argsort(((p[:, None] - p[None]) ** 2).sum(-1), axis=1)[:, :6]
    limit = rng.uniform(0, 0.3, 40)
    limit[:5] = 0
    out = guarded_update(p, n, idx, limit, iterations=3, directions=r, range_angle=60.0)
    ref = p.copy()
    for _ in range(3):
        nxt = ref.copy()
        for i in range(40):
            if limit[i] == 0:
                continue
            js = [j for j in idx[i] if abs(n[i] @ n[j]) >= np.cos(np.radians(60))]
            m = sum((np.outer(n[j], n[j]) + np.outer(n[i], n[i])) @ (ref[j] - ref[i]) for j in js) / (3 * len(js))
            q = ref[i] + (n[i] @ m) / (n[i] @ r[i]) * r[i]
            off = q - p[i]
            dist = np.linalg.norm(off)
            nxt[i] = q if dist <= limit[i] else p[i] + off * (limit[i] / dist)
        ref = nxt
    np.testing.assert_allclose(out, ref, atol=1e-12)
    free = guarded_update(p, n, idx, np.full(40, np.inf), iterations=2)
    np.testing.assert_allclose(free, normal_guided_update(p, n, neighbours=idx, iterations=2), atol=1e-12)


def test_a_noisy_plane_gets_its_noise_reduced_along_the_range_and_within_the_bound(rng):
    pts, _ = noisy_plane(rng)
    nz = np.tile(UP, (len(pts), 1))
    for directions in (None, nz):
        out, t = denoise(pts, nz, directions=directions)
        assert (t.held == MOVED).mean() > 0.97
        assert np.sqrt(np.mean(out[:, 2] ** 2)) < 0.4 * np.sqrt(np.mean(pts[:, 2] ** 2))
        move = np.linalg.norm(out - pts, axis=1)
        assert (move <= 3.0 * t.noise + 1e-12).all()  # bounded by the stated noise estimate
        assert t.level[0] == pytest.approx(0.03, rel=0.3)
        if directions is not None:
            np.testing.assert_allclose(out[:, :2], pts[:, :2], atol=1e-12)  # moved along the range only


def test_a_box_a_few_spacings_wide_keeps_its_height(rng):
    pts, _ = noisy_plane(rng)
    box = (np.abs(pts[:, 0] - 20) < 1.0) & (np.abs(pts[:, 1] - 20) < 1.0)  # 2 m wide, about 4 spacings
    pts[box, 2] += 1.5
    nz = np.tile(UP, (len(pts), 1))
    out, t = denoise(pts, nz, directions=nz)
    assert (t.held[box] == HELD_NOT_SURFACE).mean() > 0.9
    assert np.abs(out[box, 2] - pts[box, 2]).max() < 0.1
    assert abs(out[box, 2].mean() - pts[box, 2].mean()) < 0.01
    unbounded = normal_guided_update(pts, nz, k=20)
    assert unbounded[box, 2].mean() < pts[box, 2].mean() - 0.3  # what the plain update does to it


def test_a_random_volumetric_blob_is_left_alone(rng):
    pts, _ = noisy_plane(rng)
    blob = rng.uniform([15, 15, 3], [25, 25, 8], size=(3000, 3))
    cloud = np.vstack([pts, blob])
    nrm = rng.normal(size=cloud.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[: len(pts)] = UP
    out, t = denoise(cloud, nrm)
    inside = np.arange(len(cloud)) >= len(pts)
    assert (t.held[inside] == HELD_NOT_SURFACE).mean() > 0.97
    assert np.linalg.norm(out[inside] - cloud[inside], axis=1).max() <= (3.0 * t.noise[inside]).max()
    assert np.median(np.linalg.norm(out[inside] - cloud[inside], axis=1)) == 0.0


def test_held_classes_and_small_groups_never_move_and_walls_are_not_lifted(rng):
    pts, _ = noisy_plane(rng)
    g = np.zeros(len(pts), dtype=int)
    g[:500] = -1
    g[500:510] = 7  # ten points of a class: too few to fit
    nz = np.tile(UP, (len(pts), 1))
    out, t = denoise(pts, nz, groups=g, directions=nz)
    assert (t.held[:500] == HELD_CLASS).all() and (t.held[500:510] == HELD_FEW).all()
    np.testing.assert_array_equal(out[:510], pts[:510])
    wall = np.column_stack([rng.uniform(0, 20, 3000), rng.normal(0, 0.03, 3000), rng.uniform(0, 10, 3000)])
    ny = np.tile([0.0, 1.0, 0.0], (3000, 1))
    out, t = denoise(wall, ny, directions=np.tile(UP, (3000, 1)))
    assert (t.held == HELD_GRAZING).all()
    np.testing.assert_array_equal(out, wall)
