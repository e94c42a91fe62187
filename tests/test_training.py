"""The training loop on a tiny benchmark: outputs, logged validation, exact resume, clear errors."""

import json

import pytest
import torch
import trimesh

from adafit.data.benchmark import Benchmark, BenchmarkConfig
from adafit.model.checkpoint import read_checkpoint
from adafit.model.config import AdaFitConfig, ModelConfig, TrainConfig
from adafit.training.trainer import train


@pytest.fixture
def tiny_bench(tmp_path):
    root = tmp_path / "data"
    (root / "meshes" / "train").mkdir(parents=True)
    (root / "meshes" / "test").mkdir(parents=True)
    trimesh.creation.icosphere(subdivisions=3).export(root / "meshes" / "train" / "ball.obj")
    trimesh.creation.box(extents=[1, 2, 3]).export(root / "meshes" / "train" / "brick.stl")
    trimesh.creation.capsule().export(root / "meshes" / "test" / "pill.stl")
    return Benchmark(BenchmarkConfig(n_points=3000, n_test=100), root=root, cache=tmp_path / "cache")


def tiny_cfg(epochs):
    return AdaFitConfig(
        name="tiny",
        model=ModelConfig(scales=(48, 32, 16), point_dims=(8, 8), csa_dim=8, head_dims=(8,)),
        train=TrainConfig(epochs=epochs, patches_per_cloud=16, batch_size=16, val_per_cloud=4, variants=("none", "high")),
    )


def test_train_writes_outputs_and_resumes_exactly(tmp_path, tiny_bench):
    straight = train(tiny_cfg(2), tmp_path / "a", bench=tiny_bench)
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["best.pt", "last.pt", "log.jsonl", "val.png"]
    log = [json.loads(line) for line in (tmp_path / "a" / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2] and set(log[0]["val_rms_deg"]) == {"all", "mean", "none", "high"}
    v = log[0]["val_rms_deg"]
    assert v["mean"] == pytest.approx((v["none"] + v["high"]) / 2)
    def interrupt(result):  # the session ends after the first epoch
        if result.epoch == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(tiny_cfg(2), tmp_path / "b", bench=tiny_bench, on_epoch=interrupt)
    train(tiny_cfg(2), tmp_path / "b", bench=tiny_bench, resume=True)
    a, b = read_checkpoint(tmp_path / "a" / "last.pt"), read_checkpoint(tmp_path / "b" / "last.pt")
    assert a["epoch"] == b["epoch"] == 2
    for k in a["state_dict"]:
        assert torch.allclose(a["state_dict"][k].float(), b["state_dict"][k].float(), atol=1e-6), k
    assert straight.name == "best.pt"


def test_resume_errors(tmp_path, tiny_bench):
    with pytest.raises(ValueError, match="expected an existing file"):
        train(tiny_cfg(1), tmp_path / "none", bench=tiny_bench, resume=True)
    train(tiny_cfg(1), tmp_path / "c", bench=tiny_bench)
    other = tiny_cfg(2)
    other.model.csa_dim = 16
    with pytest.raises(ValueError, match="another model config"):
        train(other, tmp_path / "c", bench=tiny_bench, resume=True)
    other = tiny_cfg(2)
    other.loss.normal = "sine_squared"
    with pytest.raises(ValueError, match="was trained with loss"):
        train(other, tmp_path / "c", bench=tiny_bench, resume=True)


def test_init_from_and_variant_rms_training(tmp_path, tiny_bench):
    """A fine-tune starts from the given weights (the first step's loss equals that model's), with the
    per-variant loss; a checkpoint of another architecture is refused."""
    train(tiny_cfg(1), tmp_path / "base", bench=tiny_bench)
    cfg = tiny_cfg(1)
    cfg.loss.normal = "variant_rms"
    cfg.train.init_from = str(tmp_path / "base" / "last.pt")
    cfg.train.lr = cfg.train.lr_min = 1e-12  # no step moves the weights: the fine-tune must equal its start
    train(cfg, tmp_path / "ft", bench=tiny_bench)
    a, b = read_checkpoint(tmp_path / "base" / "last.pt"), read_checkpoint(tmp_path / "ft" / "last.pt")
    for k in a["state_dict"]:
        if a["state_dict"][k].is_floating_point() and "running" not in k:
            assert torch.allclose(a["state_dict"][k], b["state_dict"][k], atol=1e-6), k
    other = tiny_cfg(1)
    other.model.csa_dim = 16
    other.train.init_from = str(tmp_path / "base" / "last.pt")
    with pytest.raises(ValueError, match="another model config"):
        train(other, tmp_path / "bad", bench=tiny_bench)
