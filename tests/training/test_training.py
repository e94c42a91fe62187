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


def interrupted_and_resumed(cfg, out, bench):
    """The last checkpoints of a run of ``cfg`` straight through (``out/a``) and of one stopped after its first epoch
    and resumed (``out/b``)."""
    train(cfg, out / "a", bench=bench)

    def interrupt(result):  # the session ends after the first epoch
        if result.epoch == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, out / "b", bench=bench, on_epoch=interrupt)
    train(cfg, out / "b", bench=bench, resume=True)
    return read_checkpoint(out / "a" / "last.pt"), read_checkpoint(out / "b" / "last.pt")


def assert_same_weights(a, b):
    for k in a["state_dict"]:
        assert torch.allclose(a["state_dict"][k].float(), b["state_dict"][k].float(), atol=1e-6), k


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


def test_fresh_noise_trains_on_new_draws_and_resumes_exactly(tmp_path, tiny_bench, monkeypatch):
    cfg = tiny_cfg(2)
    cfg.train.fresh_noise = True
    draws = []
    real = Benchmark.redraw

    def spy(self, name, variant, draw, **kw):
        draws.append((name, variant, draw))
        return real(self, name, variant, draw, **kw)

    monkeypatch.setattr(Benchmark, "redraw", spy)
    a, b = interrupted_and_resumed(cfg, tmp_path, tiny_bench)
    assert sorted(set(draws)) == [(n, "high", e) for n in ("ball", "brick") for e in (0, 1)]
    assert_same_weights(a, b)
    fixed = read_checkpoint(train(tiny_cfg(2), tmp_path / "c", bench=tiny_bench).parent / "last.pt")
    assert any(not torch.allclose(a["state_dict"][k].float(), fixed["state_dict"][k].float())
               for k in a["state_dict"] if a["state_dict"][k].is_floating_point())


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
    # a checkpoint from before a model setting existed is that setting's default
    old = torch.load(tmp_path / "base" / "last.pt", weights_only=True)
    del old["config"]["model"]["adaptive_ridge"]
    torch.save(old, tmp_path / "old.pt")
    cfg.train.init_from = str(tmp_path / "old.pt")
    train(cfg, tmp_path / "ft-old", bench=tiny_bench)
    other = tiny_cfg(1)
    other.model.csa_dim = 16
    other.train.init_from = str(tmp_path / "base" / "last.pt")
    with pytest.raises(ValueError, match="another model config"):
        train(other, tmp_path / "bad", bench=tiny_bench)


def test_nearest_clean_labels_relabel_only_noisy_clouds(tiny_bench):
    """With ``labels="nearest_clean"`` a noisy cloud's normals are the clean cloud's at its nearest
    clean point (a brute-force search here); clean clouds and validation keep the sample's own."""
    import numpy as np

    from adafit.training.trainer import training_shapes

    cfg = tiny_cfg(1)
    plain = training_shapes(cfg, tiny_bench)
    relabelled = training_shapes(cfg, tiny_bench, labels="nearest_clean")
    by_name = {s.name: s for s in plain}
    for s in relabelled:
        base = by_name[s.name]
        np.testing.assert_array_equal(s.points, base.points)
        if s.meta["variant"] == "none":
            np.testing.assert_array_equal(s.normals, base.normals)
            continue
        clean = by_name[s.name.replace("/high", "/none")]
        probe = np.arange(0, len(s.points), 97)
        nearest = [np.argmin(((clean.points - p) ** 2).sum(1)) for p in s.points[probe]]
        np.testing.assert_allclose(s.normals[probe], clean.normals[nearest], atol=1e-12)
        assert not np.array_equal(s.normals, base.normals)  # 10% noise moves many points across the box's edges


def test_hard_patches_come_from_where_the_normals_vary(tiny_bench):
    """On the box, hard centres lie within three point spacings of its edges far more often than
    uniform ones (a band of a quarter of the points); all stay off the held-out test points."""
    import numpy as np
    from scipy.spatial import cKDTree

    from adafit.training.sampler import PatchSampler

    box = tiny_bench.load("brick", "none")
    spacing = np.median(cKDTree(box.points).query(box.points, k=2)[0][:, 1])
    lo, hi = box.points.min(0), box.points.max(0)
    to_faces = np.sort(np.minimum(box.points - lo, hi - box.points), axis=1)
    near_edge = to_faces[:, 1] < 3 * spacing  # close to two faces at once
    share = {}
    for f in (0.0, 0.5, 1.0):
        sampler = PatchSampler([box], 16, seed=3, hard_fraction=f)
        picked = []
        gather = sampler._gather
        sampler._gather = lambda cloud, centre, picked=picked, gather=gather: picked.append(centre.copy()) or gather(cloud, centre)
        for _ in range(20):
            assert sampler.batch(64).patches.shape == (64, 16, 3)
        picked = np.concatenate(picked)
        assert not np.isin(picked, box.test_idx).any()
        share[f] = near_edge[picked].mean()
    assert share[0.0] < share[0.5] < share[1.0] and share[1.0] > 2 * share[0.0]
    with pytest.raises(ValueError, match="hard_fraction"):
        PatchSampler([box], 16, hard_fraction=1.5)


def test_label_and_hard_patch_settings_are_validated():
    with pytest.raises(ValueError, match="train.labels"):
        TrainConfig(labels="chamfer")
    with pytest.raises(ValueError, match="train.hard_fraction"):
        TrainConfig(hard_fraction=-0.1)
    with pytest.raises(ValueError, match="train.stretch.*fresh_noise=False"):
        TrainConfig(stretch=0.3)
    with pytest.raises(ValueError, match="train.stretch"):
        TrainConfig(stretch=-0.3, fresh_noise=True)


def test_auto_support_patches_span_what_inference_gives_each_cloud():
    """With ``support="auto"`` a dense noisy sphere's patches are the centre followed by its nearest points among a
    random half of the cloud (1,024-point support, as ``k="auto"`` gives it at inference), checked against a
    brute-force search; a clean sphere keeps its plain kNN patch. New sources come with a new seed, the same with
    the same one."""
    import numpy as np

    from adafit.data.shape import Shape
    from adafit.training.sampler import PatchSampler
    from tests.conftest import fibonacci_sphere

    pts, nrm = fibonacci_sphere(100_000, rng=np.random.default_rng(0))
    noisy = pts + np.random.default_rng(1).uniform(-0.1, 0.1, size=pts.shape)
    shapes = [Shape("noisy", noisy, nrm), Shape("clean", pts, nrm)]
    sampler = PatchSampler(shapes, 512, seed=2, support="auto")
    assert sampler.supports == [1024, 512] and set(sampler.sources) == {0}
    src = sampler.sources[0][0]
    assert len(src) == 50_000 and len(np.unique(src)) == 50_000
    picked = []
    gather = sampler._gather
    sampler._gather = lambda cloud, centre: picked.append((cloud.copy(), centre.copy())) or gather(cloud, centre)
    batch = sampler.batch(24)
    cloud, centre = picked[0]
    assert set(cloud) == {0, 1}
    for i, (c, q) in enumerate(zip(cloud, centre)):
        p = shapes[c].points
        cand = np.setdiff1d(src, [q]) if c == 0 else np.setdiff1d(np.arange(len(p)), [q])
        d = np.linalg.norm(p[cand] - p[q], axis=1)
        near = cand[np.argsort(d)[:511]]
        want = np.concatenate([[q], near])
        local = (p[want] - p[q]) / np.linalg.norm(p[want[-1]] - p[q])
        np.testing.assert_allclose(batch.patches[i].numpy(), local, atol=1e-6)
        np.testing.assert_array_equal(batch.neighbour_normals[i].numpy(), nrm[want].astype(np.float32))
    sampler.draw_sources([2, 1])
    again = sampler.sources[0][0]
    assert not np.array_equal(again, src)
    sampler.draw_sources([2, 1])
    np.testing.assert_array_equal(sampler.sources[0][0], again)
    with pytest.raises(ValueError, match="support"):
        PatchSampler(shapes, 512, support="wide")
    with pytest.raises(ValueError, match="train.support"):
        TrainConfig(support="1024")


def test_auto_support_training_resumes_exactly(tmp_path, tiny_bench):
    """A run whose patches span the auto support (new sources every epoch) resumes to the same weights."""
    cfg = tiny_cfg(2)
    cfg.train.support = "auto"
    cfg.train.variants = ("none", "high")
    a, b = interrupted_and_resumed(cfg, tmp_path, tiny_bench)
    assert a["config"]["train"]["support"] == "auto"
    assert_same_weights(a, b)
