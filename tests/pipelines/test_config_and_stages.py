"""The pipelines end to end on small inputs, and every bad input: one clear line, exit 2, nothing half-written."""

from types import SimpleNamespace

import numpy as np
import pytest

from pipelines.config import PipelineConfig
from tests.conftest import fibonacci_sphere

FAST = ["--normals", "pca", "--k", "16", "--depth", "6", "--samples", "20000", "--quiet"]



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
    # the network at every point: on this clean sphere the default gate leaves every normal to PCA
    wide = stage_normals(cache, pts, PipelineConfig().override(["normals.k=1024", "normals.gate=never"]).normals)
    np.testing.assert_array_equal(wide, estimate_normals(pts, "adafit-lite", k=1024, smooth="never", gate="never"))
    plain = stage_normals(cache, pts, PipelineConfig().override(["normals.k=512", "normals.gate=never"]).normals)
    np.testing.assert_array_equal(plain, estimate_normals(pts, "adafit-lite", k=512, smooth="never", gate="never"))
    assert not np.array_equal(plain, wide)  # a different key, not the cached wide normals
    with pytest.raises(ValueError, match="setting normals.k: expected an integer >= 3, auto"):
        PipelineConfig().override(["normals.k=wide"])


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
    monkeypatch.setattr(denoise, "stage_denoise", lambda cache, p, n, ncfg, dcfg, **_: (p, n, None))
    cfg = PipelineConfig().override(["normals.smooth=always", "normals.method=pca", "normals.k=40"])
    pts = np.random.default_rng(0).normal(size=(50, 3))
    denoise.denoise_with("lu:adafit-lite", pts, cfg, StageCache(enabled=False))
    assert (seen[0].method, seen[0].smooth, seen[0].k) == ("adafit-lite", "always", 40)
    assert cfg.normals.method == "pca"  # the caller's config is left as it was


def test_denoise_plan_groups_classes_and_aims_moves_along_the_range():
    from pipelines.config import PipelineConfig
    from pipelines.stages import denoise_groups, range_directions

    d = PipelineConfig().denoise
    cls = np.array([0, 1, 2, 3, 4, 5, 6, 9, 14])
    np.testing.assert_array_equal(denoise_groups(cls, 9, d), [1, 1, 2, -1, -1, -1, 6, 9, -1])
    chosen = PipelineConfig().override(["denoise.classes=ground,high_vegetation"]).denoise
    np.testing.assert_array_equal(denoise_groups(cls, 9, chosen), [-1, -1, 2, -1, -1, 5, -1, -1, -1])
    assert (denoise_groups(None, 4, d) == 0).all()
    pts = np.array([[3.0, 0, 0], [0, 0, -2.0]])
    np.testing.assert_allclose(range_directions(pts, d, viewpoint=np.zeros(3)), [[1, 0, 0], [0, 0, -1]])
    np.testing.assert_allclose(range_directions(pts, d, viewpoint=pts + [0, 1.0, 0]), [[0, -1, 0], [0, -1, 0]])
    np.testing.assert_allclose(range_directions(pts, d, airborne=True), [[0, 0, 1], [0, 0, 1]])
    assert range_directions(pts, d) is None
    free = PipelineConfig().override(["denoise.direction=free"]).denoise
    assert range_directions(pts, free, viewpoint=np.zeros(3)) is None


def test_poisson_lattice_is_the_inputs_whatever_frame_a_run_computes_in():
    """``poisson.lattice``: the mesh's vertices lie on the edges of one lattice anchored at the input's origin (two
    of their coordinates on its planes), for two clouds whose bounding boxes, and so whose computing frames
    (``local_origin``), differ: the tiles of a survey share the lattice at survey coordinates."""
    from pipelines.reconstruct import run

    rng = np.random.default_rng(3)
    cell = 0.25
    for x0 in (0.0, 3.7):
        xy = rng.random((6000, 2)) * [12.0, 8.0] + [500_000.0 + x0, 5_400_000.0]
        z = 200.0 + 0.8 * np.sin(0.5 * xy[:, 0]) * np.cos(0.4 * xy[:, 1])
        res = run(np.c_[xy, z], cache=False, clean={"max_points": 0}, orient={"method": "up"},
                  poisson={"lattice": cell, "trim_quantile": 0.0, "noisy_trim_quantile": 0.0, "support_trim": 0.0},
                  normals={"method": "pca"})
        g = res.mesh.vertices / cell
        on_planes = (np.abs(g - np.rint(g)) < 1e-3).sum(axis=1)
        assert (on_planes >= 2).mean() > 0.99, (x0, np.bincount(on_planes, minlength=4))
        # the report gives the depth the solve ran at: the lattice cube's, not poisson.depth's
        side = cell * 2 ** res.report.mesh["poisson_depth"]
        assert side >= 1.1 * 12.0 and side / 2 < (1 + 2 * 0.05) * 12.0 * 4 / 3
