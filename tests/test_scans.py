"""Real-scan handling: the PCD reader, cleaning, the local frame, support trimming and metrics,
orientation toward a viewpoint, and every bad input of a scan (one clear line, exit 2, nothing written)."""

import json

import numpy as np
import pytest
import trimesh

from adafit import clean_cloud, estimate_normals
from adafit.data.io import read_scan, write_ply
from adafit.data.pcd import lzf_decompress, read_pcd, write_pcd
from adafit.geometry.orientation import orient_normals
from adafit.geometry.poisson import poisson_reconstruct
from adafit.geometry.support import mesh_support, point_spacing, trim_unsupported
from pipelines.reconstruct import main as reconstruct_main
from tests.conftest import fibonacci_sphere


def plane_grid(n: int = 50, step: float = 0.02) -> np.ndarray:
    g = np.arange(n) * step
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)


# ---------------------------------------------------------------- PCD


def test_lzf_literals_and_overlapping_back_reference():
    # literal run "abc", then a back-reference of length 9 at distance 3 (overlapping: a repeated pattern)
    stream = bytes([2]) + b"abc" + bytes([7 << 5, 0, 2])
    assert lzf_decompress(stream, 12) == b"abcabcabcabc"
    # a short back-reference (length 3 at distance 1) after a literal
    assert lzf_decompress(bytes([0]) + b"x" + bytes([1 << 5, 0]), 4) == b"xxxx"
    with pytest.raises(ValueError, match="truncated"):
        lzf_decompress(bytes([2]) + b"abc", 5)
    with pytest.raises(ValueError, match="outside the data"):
        lzf_decompress(bytes([7 << 5, 0, 200]), 9)


@pytest.mark.parametrize("data", ["ascii", "binary"])
def test_pcd_round_trip_with_colours_and_nan_rows(tmp_path, rng, data):
    pts = rng.normal(size=(300, 3)).astype(np.float32).astype(np.float64)
    pts[7] = np.nan
    col = rng.integers(0, 256, size=(300, 3)).astype(np.uint8)
    write_pcd(tmp_path / "c.pcd", pts, colors=col, data=data, width=20, height=15)
    c = read_pcd(tmp_path / "c.pcd")
    assert np.array_equal(np.isnan(c.points), np.isnan(pts))
    ok = ~np.isnan(pts).any(1)
    assert np.array_equal(c.points[ok], pts[ok]) and np.array_equal(c.colors, col)
    assert c.header.organised and (c.header.width, c.header.height) == (20, 15)


def test_pcd_binary_compressed_matches_open3d(tmp_path, rng):
    """Open3D writes an LZF-compressed PCD; our reader gives the same points and colours."""
    import open3d as o3d

    pts = rng.normal(size=(5000, 3))
    pts[::50] = pts[1::50]  # repeated rows compress into back-references
    col = rng.integers(0, 256, size=(5000, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.colors = o3d.utility.Vector3dVector(col / 255.0)
    o3d.io.write_point_cloud(str(tmp_path / "z.pcd"), pcd, compressed=True)
    assert b"binary_compressed" in (tmp_path / "z.pcd").read_bytes()[:400]
    c = read_pcd(tmp_path / "z.pcd")
    assert np.allclose(c.points, pts, atol=1e-6 * np.abs(pts).max()) and np.array_equal(c.colors, col)


def test_scan_viewpoint_only_where_meaningful(tmp_path, rng):
    pts = rng.normal(size=(100, 3))
    write_pcd(tmp_path / "organised.pcd", pts, width=10, height=10)
    write_pcd(tmp_path / "flat.pcd", pts)
    write_pcd(tmp_path / "posed.pcd", pts, viewpoint=(1, 2, 3, 1, 0, 0, 0))
    assert np.array_equal(read_scan(tmp_path / "organised.pcd").viewpoint, [0, 0, 0])
    assert read_scan(tmp_path / "flat.pcd").viewpoint is None  # PCL's default pose on an unorganised cloud: unknown
    assert np.array_equal(read_scan(tmp_path / "posed.pcd").viewpoint, [1, 2, 3])
    write_pcd(tmp_path / "utm.pcd", pts + [5e5, 5e6, 0], width=10, height=10)  # organised, pose at the origin, data in UTM
    assert read_scan(tmp_path / "utm.pcd").viewpoint is None


def test_ply_keeps_float64_far_from_the_origin(tmp_path, rng):
    pts = rng.random((50, 3)) + [6.5e5, 4.3e6, 120.0]
    col = rng.integers(0, 256, size=(50, 3)).astype(np.uint8)
    write_ply(tmp_path / "p.ply", pts, normals=np.tile([0, 0, 1.0], (50, 1)), colors=col)
    s = read_scan(tmp_path / "p.ply")
    assert np.array_equal(s.points, pts) and np.array_equal(s.colors, col)


# ---------------------------------------------------------------- cleaning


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


# ---------------------------------------------------------------- orientation, support


def test_orientation_toward_a_viewpoint_on_a_hemisphere(rng):
    pts, nrm = fibonacci_sphere(6000, rng=rng)
    keep = pts[:, 2] > 0.34  # what a sensor at (0, 0, 3) sees of the sphere (z > 1/3), the rim seen edge-on
    pts, nrm = pts[keep], nrm[keep]
    noisy = nrm + rng.normal(scale=0.05, size=nrm.shape)
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    flipped = noisy * rng.choice([-1.0, 1.0], size=(len(pts), 1))
    out = orient_normals(pts, flipped, method="viewpoint", viewpoint=[0, 0, 3.0])
    assert ((out.normals * nrm).sum(1) > 0).all()
    # a sensor below turns them all inward
    inward = orient_normals(pts, flipped, method="viewpoint", viewpoint=[0, 0, -3.0]).normals
    assert ((inward * nrm).sum(1) < 0).mean() > 0.99
    with pytest.raises(ValueError, match="viewpoint"):
        orient_normals(pts, flipped, method="viewpoint", viewpoint=[0, 0])


def test_support_trim_keeps_a_closed_sphere_and_caps_no_hemisphere(rng):
    pts, nrm = fibonacci_sphere(20000, rng=rng)
    m = poisson_reconstruct(pts, nrm, depth=7, trim_quantile=0)
    t = trim_unsupported(m.vertices, m.faces, pts, factor=3.0)
    assert len(t.faces) == len(m.faces) and t.removed_area_share == 0.0
    top = pts[:, 2] > 0
    hm = poisson_reconstruct(pts[top], nrm[top], depth=7, trim_quantile=0)  # Poisson closes it into a bubble
    spacing = point_spacing(pts[top])
    assert hm.vertices[:, 2].min() < -0.5
    t = trim_unsupported(hm.vertices, hm.faces, pts[top], factor=3.0)
    below = t.vertices[t.vertices[:, 2] < 0]
    assert below[:, 2].min() > -5 * spacing  # at most a skirt along the rim ...
    assert (np.linalg.norm(below[:, :2], axis=1) > 0.9).all()  # ... and no cap across it
    area = trimesh.Trimesh(t.vertices, t.faces).area
    assert 0.98 * 2 * np.pi < area < 2 * np.pi * (1 + 5 * spacing)  # the hemisphere is kept, and a skirt at most
    sup = mesh_support(t.vertices, t.faces, pts[top])
    assert sup.invented_area < 0.001 and sup.data_coverage > 0.999


def test_invented_area_and_coverage_of_a_known_mesh():
    plane = plane_grid(60, 0.01)  # the data: a 0.59 x 0.59 square
    sq = np.array([[0, 0, 0], [0.59, 0, 0], [0.59, 0.59, 0], [0, 0.59, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    verts = np.concatenate([sq, sq + [0, 0, 1.0]])  # the data's square and an equal one far above it
    sup = mesh_support(verts, faces, plane)
    assert sup.invented_area == pytest.approx(0.5, abs=0.01) and sup.data_coverage == 1.0
    half = mesh_support(sq * [0.5, 1, 1], faces[:2], plane)  # only the left half of the data
    assert half.data_coverage == pytest.approx(np.mean(plane[:, 0] <= 0.295 + 3 * sup.spacing), abs=1e-9)


# ---------------------------------------------------------------- precision


def test_far_from_the_origin_gives_the_same_mesh_up_to_the_shift():
    from pipelines.cache import StageCache
    from pipelines.config import PipelineConfig
    from pipelines.reconstruct import run
    from pipelines.source import Source

    pts, _nrm = fibonacci_sphere(5000, rng=np.random.default_rng(5))
    cfg = PipelineConfig().override(["normals.method=pca", "normals.k=16", "poisson.depth=6", "eval.samples=5000"])
    shift = np.array([5e5, 5e6, 0.0])
    meshes = []
    for off in (np.zeros(3), shift):
        src = Source("s", "test", pts + off)
        rec = run(src, config=cfg, cache=StageCache(enabled=False))
        meshes.append(rec.mesh)
        assert rec.support.data_coverage > 0.99 and rec.support.invented_area < 0.01
    a, b = meshes
    assert a.faces.shape == b.faces.shape and a.vertices.shape == b.vertices.shape
    from scipy.spatial import cKDTree  # Poisson's threads may number the vertices differently: compare as sets

    tol = 1e-6 * 2.0  # of the sphere's diagonal
    assert cKDTree(a.vertices).query(b.vertices - shift)[0].max() <= tol
    assert cKDTree(b.vertices - shift).query(a.vertices)[0].max() <= tol


# ---------------------------------------------------------------- the pipelines on scans


def organised_scan(tmp_path, rng):
    """A 60 x 50 organised 'depth image' of a tilted plane seen from the origin, with NaN holes and colours."""
    u, v = np.meshgrid(np.linspace(-0.4, 0.4, 60), np.linspace(-0.3, 0.3, 50))
    depth = 2.0 + 0.3 * u
    pts = np.stack([u * depth, v * depth, depth], axis=-1).reshape(-1, 3)
    pts[rng.random(len(pts)) < 0.2] = np.nan
    col = rng.integers(0, 256, size=(len(pts), 3)).astype(np.uint8)
    path = tmp_path / "scan.pcd"
    write_pcd(path, pts, colors=col, width=60, height=50)
    return path, pts, col


def test_reconstruct_an_organised_scan_as_it_is(tmp_path, rng, capsys):
    path, pts, col = organised_scan(tmp_path, rng)
    out = tmp_path / "run"
    rc = reconstruct_main(["--shape", str(path), "--normals", "pca", "--k", "16", "--depth", "7", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    assert rep["cleaning"]["removed"]["non_finite"] == int(np.isnan(pts).any(1).sum())
    assert rep["orientation"]["method"] == "viewpoint" and rep["orientation"]["viewpoint_from"] == "file"
    assert rep["invented_area"] < 0.01 and rep["data_coverage"] > 0.95
    assert rep["distance"] is None  # no truth for a scan
    mesh = read_scan(out / "mesh.ply")
    cloud = read_scan(out / "points_with_normals.ply")
    assert mesh.colors is not None and cloud.colors is not None
    ok = ~np.isnan(pts).any(1)
    assert np.allclose(cloud.points, pts[ok].astype(np.float32), rtol=0, atol=1e-12)  # the scan's own coordinates
    assert np.array_equal(cloud.colors, col[ok])  # colours stay with their points
    assert ((cloud.normals * -cloud.points).sum(1) > 0).all()  # toward the sensor at the origin


def test_denoise_a_users_file_adds_no_noise(tmp_path, rng, capsys):
    from pipelines.denoise import main as denoise_main

    path, pts, col = organised_scan(tmp_path, rng)
    out = tmp_path / "dn"
    rc = denoise_main(["--shape", str(path), "--normals", "pca", "--k", "16", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    assert rep["noise_width"] == 0 and rep["distance_mode"] is None
    r = rep["results"]["lu:pca"]
    assert r["moved_mean"] < 0.1 and r["thickness_after"] <= r["thickness_before"] + 1e-9  # a clean plane barely moves
    den = read_scan(out / "denoised.ply")
    assert den.normals is not None and np.array_equal(den.colors, col[~np.isnan(pts).any(1)])


@pytest.mark.parametrize(
    "make, extra, msg",
    [
        ("truncated", [], "truncated file"),
        ("bad_header", [], "expected as many SIZE, TYPE and COUNT entries"),
        ("no_xyz", [], "expected fields x, y and z"),
        ("bad_type", [], "expected TYPE F/U/I"),
        ("all_nan", [], "expected finite coordinates, got none"),
        ("tiny", [], "expected at least 16 usable points"),
        ("ok", ["--viewpoint", "1", "2"], "viewpoint: expected three finite numbers x y z, got 1 2"),
        ("ok", ["--viewpoint", "a", "b", "c"], "viewpoint: expected three finite numbers"),
        ("ok", ["--viewpoint", "1", "nan", "3"], "viewpoint: expected three finite numbers"),
    ],
)
def test_bad_scans_end_in_one_line(tmp_path, rng, capsys, make, extra, msg):
    path = tmp_path / "bad.pcd"
    pts = rng.normal(size=(400, 3))
    if make == "truncated":
        write_pcd(path, pts)
        path.write_bytes(path.read_bytes()[:-100])
    elif make == "bad_header":
        write_pcd(path, pts)
        path.write_bytes(path.read_bytes().replace(b"SIZE 4 4 4", b"SIZE 4 4"))
    elif make == "no_xyz":
        write_pcd(path, pts)
        path.write_bytes(path.read_bytes().replace(b"FIELDS x y z", b"FIELDS a b c"))
    elif make == "bad_type":
        write_pcd(path, pts)
        path.write_bytes(path.read_bytes().replace(b"TYPE F F F", b"TYPE F F Q"))
    elif make == "all_nan":
        write_pcd(path, np.full((400, 3), np.nan))
    elif make == "tiny":
        write_pcd(path, np.concatenate([pts[:10], np.full((390, 3), np.nan)]))
    else:
        write_pcd(path, pts)
    out = tmp_path / "out"
    rc = reconstruct_main(["--shape", str(path), "--out", str(out), "--quiet", "--normals", "pca", "--k", "16", *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error:") and msg in err and len(err.splitlines()) == 1, err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left behind
