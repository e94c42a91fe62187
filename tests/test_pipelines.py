"""The pipelines end to end on small inputs, and every bad input: one clear line, exit 2, nothing half-written."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from adafit.data.io import write_cloud
from pipelines.config import PipelineConfig
from pipelines.denoise import main as denoise_main
from pipelines.reconstruct import main as reconstruct_main
from tests.conftest import fibonacci_sphere

FAST = ["--normals", "pca", "--k", "16", "--depth", "6", "--samples", "20000", "--quiet"]


@pytest.fixture
def sphere_mesh(tmp_path):
    path = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=4, radius=3.0).export(path)
    return path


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


def test_denoise_noisy_sphere_file(tmp_path, sphere_mesh, capsys):
    out = tmp_path / "dn"
    rc = denoise_main(["--shape", str(sphere_mesh), "--points", "20000", "--noise", "0.05", "--methods", "lu:pca",
                       "--k", "64", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((out / "report.json").read_text())["results"]
    assert res["lu:pca"]["mean"] < 0.6 * res["noisy input"]["mean"]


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
        ("ok", ["--normals", "pca", "--denoise", "--set", "denoise.k_wide=10"], "denoise.k_wide: expected 0 or more than"),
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


def test_reconstruction_table_on_a_mesh_file(tmp_path, sphere_mesh, capsys):
    import yaml

    from evaluation.reconstruction import main as table_main
    from pipelines.config import PipelineConfig

    cfg = tmp_path / "fast.yaml"
    cfg.write_text(yaml.safe_dump(PipelineConfig().override(
        ["normals.k=16", "poisson.depth=6", "eval.samples=20000", "denoise.rounds=1"]).to_dict()))
    out = tmp_path / "res"
    rc = table_main(["--shapes", str(sphere_mesh), "--points", "20000", "--sources", "pca", "gt", "--noise", "none", "med",
                     "--denoisers", "lu:pca", "--config", str(cfg), "--out", str(out), "--workers", "2"])
    assert rc == 0, capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["reconstruction.json", "reconstruction.md", "reconstruction.png"]
    res = json.loads((out / "reconstruction.json").read_text())
    cells = res["reconstruction"]
    assert cells["none"]["gt"]["ball"]["rmse"] < 0.005
    assert cells["med"]["pca"]["ball"]["denoised"] and not cells["none"]["pca"]["ball"]["denoised"]
    assert cells["med"]["reference"]["ball"]["rmse"] < 0.02
    assert not cells["none"]["reference"]  # the reference chain is the medium-noise baseline only
    den = res["denoising"]["ball"]
    assert den["lu:pca"]["mean"] < den["noisy input"]["mean"]
    v = res["points_vs_mesh"]["ball"]  # 20k clean points standing in for the sphere
    assert v["points_gt_to_rec"] == pytest.approx(v["mesh_gt_to_rec"], rel=0.1)  # exact both: other samples only
    # Surfel distances leave out the sampling spacing (sqrt(area / n) / diagonal, 0.0072 here): the nearest-point
    # distance would add about 0.4 of it (0.0029 against a true 0.00009); what surfels leave is second order in it.
    spacing = np.sqrt(4 * np.pi * 3.0**2 / 20000) / (2 * 3.0 * np.sqrt(3))
    assert abs(v["points_rmse"] - v["mesh_rmse"]) < 0.02 * spacing


def test_pipeline_config_override_and_bad_mode():
    from pipelines.config import PipelineConfig
    from pipelines.stages import noise_decision

    cfg = PipelineConfig().override(["poisson.depth=10", "denoise.mode=never"])
    assert cfg.poisson.depth == 10 and cfg.denoise.mode == "never"
    with pytest.raises(ValueError, match="unknown setting"):
        PipelineConfig().override(["poisson.depht=10"])
    with pytest.raises(ValueError, match="setting denoise.mode: expected one of auto, always, never, got 'sometimes'"):
        PipelineConfig().override(["denoise.mode=sometimes"])
    assert noise_decision(np.random.default_rng(0).normal(size=(100, 3)), cfg.denoise).denoise is False


def test_normals_stage_smooths_as_estimate_normals_does_and_keys_it():
    from adafit.normals import NormalsConfig, estimate_normals
    from pipelines.cache import StageCache
    from pipelines.config import PipelineConfig
    from pipelines.stages import stage_normals

    pts, _ = fibonacci_sphere(3000, rng=np.random.default_rng(0))
    pts = pts + np.random.default_rng(1).normal(scale=0.03, size=pts.shape)
    cache = StageCache(enabled=False)
    plain = stage_normals(cache, pts, NormalsConfig(method="pca", k=24, smooth="never"))
    smoothed = stage_normals(cache, pts, NormalsConfig(method="pca", k=24, smooth="always"))
    np.testing.assert_array_equal(plain, estimate_normals(pts, "pca", k=24, smooth="never"))
    np.testing.assert_array_equal(smoothed, estimate_normals(pts, "pca", k=24, smooth="always"))
    assert np.abs(plain - smoothed).max() > 1e-3
    with pytest.raises(ValueError, match="setting normals.smooth: expected one of never, auto, always, got False"):
        PipelineConfig().updated(normals={"smooth": False})


def test_normals_stage_passes_the_adafit_support_and_keys_it(tmp_path):
    from adafit.normals import estimate_normals
    from pipelines.cache import StageCache
    from pipelines.config import PipelineConfig
    from pipelines.stages import stage_normals

    pts, _ = fibonacci_sphere(3000, rng=np.random.default_rng(0))
    cache = StageCache(root=tmp_path)
    wide = stage_normals(cache, pts, PipelineConfig().override(["normals.k=1024"]).normals)
    np.testing.assert_array_equal(wide, estimate_normals(pts, "adafit-lite", k=1024, smooth="never"))
    plain = stage_normals(cache, pts, PipelineConfig().override(["normals.k=512"]).normals)
    np.testing.assert_array_equal(plain, estimate_normals(pts, "adafit-lite", k=512, smooth="never"))
    assert not np.array_equal(plain, wide)  # a different key, not the cached wide normals
    with pytest.raises(ValueError, match="setting normals.k: expected an integer >= 3, auto"):
        PipelineConfig().override(["normals.k=wide"])


def test_denoise_never_overwrites_its_input(tmp_path, capsys):
    pts, _ = fibonacci_sphere(3000, radius=1.0, rng=np.random.default_rng(0))
    inp = tmp_path / "denoised.ply"
    write_cloud(inp, pts)
    before = inp.read_bytes()
    rc = denoise_main(["--shape", str(inp), "--noise", "0.02", "--methods", "lu:pca", "--k", "16", "--out", str(tmp_path),
                       "--quiet"])
    assert rc == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert inp.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [inp.name]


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


def test_run_names_tell_variants_apart():
    from pipelines.reconstruct import run_name

    def named(report_changes: dict, **sections) -> str:
        cfg = PipelineConfig().updated(**sections).to_dict()
        report = SimpleNamespace(shape="netsuke", noise_width=0.05, seed=0, denoised=True, config=cfg,
                                 orientation={"method": "exterior"})
        for k, v in report_changes.items():
            setattr(report, k, v)
        return run_name(SimpleNamespace(report=report))

    assert named({}, normals={"method": "pca"}) == "netsuke-noise0.05-pca-denoised-exterior"
    k45, k30 = named({}, denoise={"k": 45}), named({}, denoise={"k": 30})
    method = PipelineConfig().normals.method
    assert k45.startswith(f"netsuke-noise0.05-{method}-denoised-exterior-cfg") and k45 != k30
    assert named({"noise_width": 0.0, "seed": 3, "denoised": False}) == f"netsuke-clean-{method}-exterior-seed3"


def test_denoise_job_keeps_the_configs_normals_settings(monkeypatch):
    """``lu:<normals>`` swaps only the normal source: normals.smooth and normals.k of the config stand."""
    from pipelines import denoise
    from pipelines.cache import StageCache
    from pipelines.config import PipelineConfig

    seen = []

    def fake_normals(cache, points, cfg, **_):
        seen.append(cfg)
        return np.tile([0.0, 0.0, 1.0], (len(points), 1))

    monkeypatch.setattr(denoise, "stage_normals", fake_normals)
    monkeypatch.setattr(denoise, "stage_denoise", lambda cache, p, n, ncfg, dcfg, **_: (p, n))
    cfg = PipelineConfig().override(["normals.smooth=always", "normals.method=pca", "normals.k=40"])
    pts = np.random.default_rng(0).normal(size=(50, 3))
    denoise.denoise_with("lu:adafit-lite", pts, cfg, StageCache(enabled=False))
    assert (seen[0].method, seen[0].smooth, seen[0].k) == ("adafit-lite", "always", 40)
    assert cfg.normals.method == "pca"  # the caller's config is left as it was
