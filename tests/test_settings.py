"""adafit/settings.py and the jobs' settings: every field checked where it is defined, refused before any work."""

from dataclasses import dataclass

import numpy as np
import pytest

from adafit.settings import apply_assignments, build, int_in, number_in, numbers, one_of, read_yaml, setting
from pipelines.config import PipelineConfig


@dataclass
class Inner:
    depth: int = setting(9, check=int_in(1, 12))
    scale: float = setting(1.1, check=number_in(0.0, lo_open=True))


@dataclass
class Outer:
    inner: Inner = None
    mode: str = setting("auto", check=one_of("auto", "never"))
    steps: tuple = setting((1.5, 2.5), check=numbers(number_in(0.0, lo_open=True)))

    def __post_init__(self):
        if self.inner is None:
            self.inner = Inner()


def test_build_checks_every_field_and_names_it():
    cfg = build(Outer, {"inner": {"depth": "10"}, "steps": [1, 2]})
    assert cfg.inner.depth == 10 and cfg.steps == (1.0, 2.0) and cfg.mode == "auto"
    for raw, msg in (({"inner": {"depth": 13}}, "setting inner.depth: expected an integer in [1, 12], got 13"),
                     ({"inner": {"depth": 2.5}}, "setting inner.depth: expected an integer in [1, 12], got 2.5"),
                     ({"inner": {"scale": float("nan")}}, "setting inner.scale: expected a finite number > 0, got nan"),
                     ({"inner": {"scale": -1}}, "setting inner.scale: expected a finite number > 0, got -1"),
                     ({"mode": "sometimes"}, "setting mode: expected one of auto, never, got 'sometimes'"),
                     ({"steps": 3}, "setting steps: expected a list of at least 1 values"),
                     ({"inner": {"deep": 3}}, "unknown setting inner.deep"),
                     ({"inner": 3}, "setting inner: expected a mapping of settings, got 3")):
        with pytest.raises(ValueError) as err:
            build(Outer, raw)
        assert str(err.value).startswith(msg), err.value


def test_assignments_and_yaml_files(tmp_path):
    raw = apply_assignments({"a": {"b": 1}}, ["a.b=[1, 2]"])
    assert raw == {"a": {"b": [1, 2]}}
    with pytest.raises(ValueError, match=r"setting a.b: expected a YAML value, got '\[1'"):
        apply_assignments({"a": {"b": 1}}, ["a.b=[1"])
    with pytest.raises(ValueError, match="unknown setting 'a'"):
        apply_assignments({"a": {"b": 1}}, ["a=3"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("poisson: {depth: [1\n")
    with pytest.raises(ValueError, match="bad.yaml: expected valid YAML"):
        read_yaml(bad)
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="expected a mapping of settings, got list"):
        read_yaml(listy)


def test_every_pipeline_default_passes_its_own_check():
    assert PipelineConfig.from_dict(PipelineConfig().to_dict()) == PipelineConfig()


@pytest.mark.parametrize("extra, msg", [
    (["--set", "poisson.scale=-1"], "error: setting poisson.scale: expected a finite number >= 1, got -1"),
    (["--set", "poisson.scale=.nan"], "error: setting poisson.scale: expected a finite number >= 1, got nan"),
    (["--set", "eval.samples=0"], "error: setting eval.samples: expected an integer >= 1000, got 0"),
    (["--set", "orient.k=0"], "error: setting orient.k: expected an integer >= 1, got 0"),
    (["--set", "clean.outlier_k=0"], "error: setting clean.outlier_k: expected an integer >= 1, got 0"),
    (["--set", "orient.voxel_factors=3"], "error: setting orient.voxel_factors: expected a list of at least 1 values"),
    (["--set", "poisson.depth=[1"], "error: setting poisson.depth: expected a YAML value, got '[1'"),
    (["--set", "poisson.depth=20"], "error: setting poisson.depth: expected an integer in [1, 12], got 20"),
    (["--depth", "20"], "error: --depth (setting poisson.depth): expected an integer in [1, 12], got 20"),
    (["--samples", "-5"], "error: --samples (setting eval.samples): expected an integer >= 1000, got -5"),
    (["--config", "BROKEN"], "expected valid YAML"),
])
def test_bad_settings_end_in_one_line_before_any_work(tmp_path, capsys, monkeypatch, extra, msg):
    from pipelines.reconstruct import cli as reconstruct

    def no_work(*args, **kwargs):
        raise AssertionError("the job ran with a bad setting")

    monkeypatch.setattr(reconstruct, "run", no_work)
    cloud = tmp_path / "c.npy"
    np.save(cloud, np.random.default_rng(0).normal(size=(100, 3)))
    broken = tmp_path / "broken.yaml"
    broken.write_text("poisson: [1\n")
    extra = [str(broken) if e == "BROKEN" else e for e in extra]
    out = tmp_path / "out"
    rc = reconstruct.main(["--shape", str(cloud), "--out", str(out), "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("error:") and msg in err, err
    assert not out.exists()


def test_an_existing_file_as_out_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    from pipelines.denoise import cli as denoise

    monkeypatch.setattr(denoise, "run", lambda *a, **k: pytest.fail("the job ran"))
    cloud = tmp_path / "c.npy"
    np.save(cloud, np.random.default_rng(0).normal(size=(100, 3)))
    target = tmp_path / "taken.txt"
    target.write_text("mine")
    assert denoise.main(["--shape", str(cloud), "--out", str(target), "--quiet"]) == 2
    assert "--out: expected a folder, got an existing file" in capsys.readouterr().err
    assert target.read_text() == "mine"
