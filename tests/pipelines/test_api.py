"""The jobs' Python API (``pipelines.reconstruct.run``, ``pipelines.denoise.run``), the one model and the one source of
each default."""

import inspect
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from adafit.data.root import PROJECT_ROOT
from tests.conftest import fibonacci_sphere


def noisy_sphere(n=6000, sigma=0.01, seed=0):
    pts, _ = fibonacci_sphere(n, rng=np.random.default_rng(seed))
    return pts + np.random.default_rng(seed + 1).normal(scale=sigma, size=pts.shape)


def test_one_model_is_every_entry_points_default(tmp_path):
    from adafit.estimate import main as estimate_main
    from adafit.model.registry import CHECKPOINT_DIR, DEFAULT_MODEL, available_models
    from adafit.normals import NormalsConfig, estimate_normals
    from pipelines.config import PipelineConfig

    assert sorted(p.name for p in CHECKPOINT_DIR.glob("*.pt")) == [f"{DEFAULT_MODEL}.pt"]
    assert available_models() == [DEFAULT_MODEL]
    assert inspect.signature(estimate_normals).parameters["method"].default == DEFAULT_MODEL
    assert NormalsConfig().method == DEFAULT_MODEL
    assert PipelineConfig().normals.method == DEFAULT_MODEL  # both jobs' normals (denoise: lu:<normals.method>)
    # the estimate CLI's defaults give what estimate_normals' defaults give
    from adafit.data.io import read_cloud, write_cloud

    pts, _ = fibonacci_sphere(1200, rng=np.random.default_rng(3))
    write_cloud(tmp_path / "s.ply", pts)
    assert estimate_main([str(tmp_path / "s.ply"), "--out", str(tmp_path / "n.ply"), "--quiet", "--no-clean"]) == 0
    np.testing.assert_allclose(np.abs((read_cloud(tmp_path / "n.ply")[1] * estimate_normals(pts)).sum(1)), 1.0, atol=1e-5)
    # nothing offers a model that does not ship
    from adafit.model.registry import resolve_checkpoint

    with pytest.raises(ValueError, match="unknown normal estimator 'adafit'"):
        resolve_checkpoint("adafit")
    with pytest.raises(ValueError, match="unknown normal estimator 'adafit-lite-v1'"):
        resolve_checkpoint("adafit-lite-v1")


def test_reconstruct_run_on_a_noisy_sphere_prints_nothing(capsys):
    from pipelines.reconstruct import ReconstructReport, ReconstructResult, run

    pts = noisy_sphere()
    events = []
    res = run(pts, cache=False, progress=events.append, poisson={"depth": 6}, eval={"samples": 20000})
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
    assert isinstance(res, ReconstructResult) and isinstance(res.report, ReconstructReport)
    r = np.linalg.norm(res.mesh.vertices, axis=1)
    assert abs(r.mean() - 1.0) < 0.01 and np.abs(r - 1.0).max() < 0.05
    assert 0.0 <= res.report.invented_area < 0.01 and res.report.data_coverage > 0.98
    assert res.normals.shape == res.points.shape and np.allclose(np.linalg.norm(res.normals, axis=1), 1.0)
    assert ((res.normals * res.points).sum(1) > 0).mean() > 0.99  # outward on a closed sphere
    ended = {e.stage for e in events if e.seconds is not None}
    assert {"clean", "normals", "orient", "poisson", "support"} <= ended
    assert json.loads(json.dumps(res.report.to_dict()))["config"]["poisson"]["depth"] == 6


def test_denoise_run_moves_a_noisy_sphere_toward_it(capsys):
    from pipelines.denoise import DenoiseResult, run

    pts = noisy_sphere(sigma=0.02)
    res = run(pts, cache=False, normals={"method": "pca", "k": 32})
    assert capsys.readouterr().out == ""
    assert isinstance(res, DenoiseResult)
    before = np.abs(np.linalg.norm(res.noisy, axis=1) - 1).mean()
    after = np.abs(np.linalg.norm(res.points, axis=1) - 1).mean()
    assert after < 0.6 * before
    assert res.report.methods == ["lu:pca"] and res.index.shape == (len(res.points),)


def test_run_refuses_bad_settings_before_any_work():
    from pipelines.reconstruct import run

    with pytest.raises(ValueError, match="setting poisson.depth: expected an integer in"):
        run(noisy_sphere(200), poisson={"depth": 40})
    with pytest.raises(ValueError, match="unknown setting poisson.deep"):
        run(noisy_sphere(200), poisson={"deep": 4})
    with pytest.raises(ValueError, match=r"points: expected an \(n, 3\) array"):
        run(np.zeros((10, 2)))


def test_both_jobs_run_from_the_dataclass_defaults_with_an_empty_yaml(tmp_path):
    """Every default is defined once, in the dataclasses: an empty preset changes nothing, and the shipped preset
    states nothing either."""
    from pipelines.config import PipelineConfig

    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert PipelineConfig.from_yaml(empty) == PipelineConfig()
    assert PipelineConfig.from_yaml(PROJECT_ROOT / "configs" / "pipelines.yaml") == PipelineConfig()
    cloud = tmp_path / "sphere.npy"
    np.save(cloud, noisy_sphere(3000))
    for job in ("reconstruct", "denoise"):
        out = tmp_path / job
        proc = subprocess.run([sys.executable, "-m", f"pipelines.{job}", "--shape", str(cloud), "--config", str(empty),
                               "--out", str(out), "--quiet", "--no-cache", "--set", "eval.samples=20000"],
                              capture_output=True, text=True, timeout=600, check=False)
        assert proc.returncode == 0, proc.stderr
        report = json.loads((out / "report.json").read_text())
        assert report["config"] == {**PipelineConfig().to_dict(), "eval": {**PipelineConfig().to_dict()["eval"],
                                                                           "samples": 20000}}


def test_the_api_works_in_a_fresh_interpreter_and_prints_nothing():
    code = textwrap.dedent("""
        import numpy as np
        from pipelines.reconstruct import run
        rng = np.random.default_rng(0)
        p = rng.normal(size=(3000, 3)); p /= np.linalg.norm(p, axis=1, keepdims=True)
        res = run(p + rng.normal(scale=0.005, size=p.shape), cache=False, normals={"method": "pca"},
                  poisson={"depth": 6}, eval={"samples": 5000})
        assert res.report.data_coverage > 0.95, res.report
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False,
                          cwd=PROJECT_ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""
