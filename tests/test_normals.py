"""PCA frames and the estimate_normals interface on spheres with known normals (as pytorch3d's
test_points_normals: randomly scaled and moved), plus every bad input."""

import numpy as np
import pytest
import torch

from adafit import estimate_normals
from adafit.baselines import cgal_available
from adafit.geometry.frames import orient_axes_by_first_moment, pca_frames, to_height_field_frame
from adafit.geometry.knn import knn_points
from adafit.geometry.patches import extract_patches
from evaluation.metrics import angle_errors
from tests.conftest import fibonacci_sphere, random_rotation


def naive_knn(points, queries, k):
    d = np.linalg.norm(queries[:, None] - points[None], axis=-1)
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(d, idx, 1), idx


def test_knn_matches_brute_force(rng):
    pts = rng.normal(size=(300, 3))
    q = rng.normal(size=(20, 3))
    d, idx = knn_points(pts, q, 7)
    d_ref, idx_ref = naive_knn(pts, q, 7)
    np.testing.assert_allclose(d, d_ref, atol=1e-12)
    np.testing.assert_array_equal(idx, idx_ref)
    with pytest.raises(ValueError, match="k <= number of points"):
        knn_points(pts, q, 301)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_patches_match_a_loop_over_queries(rng, dtype):
    # far from the origin, as a scan in UTM coordinates: centring happens before scaling, in float64
    pts = (rng.normal(size=(400, 3)) + [5e5, 4e6, 10.0]).astype(dtype)
    query = rng.choice(len(pts), size=25, replace=False)
    got = extract_patches(pts, query, 9)
    assert got.points.dtype == torch.float64 and got.points.shape == (25, 9, 3)
    for row, qi in enumerate(query):
        p = pts.astype(np.float64)
        d = np.linalg.norm(p - p[qi], axis=1)
        nearest = np.argsort(d, kind="stable")[:9]
        np.testing.assert_array_equal(got.idx[row], nearest)
        np.testing.assert_allclose(got.radius[row].item(), d[nearest[-1]], rtol=1e-12)
        np.testing.assert_allclose(got.points[row].numpy(), (p[nearest] - p[qi]) / d[nearest[-1]], atol=1e-12)
    assert np.allclose(got.points[:, 0].numpy(), 0.0)
    assert extract_patches(pts, query, 9, dtype=torch.float32).points.dtype == torch.float32


def test_patches_from_sources_match_a_loop_over_queries(rng):
    """With ``sources``: the query itself first, then its nearest sources other than itself, whether the
    query is a source or not."""
    pts = rng.normal(size=(400, 3)) + [5e5, 4e6, 10.0]
    sources = np.sort(rng.choice(len(pts), size=120, replace=False))
    inside = rng.choice(sources, size=10, replace=False)
    outside = rng.choice(np.setdiff1d(np.arange(len(pts)), sources), size=10, replace=False)
    query = np.concatenate([inside, outside])
    got = extract_patches(pts, query, 9, sources=sources)
    for row, qi in enumerate(query):
        others = sources[sources != qi]
        d = np.linalg.norm(pts[others] - pts[qi], axis=1)
        nearest = np.concatenate([[qi], others[np.argsort(d, kind="stable")[:8]]])
        np.testing.assert_array_equal(got.idx[row], nearest)
        radius = np.linalg.norm(pts[nearest[-1]] - pts[qi])
        np.testing.assert_allclose(got.radius[row].item(), radius, rtol=1e-12)
        np.testing.assert_allclose(got.points[row].numpy(), (pts[nearest] - pts[qi]) / radius, atol=1e-12)
    # every source: the same patches as without sources on the sub-cloud
    sub = extract_patches(pts[sources], np.arange(len(sources)), 9)
    np.testing.assert_array_equal(extract_patches(pts, sources, 9, sources=sources).idx, sources[sub.idx])


def test_pca_frame_of_plane_and_naive_eigh(rng):
    pts = rng.normal(size=(4, 50, 3)) * np.array([3.0, 1.0, 0.0])
    rot = random_rotation(rng)
    t = torch.from_numpy(pts @ rot.T)
    frame = pca_frames(t)
    n = frame.axes[..., 0].numpy()
    assert angle_errors(n, np.repeat(rot[:, 2][None], 4, 0)).max() < 1e-6
    # against numpy on the covariance
    for b in range(4):
        w, _v = np.linalg.eigh(np.cov(t[b].numpy().T, bias=True))
        np.testing.assert_allclose(frame.eigenvalues[b].numpy(), w, atol=1e-10)
    assert np.allclose(torch.det(frame.axes).numpy(), 1.0)


def test_degenerate_neighbourhoods_raise():
    t = torch.linspace(0, 1, 20, dtype=torch.float64)
    collinear = torch.stack([t, 2 * t, -t], -1)[None]
    with pytest.raises(ValueError, match="degenerate"):
        pca_frames(collinear)
    with pytest.raises(ValueError, match="degenerate"):
        pca_frames(torch.ones(1, 10, 3, dtype=torch.float64))


def test_frames_rotate_with_the_patch(rng):
    # sign-fixed frames are equivariant: a rotated patch has rotated axes, identical local coordinates
    p = torch.from_numpy(rng.normal(size=(5, 64, 3)) * np.array([2.0, 1.0, 0.1]) + np.array([0.3, 0.2, 0.05]))
    rot = torch.from_numpy(random_rotation(rng))
    a1 = orient_axes_by_first_moment(p, pca_frames(p).axes)
    a2 = orient_axes_by_first_moment(p @ rot.T, pca_frames(p @ rot.T).axes)
    assert torch.allclose(rot @ a1, a2, atol=1e-8)
    assert torch.allclose(to_height_field_frame(p, a1), to_height_field_frame(p @ rot.T, a2), atol=1e-8)


METHODS = ["pca", "jet", "open3d"] + (["cgal-jet", "cgal-pca"] if cgal_available() else [])


@pytest.mark.parametrize("method", METHODS)
def test_sphere_normals_scaled_and_moved(method, rng):
    radius = rng.uniform(0.1, 10.0)
    centre = rng.normal(size=3) * 5
    pts, nrm = fibonacci_sphere(4000, radius=radius, centre=centre, rng=rng)
    est = estimate_normals(pts, method, k=20)
    assert est.shape == pts.shape
    np.testing.assert_allclose(np.linalg.norm(est, axis=1), 1.0, atol=1e-9)
    err = angle_errors(est, nrm)
    # PCA on a sphere with ~20 neighbours: a curvature bias of a few degrees at most; jets far less
    limit = {"pca": 3.0, "open3d": 3.0, "cgal-pca": 3.0, "jet": 0.3, "cgal-jet": 0.5}[method]
    assert err.max() < limit, (method, err.max())
    if method == "jet":
        assert err.mean() < 0.05


def test_query_subset_equals_full_result(rng):
    pts, _ = fibonacci_sphere(2000, rng=rng)
    q = rng.choice(2000, size=50, replace=False)
    for method in ("pca", "jet", "open3d"):
        full = estimate_normals(pts, method, k=16)
        sub = estimate_normals(pts, method, k=16, query=q)
        np.testing.assert_allclose(sub, full[q], atol=1e-10)


def test_an_empty_query_gives_no_normals_but_the_cloud_is_still_checked(rng):
    pts, _ = fibonacci_sphere(2000, rng=rng)
    for method in ("pca", "adafit-lite"):
        for smooth in ("auto", "always"):
            out = estimate_normals(pts, method, query=np.array([], dtype=int), smooth=smooth)
            assert out.shape == (0, 3) and out.dtype == np.float64
        with pytest.raises(ValueError, match="duplicate|coincide"):
            estimate_normals(np.vstack([pts, pts[:1]]), method, query=[])
    with pytest.raises(ValueError, match="at least 512"):
        estimate_normals(pts[:100], "adafit-lite", query=[])  # fewer points than the model's patch
    with pytest.raises(ValueError, match="query: expected a 1-D array"):
        estimate_normals(pts, "pca", query=np.zeros((0, 2), dtype=int))


def test_progress_counts_every_point(rng):
    pts, _ = fibonacci_sphere(1000, rng=rng)
    seen = []
    estimate_normals(pts, "pca", k=10, batch_size=128, progress=seen.append)
    assert sum(seen) == 1000


@pytest.mark.parametrize(
    "points, match",
    [
        (np.zeros((0, 3)), "non-empty"),
        (np.zeros((10, 2)), r"shape \(N, 3\)"),
        (np.zeros(30), r"shape \(N, 3\)"),
        ("not points", "array of numbers"),
    ],
)
def test_bad_clouds_raise(points, match):
    with pytest.raises(ValueError, match=match):
        estimate_normals(points, "pca", k=5)


def test_bad_values_raise(rng):
    pts, _ = fibonacci_sphere(200, rng=rng)
    bad = pts.copy()
    bad[17, 1] = np.nan
    with pytest.raises(ValueError, match="finite.*first at index 17"):
        estimate_normals(bad, "pca", k=8)
    bad[17, 1] = np.inf
    with pytest.raises(ValueError, match="finite"):
        estimate_normals(bad, "jet", k=12)
    with pytest.raises(ValueError, match="at least 300 points, got 200"):
        estimate_normals(pts, "pca", k=300)
    dup = np.vstack([pts, pts[:3]])
    with pytest.raises(ValueError, match="3 duplicate"):
        estimate_normals(dup, "pca", k=8)
    with pytest.raises(ValueError, match="integer >= 3"):
        estimate_normals(pts, "pca", k=2)
    with pytest.raises(ValueError, match=r"indices in \[0, 200\)"):
        estimate_normals(pts, "pca", k=8, query=np.array([0, 200]))
    with pytest.raises(ValueError, match="integer indices"):
        estimate_normals(pts, "pca", k=8, query=np.array([0.5]))
    with pytest.raises(ValueError, match="unknown normal estimator 'nope'"):
        estimate_normals(pts, "nope")


def test_degenerate_cloud_raises_not_nan():
    # points on a line: every neighbourhood is degenerate
    t = np.linspace(0, 1, 100)
    line = np.stack([t, 2 * t, 3 * t], 1)
    for method in ("pca", "jet"):
        with pytest.raises(ValueError, match="degenerate"):
            estimate_normals(line, method, k=10)
    with pytest.raises(ValueError, match="degenerate"):
        estimate_normals(line, "open3d", k=10)


def cube_surface(n: int, rng):
    """n points uniform on the faces of the cube [-1, 1]^3 and their exact normals."""
    face = rng.integers(6, size=n)
    axis, sign = face % 3, np.where(face < 3, 1.0, -1.0)
    pts = rng.uniform(-1, 1, size=(n, 3))
    pts[np.arange(n), axis] = sign
    nrm = np.zeros((n, 3))
    nrm[np.arange(n), axis] = sign
    return pts, nrm


def test_auto_k_small_when_clean_large_when_noisy_and_better_than_either_extreme():
    from adafit.auto_k import auto_k
    from evaluation.metrics import angle_errors, rms

    pts, _ = fibonacci_sphere(20000, rng=np.random.default_rng(0))
    noisy = pts + np.random.default_rng(1).uniform(-0.1, 0.1, size=pts.shape)  # 10% of the longest side, as "high"
    assert auto_k(pts, "pca") <= 32 and auto_k(noisy, "pca") >= 256
    assert auto_k(pts, "jet") < auto_k(noisy, "jet")
    # a sphere's symmetric neighbourhoods favour large k even when clean; sharp edges do not
    cube, nrm = cube_surface(20000, np.random.default_rng(2))
    noisy_cube = cube + np.random.default_rng(3).uniform(-0.1, 0.1, size=cube.shape)
    q = np.arange(0, 20000, 10)
    err = {k: [rms(angle_errors(estimate_normals(c, "pca", k=k, query=q), nrm[q])) for c in (cube, noisy_cube)]
           for k in ("auto", 16, 512)}
    assert np.mean(err["auto"]) < min(np.mean(err[16]), np.mean(err[512]))
    # k="auto" is the default of the classical methods
    assert np.array_equal(estimate_normals(cube, "pca", query=q), estimate_normals(cube, "pca", k="auto", query=q))
    with pytest.raises(ValueError, match="or 'auto'"):
        estimate_normals(pts, "pca", k="many")


def test_auto_k_widens_where_noise_fills_256_neighbourhoods_which_depends_on_density():
    """The 256-neighbour step of k="auto": the same noise (10% of the radius) fills a 256-neighbourhood of a
    dense sphere, where k grows to 1024 and beats 512, and not of a sparser one, which keeps 512."""
    from adafit.auto_k import auto_k
    from evaluation.metrics import angle_errors, rms

    for n, want in ((100_000, 1024), (20_000, 512)):
        pts, nrm = fibonacci_sphere(n, rng=np.random.default_rng(0))
        noisy = pts + np.random.default_rng(1).uniform(-0.1, 0.1, size=pts.shape)
        assert auto_k(noisy, "pca") == want
        if want == 1024:
            q = np.arange(0, n, 100)
            err = {k: rms(angle_errors(estimate_normals(noisy, "pca", k=k, query=q, smooth="never"), nrm[q]))
                   for k in ("auto", 512)}
            assert err["auto"] < err[512] - 0.5


def test_open3d_and_trimesh_clouds_are_accepted():
    """estimate_normals and clean_cloud take Open3D and trimesh clouds as they come, with the array's result."""
    import open3d as o3d
    import trimesh

    from adafit import clean_cloud
    from adafit.normals import estimate_normals
    from tests.conftest import fibonacci_sphere

    pts, _ = fibonacci_sphere(800)
    want = estimate_normals(pts, "pca", k=16)
    o3d_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    for cloud in (o3d_cloud, trimesh.PointCloud(pts), trimesh.Trimesh(vertices=pts, faces=np.zeros((0, 3), int), process=False)):
        assert np.allclose(estimate_normals(cloud, "pca", k=16), want)
        assert np.allclose(clean_cloud(cloud).points, pts)
    with pytest.raises(ValueError, match=r"expected an \(N, 3\) array of numbers"):
        estimate_normals({"points": 1}, "pca")
