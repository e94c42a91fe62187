"""The pipelines end to end on small inputs, and every bad input: one clear line, exit 2, nothing half-written."""

import json

import numpy as np
import pytest
import trimesh

from adafit.data.io import read_scan, write_cloud
from adafit.data.pcd import write_pcd
from pipelines.reconstruct.cli import main as reconstruct_main
from tests.conftest import FAST, fibonacci_sphere, organised_scan


def test_reconstruct_mesh_file(tmp_path, sphere_mesh, capsys):
    out = tmp_path / "run"
    rc = reconstruct_main(["--shape", str(sphere_mesh), "--points", "20000", "--out", str(out), "--no-denoise", *FAST])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    assert rep["distance"]["rmse"] < 0.005 and rep["distance"]["coverage"] > 0.95
    assert rep["orientation_agreement"] > 0.99
    assert sorted(p.name for p in out.iterdir()) == ["mesh.ply", "points_with_normals.ply", "render.png", "report.html",
                                                     "report.json", "report.md"]
    v = trimesh.load(out / "mesh.ply").vertices
    assert abs(np.linalg.norm(v, axis=1).mean() - 3.0) < 0.03  # the input's own units
    # a second run with another depth reuses the normals and the orientation
    rc = reconstruct_main(["--shape", str(sphere_mesh), "--points", "20000", "--out", str(out), "--no-denoise", *FAST[:-5],
                           "--depth", "5", "--samples", "20000", "--quiet"])
    assert rc == 0
    assert {"normals", "orient"} <= set(json.loads((out / "report.json").read_text())["cached_stages"])


@pytest.mark.parametrize(
    "make, extra, msg",
    [
        (None, ["--shape", "no_such_shape"], "unknown shape 'no_such_shape'"),
        ("missing", [], "no such file"),
        ("garbage", [], "could not parse"),
        ("nan", [], "finite"),
        ("empty", [], "empty file"),
        ("normals", [], "expected 2000 normals"),
        ("ok", ["--depth", "20"], "--depth (setting poisson.depth): expected an integer in [1, 12], got 20"),
        ("ok", ["--orient", "sideways"], "--orient (setting orient.method): expected one of auto"),
        ("ok", ["--normals", "magic"], "unknown normal estimator"),
        ("ok", ["--noise", "loud"], "noise: expected low, med, high"),
        (None, ["--shape", "column"], "python -m adafit.data.download"),
        ("ok", ["--normals", "pca", "--denoise", "--set", "denoise.classes=ground"], "setting denoise.classes: expected a classified input"),
    ],
)
def test_reconstruct_bad_input(tmp_path, capsys, make, extra, msg):
    path = tmp_path / "cloud.xyz"
    pts, _ = fibonacci_sphere(2000)
    if make == "garbage":
        path.write_text("1 2 3\nfoo bar baz\n")
    elif make == "nan":  # a scan's NaN rows are cleaned away; a file of nothing else is an error
        np.savetxt(path, np.full_like(pts, np.nan))
    elif make == "empty":
        path.write_text("")
    elif make == "normals":
        np.savetxt(path, pts)
        np.savetxt(tmp_path / "cloud.normals", pts[:-1])
    elif make == "ok":
        write_cloud(path, pts)
    args = (["--shape", str(path)] if make is not None else []) + extra
    out = tmp_path / "out"
    rc = reconstruct_main(args + ["--out", str(out), "--quiet", "--k", "16"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error:") and msg in err and len(err.splitlines()) == 1, err
    assert not out.exists() or not any(out.iterdir())  # nothing half-written


def test_auto_denoise_runs_only_on_noisy_clouds(tmp_path, sphere_mesh, capsys):
    for noise, expected in ((None, False), ("0.05", True)):
        out = tmp_path / f"run-{noise}"
        extra = [] if noise is None else ["--noise", noise]
        rc = reconstruct_main(["--shape", str(sphere_mesh), "--points", "20000", "--out", str(out), *extra, *FAST])
        assert rc == 0, capsys.readouterr().err
        rep = json.loads((out / "report.json").read_text())
        assert rep["config"]["denoise"]["mode"] == "auto"
        assert rep["denoised"] is expected, rep["noise"]


def test_reconstruct_set_overrides(tmp_path, sphere_mesh, capsys):
    out = tmp_path / "run"
    rc = reconstruct_main(["--shape", str(sphere_mesh), "--points", "20000", "--out", str(out), "--no-denoise", *FAST,
                           "--set", "poisson.depth=5", "orient.k=12"])
    assert rc == 0, capsys.readouterr().err
    cfg = json.loads((out / "report.json").read_text())["config"]
    assert cfg["poisson"]["depth"] == 6 and cfg["orient"]["k"] == 12  # --depth 6 (a named flag) wins over --set
    rc = reconstruct_main(["--shape", str(sphere_mesh), "--out", str(tmp_path / "bad"), "--set", "poisson.depht=5"])
    assert rc == 2 and "unknown setting 'poisson.depht'" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()



def test_far_from_the_origin_gives_the_same_mesh_up_to_the_shift():
    from pipelines.cache import StageCache
    from pipelines.config import PipelineConfig
    from pipelines.reconstruct import run
    from pipelines.source import Source

    pts, _nrm = fibonacci_sphere(5000, rng=np.random.default_rng(5))
    # one Poisson thread: the threaded solver is not deterministic on a busy machine
    cfg = PipelineConfig().override(["normals.method=pca", "normals.k=16", "poisson.depth=6", "eval.samples=5000",
                                     "poisson.threads=1"])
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


def test_a_non_finite_pcd_viewpoint_is_ignored_and_noted(tmp_path, capsys):

    pts, _ = fibonacci_sphere(3000, rng=np.random.default_rng(0))
    path = tmp_path / "vp.pcd"
    write_pcd(path, pts)
    path.write_bytes(path.read_bytes().replace(b"VIEWPOINT 0.0 0.0 0.0 1.0 0.0 0.0 0.0", b"VIEWPOINT nan 0 0 1 0 0 0"))
    out = tmp_path / "run"
    assert reconstruct_main(["--shape", str(path), "--out", str(out), "--no-report-page", *FAST]) == 0, capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    assert rep["notes"] == ["the PCD VIEWPOINT (nan 0 0 1 0 0 0) is not finite: ignored"]
    assert rep["orientation"]["method"] == "exterior" and rep["data_coverage"] > 0.99
    assert "Note: the PCD VIEWPOINT" in (out / "report.md").read_text()


@pytest.mark.parametrize("method", ["adafit-lite", "pca", "jet", "open3d"])
def test_collinear_points_are_refused_by_every_normals_method(tmp_path, capsys, method):
    t = np.linspace(0.0, 1.0, 2000)
    path = tmp_path / "line.npy"
    np.save(path, np.stack([t, 2 * t, 3 * t], axis=1))
    out = tmp_path / "run"
    rc = reconstruct_main(["--shape", str(path), "--out", str(out), "--quiet", "--no-cache", "--normals", method])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error:") and "degenerate" in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_a_negative_point_count_is_refused_before_any_work(tmp_path, sphere_mesh, capsys):
    rc = reconstruct_main(["--shape", str(sphere_mesh), "--points", "-5", "--out", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == "error: --points: expected at least 16 points to sample from a mesh, got -5"


def test_a_thinned_cloud_says_so_in_its_report():
    from pipelines.reconstruct import run

    pts, _ = fibonacci_sphere(3000, rng=np.random.default_rng(2))
    res = run(pts, cache=False, normals={"method": "pca", "k": 16}, clean={"max_points": 1000}, poisson={"depth": 6},
              eval={"samples": 5000})
    thinned = res.report.cleaning["removed"]["thinned"]
    assert thinned > 0 and len(res.points) <= 1000
    assert res.report.notes == [f"{thinned:,} points were voxel-thinned away (voxel {res.report.cleaning['thinning_voxel']:.4g}, "
                                "clean.max_points); the invented area and coverage are measured against the kept points "
                                "only; python -m pipelines.tiled reconstructs every point"]
    assert run(pts, cache=False, normals={"method": "pca", "k": 16}, poisson={"depth": 6}, eval={"samples": 5000}).report.notes == []
