"""The mesh benchmark on small meshes with known geometry: normalisation, exact normals, noise
model, density variants, determinism."""

import zlib

import numpy as np
import pytest
import trimesh

from adafit.data.benchmark import Benchmark, BenchmarkConfig, density_keep_mask, draw_variant, sample_surface, uniform_noise
from adafit.data.io import read_mesh


@pytest.fixture
def tiny(tmp_path):
    root = tmp_path / "data"
    (root / "meshes" / "train").mkdir(parents=True)
    (root / "meshes" / "test").mkdir(parents=True)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=7.0)
    sphere.apply_translation([10, -3, 2])
    sphere.export(root / "meshes" / "train" / "ball.obj")
    trimesh.creation.box(extents=[1, 2, 3]).export(root / "meshes" / "test" / "brick.stl")
    trimesh.creation.icosphere(subdivisions=1).export(root / "meshes" / "test" / "coarse.off")
    cfg = BenchmarkConfig(n_points=6000, n_test=300, subdivide=("coarse",), subdivide_min_faces=1000)
    return Benchmark(cfg, root=root, cache=tmp_path / "cache")


def test_normalised_exact_normals(tiny):
    s = tiny.load("brick", "none", with_mesh=True)
    assert s.points.shape == (6000, 3) and len(s.test_idx) == 300 and len(np.unique(s.test_idx)) == 300
    lo, hi = s.mesh.bounds
    assert np.isclose(np.linalg.norm(hi - lo), 1.0) and np.allclose((lo + hi) / 2, 0, atol=1e-12)
    # every normal of a box is an axis, and every point lies on the face its normal names
    axis = np.abs(s.normals).argmax(1)
    assert np.allclose(np.abs(s.normals).max(1), 1.0, atol=1e-6)
    half = (hi - lo) / 2
    assert np.allclose(np.abs(s.points[np.arange(6000), axis]), half[axis], atol=1e-6)


def test_sample_surface_uniform_by_area(rng):
    # two triangles, one with three times the area of the other
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 0, 1], [0, 2, 1]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    _pts, nrm, face = sample_surface(v, f, 40000, rng)
    assert abs((face == 1).mean() - 3 / 3.5) < 0.01
    assert np.allclose(nrm, [0, 0, 1])


def test_sphere_points_on_surface_with_face_normals(tiny):
    s = tiny.load("ball", "none", with_mesh=True)
    _closest, dist, tri = trimesh.proximity.closest_point(s.mesh, s.points[:500])
    assert dist.max() < 1e-6
    cos = (s.mesh.face_normals[tri] * s.normals[:500]).sum(1)
    assert cos.min() > 1 - 1e-6
    radial = s.points / np.linalg.norm(s.points, axis=1, keepdims=True)
    assert np.abs((radial * s.normals).sum(1)).min() > np.cos(np.radians(6))  # icosphere-3 facets


def test_coarse_mesh_is_subdivided(tiny):
    tiny.generate("coarse")
    assert len(tiny.mesh("coarse").faces) >= 1000


def test_noise_model(rng):
    pts = rng.uniform(-1, 1, size=(20000, 3)) * np.array([0.5, 0.2, 0.1])
    noisy = uniform_noise(pts, 0.1, rng)
    d = noisy - pts
    longest = 1.0
    assert np.abs(d).max() <= 0.05 * longest + 1e-12
    assert np.abs(d).max() > 0.049 * longest
    assert abs(d.std() - 0.1 * longest / np.sqrt(12)) < 5e-4


def test_noise_variants_share_order_and_test_points(tiny):
    clean = tiny.load("ball", "none")
    for v, w in (("low", 0.01), ("med", 0.05), ("high", 0.1)):
        s = tiny.load("ball", v)
        np.testing.assert_array_equal(s.test_idx, clean.test_idx)
        np.testing.assert_array_equal(s.normals, clean.normals)
        longest = (clean.points.max(0) - clean.points.min(0)).max()
        d = np.abs(s.points - clean.points)
        assert d.max() <= w * longest / 2 + 1e-6 and d.max() > 0.9 * w * longest / 2


def test_density_variants(tiny, rng):
    clean = tiny.load("ball", "none")
    for v in ("stripes", "gradient"):
        s = tiny.load("ball", v)
        assert 0.3 * 6000 < len(s.points) < 0.8 * 6000
        assert len(s.test_idx) == 300 and s.test_idx.max() < len(s.points)
        # every kept point is a clean point with its normal
        idx = np.flatnonzero((np.abs(s.points[:, None, :2] - clean.points[None, :, :2]).sum(-1) < 1e-6).any(0))
        assert len(idx) >= len(s.points) - 5
    pts = np.linspace([0, 0, 0], [1, 0, 0], 100000)
    keep = density_keep_mask(pts, "gradient", rng, min_keep=0.1, stripes=8)
    assert keep[:10000].mean() > 0.9 and keep[-10000:].mean() < 0.2
    keep = density_keep_mask(pts, "stripes", rng, min_keep=0.1, stripes=8)
    band = np.minimum((pts[:, 0] * 8).astype(int), 7)
    assert keep[band % 2 == 0].all() and abs(keep[band % 2 == 1].mean() - 0.1) < 0.01


def test_redraw_is_a_new_realisation_of_the_same_model(tiny):
    clean = tiny.load("ball", "none")
    longest = (clean.points.max(0) - clean.points.min(0)).max()
    for v, w in (("low", 0.01), ("high", 0.1)):
        stored, r0, r0b, r1 = tiny.load("ball", v), tiny.redraw("ball", v, 0), tiny.redraw("ball", v, 0), tiny.redraw("ball", v, 1)
        np.testing.assert_array_equal(r0.points, r0b.points)  # deterministic in the draw number
        assert not np.allclose(r0.points, r1.points) and not np.allclose(r0.points, stored.points)
        np.testing.assert_allclose(r1.normals, clean.normals, atol=1e-12)
        np.testing.assert_array_equal(r1.test_idx, clean.test_idx)
        d = r1.points - clean.points
        assert np.abs(d).max() <= w * longest / 2 + 1e-9 and abs(d.std() - w * longest / np.sqrt(12)) < 0.05 * w * longest
    for v in ("stripes", "gradient"):
        stored, r = tiny.load("ball", v), tiny.redraw("ball", v, 3)
        assert abs(len(r.points) - len(stored.points)) < 0.1 * len(stored.points)
        assert len(r.test_idx) == len(stored.test_idx) and r.test_idx.max() < len(r.points)
    np.testing.assert_array_equal(tiny.redraw("ball", "none", 5).points, clean.points)
    with pytest.raises(ValueError, match="expected a draw number"):
        tiny.redraw("ball", "low", -1)
    with pytest.raises(ValueError, match="benchmark variant"):
        tiny.redraw("ball", "blurry", 0)


def test_stretched_redraws_are_new_shapes_with_exact_normals(tiny):
    clean = tiny.load("ball", "none")
    a, b = tiny.redraw("ball", "none", 0, stretch=0.3), tiny.redraw("ball", "none", 1, stretch=0.3)
    assert not np.allclose(a.points, b.points) and len(a.points) == len(clean.points)
    # the stretch is linear: recover it from the points; the normals are the clean ones mapped by its inverse transpose
    m = np.linalg.lstsq(clean.points, a.points, rcond=None)[0].T
    np.testing.assert_allclose(clean.points @ m.T, a.points, atol=1e-9)
    np.testing.assert_allclose(m, m.T, atol=1e-9)
    assert 1 / 1.3 - 1e-9 <= np.linalg.eigvalsh(m).min() and np.linalg.eigvalsh(m).max() <= 1.3 + 1e-9
    mapped = clean.normals @ np.linalg.inv(m)
    np.testing.assert_allclose(a.normals, mapped / np.linalg.norm(mapped, axis=1, keepdims=True), atol=1e-9)
    noisy, stretched = tiny.redraw("ball", "med", 2, stretch=0.3), tiny.redraw("ball", "none", 2, stretch=0.3)
    assert noisy.meta["stretch"] == 0.3 and not np.allclose(noisy.points, stretched.points)


def test_stored_variants_are_draw_variant_under_the_benchmarks_seed(tiny):
    clean = tiny.load("brick", "none")
    for v in ("med", "gradient"):
        rng = np.random.default_rng([tiny.config.seed, zlib.crc32(b"brick"), zlib.crc32(v.encode())])
        pts, nrm, idx = draw_variant(clean.points, clean.normals, clean.test_idx, v, tiny.config, rng)
        stored = tiny.load("brick", v)
        np.testing.assert_allclose(stored.points, pts, atol=1e-6)  # stored as float32
        np.testing.assert_allclose(stored.normals, nrm, atol=1e-6)
        np.testing.assert_array_equal(stored.test_idx, idx)


def test_deterministic_and_cached(tiny, tmp_path):
    a = tiny.load("brick", "high")
    other = Benchmark(tiny.config, root=tiny.root, cache=tmp_path / "cache2")
    b = other.load("brick", "high")
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.test_idx, b.test_idx)
    assert tiny.generate("brick") == 0.0  # cached
    changed = Benchmark(BenchmarkConfig(n_points=6000, n_test=300, seed=1), root=tiny.root, cache=tmp_path / "cache")
    assert not np.array_equal(changed.load("brick", "high").points, a.points)


def test_bad_names(tiny):
    with pytest.raises(ValueError, match="expected one of ball, brick, coarse"):
        tiny.load("nope")
    with pytest.raises(ValueError, match="variant"):
        tiny.load("ball", "extreme")
    with pytest.raises(ValueError, match="labels: expected one of"):
        tiny.load("ball", "high", labels="chamfer")


def test_config_rejects_unknown_keys(tmp_path):
    (tmp_path / "b.yaml").write_text("n_points: 10\nnoise_sigma: 3\n")
    with pytest.raises(ValueError, match="noise_sigma"):
        BenchmarkConfig.from_yaml(tmp_path / "b.yaml")


def test_shared_meshes_all_load(shared_root):
    bench = Benchmark(root=shared_root)
    names = bench.names("train") + bench.names("test")
    assert len(names) == 26
    for split in ("train", "test"):
        for n in bench.names(split):
            assert len(read_mesh(shared_root / "meshes" / split / next(
                p.name for p in (shared_root / "meshes" / split).iterdir() if p.stem == n)).faces) > 0
