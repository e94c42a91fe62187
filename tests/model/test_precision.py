"""The network's precision: bfloat16 layers move AdaFit's normals by hundredths of a degree, float32 is unchanged."""

import numpy as np
import pytest
import torch

from adafit import estimate_normals
from adafit.inference import estimate_normals_adafit, resolve_precision
from adafit.model.checkpoint import load_model
from adafit.model.registry import resolve_checkpoint
from adafit.normals import NormalsConfig, precision_setting
from adafit.settings import build
from evaluation.metrics import angle_errors
from tests.conftest import fibonacci_sphere
from tests.test_gate import right_angle


def test_bfloat16_normals_stay_within_hundredths_of_a_degree_of_float32(rng):
    pts, _ = right_angle(4_000, rng)  # a floor meeting a wall: the network's kind of point
    query = rng.choice(len(pts), 400, replace=False)
    f32 = estimate_normals_adafit(pts, query=query, precision="float32")
    b16 = estimate_normals_adafit(pts, query=query, precision="bfloat16")
    moved = angle_errors(b16, f32)
    assert np.median(moved) < 0.1 and np.percentile(moved, 90) < 0.5, (np.median(moved), moved.max())
    assert moved.max() > 0  # the layers did run in bfloat16


def test_bfloat16_is_as_accurate_as_float32_on_a_sphere():
    pts, truth = fibonacci_sphere(3_000, rng=np.random.default_rng(5))
    errs = {p: angle_errors(estimate_normals(pts, smooth="never", gate="never", precision=p), truth)
            for p in ("float32", "bfloat16")}
    rms = {p: float(np.sqrt((e ** 2).mean())) for p, e in errs.items()}
    assert abs(rms["bfloat16"] - rms["float32"]) < 0.02 * rms["float32"] + 0.01, rms


def test_float32_is_the_checkpoints_own_network():
    """precision="float32" runs the loaded checkpoint's layers as they are (no rounding anywhere)."""
    pts, _ = fibonacci_sphere(1_000, rng=np.random.default_rng(6))
    from adafit.geometry.patches import extract_patches
    from adafit.model.fit import adafit_forward

    path = resolve_checkpoint("adafit-lite")
    net, cfg, _ = load_model(path, device="cpu")
    query = np.arange(0, len(pts), 50)
    patches = extract_patches(pts, query, cfg.model.scales[0], dtype=torch.float32).points
    with torch.inference_mode():
        want = adafit_forward(net, patches, neighbour_normals=False).normals.double().numpy()
    got = estimate_normals_adafit(pts, query=query, precision="float32")
    got *= np.sign((got * want).sum(1))[:, None]  # unoriented
    np.testing.assert_allclose(got, want, atol=1e-5)  # bfloat16 moves them by about 3e-4 (0.015 degrees)


def test_precision_settings_and_errors():
    assert resolve_precision("float32", torch.device("cpu")) == "float32"
    assert resolve_precision("bfloat16", torch.device("cpu")) == "bfloat16"
    assert resolve_precision("auto", torch.device("cuda")) == "float32"
    assert resolve_precision("auto", torch.device("cpu")) in ("float32", "bfloat16")
    with pytest.raises(ValueError, match="bfloat16 runs on a CPU"):
        resolve_precision("bfloat16", torch.device("cuda"))
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("half", torch.device("cpu"))
    pts, _ = fibonacci_sphere(600, rng=np.random.default_rng(7))
    with pytest.raises(ValueError, match="expected precision"):
        estimate_normals(pts, precision="fp8")
    with pytest.raises(ValueError, match="normals.precision"):
        build(NormalsConfig, {"precision": "fp8"}, "normals")
    assert build(NormalsConfig, {"precision": "float32"}, "normals").precision == "float32"
    # the stages' cache names the precision the normals were computed in
    assert precision_setting("pca", "bfloat16") == ""
    assert precision_setting("adafit-lite", "float32") != precision_setting("adafit-lite", "bfloat16")
