"""The AdaFit model: its jet equals the baseline jet, it can overfit, it rotates with the cloud,
it is deterministic, and its checkpoints round-trip or fail clearly."""

import numpy as np
import pytest
import torch

from adafit.baselines import jet_patch_normals
from adafit.constants import RIDGE_INIT
from adafit.geometry.jet import fit_jet
from adafit.inference import estimate_normals_adafit
from adafit.model.checkpoint import load_model, save_checkpoint
from adafit.model.config import AdaFitConfig, LossConfig, ModelConfig
from adafit.model.fit import adafit_forward, height_field_patches
from adafit.model.network import AdaFitNet
from adafit.training.loss import adafit_loss, sine_error
from evaluation.metrics import angle_errors, rms
from tests.conftest import fibonacci_sphere, random_rotation

TINY = ModelConfig(scales=(48, 32, 16), point_dims=(16, 16), csa_dim=16, head_dims=(16,))


def randomise_head(net, seed=0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        last = net.head.layers[-1]
        last.weight.copy_(torch.randn(last.weight.shape, generator=g) * 0.3)
        last.bias.copy_(torch.randn(last.bias.shape, generator=g) * 0.1)
    return net


def paraboloid_patches(b, k, noise, seed):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(b, k, 2, generator=g) * 2 - 1
    a = torch.rand(b, 3, generator=g) - 0.5
    z = a[:, :1] * xy[..., 0] ** 2 + a[:, 1:2] * xy[..., 0] * xy[..., 1] + a[:, 2:] * xy[..., 1] ** 2
    p = torch.cat([xy, z[..., None]], -1)
    p = p + noise * torch.randn(p.shape, generator=g)
    p = p - p[:, :1]
    order = p.norm(dim=-1).argsort(dim=1)
    p = torch.gather(p, 1, order[..., None].expand(-1, -1, 3))
    return p / p.norm(dim=-1).amax(1)[:, None, None]


def test_model_jet_with_unit_weights_equals_baseline_jet():
    # single scale, fresh head (zero-initialised: equal weights, zero offsets) == plain jet on the same points
    cfg = ModelConfig(scales=(40,), point_dims=(8, 8), csa_dim=8, head_dims=(8,))
    net = AdaFitNet(cfg).double().eval()
    p = paraboloid_patches(6, 40, 0.02, seed=1).double()
    with torch.no_grad():
        ours = adafit_forward(net, p)
    assert torch.allclose(ours.weights, ours.weights[:, :1].expand_as(ours.weights))
    assert ours.offsets.abs().max() == 0
    ref = jet_patch_normals(p, order=3)
    assert angle_errors(ours.normals.numpy(), ref.numpy()).max() < 1e-6


def test_tiny_model_overfits_a_few_patches():
    torch.manual_seed(0)
    net = AdaFitNet(TINY)
    p = paraboloid_patches(8, 48, 0.08, seed=2)
    gt = torch.tensor([0.0, 0.0, 1.0]).expand(8, 3)  # noise-free surface normal at the query is ~ +z
    # the exact normal of z = f(x, y) at the (shifted) query point
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    gt_nn = gt[:, None].expand(8, 16, 3)
    for _ in range(300):
        out = adafit_forward(net, p, check=False)
        terms = adafit_loss(out.normals, gt, out.neighbour_normals, gt_nn, out.weights, out.offsets,
                            AdaFitConfig().loss)
        opt.zero_grad()
        terms.normal.backward()
        opt.step()
        losses.append(terms.normal.item())
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


def _checkpoint(tmp_path, cfg=TINY, seed=0):
    torch.manual_seed(seed)
    net = randomise_head(AdaFitNet(cfg)).eval()
    path = tmp_path / "m.pt"
    save_checkpoint(path, net, AdaFitConfig(name="tiny", model=cfg))
    return path


def test_rotation_equivariance_and_determinism(tmp_path, rng):
    path = _checkpoint(tmp_path)
    pts, _ = fibonacci_sphere(600, rng=rng)
    pts = pts * np.array([1.0, 0.7, 0.4])  # an ellipsoid: no symmetry to hide mistakes
    rot = random_rotation(rng)
    q = rng.choice(600, 60, replace=False)
    a = estimate_normals_adafit(pts, str(path), query=q, device="cpu")
    b = estimate_normals_adafit(pts @ rot.T, str(path), query=q, device="cpu")
    again = estimate_normals_adafit(pts, str(path), query=q, device="cpu")
    np.testing.assert_array_equal(a, again)
    # float32 inference: rotated inputs round differently, so allow 0.01 degrees
    assert angle_errors(a @ rot.T, b).max() < 1e-2
    # each normal depends on its own patch only: the query order does not matter
    assert angle_errors(a, estimate_normals_adafit(pts, str(path), query=q[::-1].copy(), device="cpu")[::-1]).max() < 1e-9


def test_checkpoint_round_trip(tmp_path):
    path = _checkpoint(tmp_path)
    net, cfg, _extra = load_model(path)
    p = paraboloid_patches(4, 48, 0.05, seed=3)
    torch.manual_seed(0)
    ref = randomise_head(AdaFitNet(TINY)).eval()
    with torch.no_grad():
        assert torch.equal(adafit_forward(net, p).normals, adafit_forward(ref, p).normals)
    assert cfg.model == TINY and cfg.name == "tiny"


def test_bad_checkpoints(tmp_path):
    with pytest.raises(ValueError, match="expected an existing file"):
        load_model(tmp_path / "none.pt")
    path = _checkpoint(tmp_path)
    data = path.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="could not read it"):
        load_model(tmp_path / "trunc.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="could not read it"):
        load_model(tmp_path / "junk.pt")
    torch.save({"something": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="expected format"):
        load_model(tmp_path / "foreign.pt")
    payload = torch.load(path, weights_only=True)
    payload["config"]["model"]["csa_dim"] = 24
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(ValueError, match="do not match its config"):
        load_model(tmp_path / "mismatch.pt")


def test_bad_inputs(tmp_path, rng):
    path = _checkpoint(tmp_path)
    pts, _ = fibonacci_sphere(40, rng=rng)
    with pytest.raises(ValueError, match="at least 48 points, got 40"):
        estimate_normals_adafit(pts, str(path))
    with pytest.raises(ValueError, match="device"):
        estimate_normals_adafit(fibonacci_sphere(100)[0], str(path), device="tpu")
    with pytest.raises(ValueError, match="unknown normal estimator"):
        estimate_normals_adafit(pts, "adafit-huge")


def test_config_presets_and_overrides(tmp_path):
    lite = AdaFitConfig.from_yaml("adafit-lite")
    assert lite.model.scales[0] >= lite.model.scales[-1]
    cfg = lite.override(["train.epochs=3", "model.use_offsets=false"])
    assert cfg.train.epochs == 3 and cfg.model.use_offsets is False
    with pytest.raises(ValueError, match="unknown setting"):
        lite.override(["train.epoch=3"])
    (tmp_path / "bad.yaml").write_text("model:\n  use_offsets: maybe\n")
    with pytest.raises(ValueError, match="true/false"):
        AdaFitConfig.from_yaml(tmp_path / "bad.yaml")
    with pytest.raises(ValueError, match="decreasing"):
        AdaFitNet(ModelConfig(scales=(16, 32)))


def test_ablation_switches_change_the_network():
    p = paraboloid_patches(3, 48, 0.05, seed=4)
    for cfg in (ModelConfig(**{**TINY.__dict__, "use_offsets": False}), ModelConfig(**{**TINY.__dict__, "use_csa": False}),
                ModelConfig(**{**TINY.__dict__, "use_point_stn": True, "use_feature_stn": True}),
                ModelConfig(**{**TINY.__dict__, "use_fine_branch": True}),
                ModelConfig(**{**TINY.__dict__, "adaptive_ridge": True})):
        net = randomise_head(AdaFitNet(cfg)).eval()
        with torch.no_grad():
            out = adafit_forward(net, p, check=False)
        assert out.normals.shape == (3, 3) and torch.isfinite(out.normals).all()
        if not cfg.use_offsets:
            assert out.offsets.abs().max() == 0
        assert out.weights.shape == (3, 16)
        assert (out.ridge is None) == (not cfg.adaptive_ridge)


def test_adaptive_ridge_fit_is_the_geometry_ridge_fit():
    """A fresh ridge head predicts RIDGE_INIT everywhere; the model's normal is then fit_jet's with that ridge
    on the same frame, and it moves away from the plain jet's on noisy patches."""
    cfg = ModelConfig(scales=(40,), point_dims=(8, 8), csa_dim=8, head_dims=(8,), adaptive_ridge=True)
    net = AdaFitNet(cfg).double().eval()
    p = paraboloid_patches(6, 40, 0.05, seed=5).double()
    with torch.no_grad():
        ours = adafit_forward(net, p)
    assert torch.allclose(ours.ridge, torch.full((6, 2), RIDGE_INIT, dtype=torch.float64))
    local, hf = height_field_patches(p)
    ref = fit_jet(local, torch.full((6, 40), ours.weights[0, 0].item(), dtype=torch.float64), order=3,
                  ridge=ours.ridge)
    assert angle_errors(ours.normals.numpy(), torch.einsum("bij,bj->bi", hf, ref.normals).numpy()).max() < 1e-6
    plain = jet_patch_normals(p, order=3)
    assert angle_errors(ours.normals.numpy(), plain.numpy()).max() > 1e-3
    with pytest.raises(ValueError, match="order >= 2"):
        AdaFitNet(ModelConfig(scales=(40,), point_dims=(8, 8), csa_dim=8, head_dims=(8,), jet_order=1,
                              adaptive_ridge=True))


def test_sine_error():
    a = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    b = torch.tensor([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    assert torch.allclose(sine_error(a, b), torch.tensor([0.0, 1.0]))


def test_loss_normal_term_is_the_sine_or_its_square():
    # normals at 0, 30 and 90 degrees from the truth; the other terms are zero (perfect neighbours,
    # unit weights, no offsets), so the total is the normal term alone
    gt = torch.tensor([[0.0, 0.0, 1.0]]).expand(3, 3)
    t = torch.deg2rad(torch.tensor([0.0, 30.0, 90.0]))
    n = torch.stack([torch.sin(t), torch.zeros(3), torch.cos(t)], -1)
    nn_gt = torch.randn(3, 5, 3)
    nn_gt = nn_gt / nn_gt.norm(dim=-1, keepdim=True)
    w, off = torch.ones(3, 5), torch.zeros(3, 5, 3)
    expected = {"sine": (0.0 + 0.5 + 1.0) / 3, "sine_squared": (0.0 + 0.25 + 1.0) / 3}
    for kind, value in expected.items():
        terms = adafit_loss(n, gt, nn_gt, nn_gt, w, off, LossConfig(normal=kind))
        assert terms.normal.item() == pytest.approx(value, abs=1e-6)
        assert terms.total.item() == pytest.approx(value, abs=1e-6)
    mask = torch.tensor([False, True, True])
    masked = adafit_loss(n, gt, nn_gt, nn_gt, w, off, LossConfig(normal="sine_squared"), mask=mask)
    assert masked.normal.item() == pytest.approx((0.25 + 1.0) / 2, abs=1e-6)
    cfg = AdaFitConfig.from_yaml("adafit-lite").override(["loss.normal=sine_squared"])
    assert cfg.loss.normal == "sine_squared"
    with pytest.raises(ValueError, match="loss.normal: expected one of"):
        AdaFitConfig.from_yaml("adafit-lite").override(["loss.normal=cosine"])


def test_fused_batchnorm_gives_the_same_outputs():
    torch.manual_seed(0)
    cfg = ModelConfig(**{**TINY.__dict__, "use_point_stn": True, "use_feature_stn": True, "use_fine_branch": True})
    net = randomise_head(AdaFitNet(cfg))
    # give the BatchNorms non-trivial statistics
    net.train()
    with torch.no_grad():
        for _ in range(3):
            net(paraboloid_patches(16, 48, 0.1, seed=5) @ torch.from_numpy(random_rotation(np.random.default_rng(1))).float())
    net.eval()
    p = paraboloid_patches(5, 48, 0.05, seed=6)
    with torch.no_grad():
        ref = net(p)
        fused = net.fuse_batchnorm_()(p)
    assert torch.allclose(ref.weights, fused.weights, atol=1e-5)
    assert torch.allclose(ref.offsets, fused.offsets, atol=1e-5)
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in net.modules())
    # the oneDNN fused kernels: switched on where available, same outputs as the plain folded layers
    on = net.use_fused_kernels_()
    assert on == (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise"))
    with torch.no_grad():
        kernels = net(p)
    assert torch.allclose(fused.weights, kernels.weights, atol=1e-5)
    assert torch.allclose(fused.offsets, kernels.offsets, atol=1e-5)
    if on:
        mlp = net.mlp2
        assert mlp._fused is not None and [relu for _, relu in mlp._fused] == [True]
        assert [relu for _, relu in net.head._fused] == [True] * len(net.cfg.head_dims) + [False]


def test_fine_branch_sees_the_fitted_points_at_unit_radius():
    """Scaling the fitted points (and not the rest of the patch) leaves the fine branch's features unchanged."""
    torch.manual_seed(0)
    net = AdaFitNet(ModelConfig(**{**TINY.__dict__, "use_fine_branch": True})).eval()
    p = paraboloid_patches(4, 48, 0.05, seed=7)
    s = TINY.scales[-1]
    seen = []
    net.fine_mlp.register_forward_hook(lambda mod, inp, out: seen.append((inp[0], out)))
    with torch.no_grad():
        net(p)
        q = p.clone()
        q[:, :s] *= 0.5
        net(q)
    (x0, f0), (x1, f1) = seen  # point-major (S, B, 3) inputs
    radius = x0.norm(dim=-1).amax(dim=0)
    assert torch.allclose(radius, torch.ones(4), atol=1e-6), radius
    assert torch.allclose(x0, x1, atol=1e-6) and torch.allclose(f0, f1, atol=1e-5)


def test_overrides_accept_exponent_numbers():
    from adafit.model.config import AdaFitConfig

    cfg = AdaFitConfig.from_yaml("adafit-lite").override(["train.weight_decay=1e-4", "train.epochs=3"])
    assert cfg.train.weight_decay == pytest.approx(1e-4) and cfg.train.epochs == 3
    for bad in ("train.weight_decay=abc", "train.epochs=2.5", "train.lr=nan"):
        with pytest.raises(ValueError, match="expected a number"):
            AdaFitConfig.from_yaml("adafit-lite").override([bad])


def test_batch_size_changes_speed_only():
    """The inference batch (a speed setting) leaves the normals as they are."""
    from adafit.inference import estimate_normals_adafit

    pts, _ = fibonacci_sphere(1500, rng=np.random.default_rng(2))
    a = estimate_normals_adafit(pts, "adafit-lite", batch_size=7)
    b = estimate_normals_adafit(pts, "adafit-lite", batch_size=1024)
    assert np.abs(a - b).max() < 1e-5
    with pytest.raises(ValueError, match="positive batch_size"):
        estimate_normals_adafit(pts, "adafit-lite", batch_size=0)


def test_variant_rms_loss_against_a_loop():
    """The per-variant RMS of the sine, averaged over the variants present, by hand; masked patches left out."""
    from adafit.training.loss import variant_rms

    g = torch.Generator().manual_seed(0)
    sine = torch.rand(40, generator=g, dtype=torch.float64)
    groups = torch.randint(0, 4, (40,), generator=g)
    groups[groups == 2] = 3  # group 2 absent
    mask = (torch.rand(40, generator=g) > 0.2).to(torch.float64)
    want = []
    for c in range(4):
        sel = [i for i in range(40) if groups[i] == c and mask[i] > 0]
        if sel:
            want.append(torch.sqrt(torch.stack([sine[i] ** 2 for i in sel]).mean() + 1e-8))
    assert torch.allclose(variant_rms(sine, groups, mask), torch.stack(want).mean())
    with pytest.raises(ValueError, match="expected groups of shape"):
        variant_rms(sine, None, mask)


def _naive_mlp(mlp, x, context=None):
    """A SharedMLP applied point by point, the context concatenated to every point's input (batch-major)."""
    layers = list(mlp.layers)
    first = layers[0]
    if context is None:
        y = x @ first.weight.T + first.bias
    else:
        w = torch.cat([first.weight, mlp.context.weight], dim=1)
        y = torch.cat([x, context[:, None].expand(-1, x.shape[1], -1)], dim=-1) @ w.T + first.bias
    for layer in layers[1:]:
        if isinstance(layer, torch.nn.Linear):
            y = y @ layer.weight.T + layer.bias
        elif isinstance(layer, torch.nn.BatchNorm1d):
            y = (y - layer.running_mean) / torch.sqrt(layer.running_var + layer.eps) * layer.weight + layer.bias
        else:
            y = torch.relu(y)
    return y


def _naive_forward(net, x, scales=None):
    """AdaFitNet's forward written out plainly over (B, N, C) features, as the paper describes it, over the cascade
    ``scales`` (the model's when None)."""
    cfg = net.cfg
    scales = cfg.scales if scales is None else scales
    assert x.shape[1] == scales[0]
    f = _naive_mlp(net.mlp2, _naive_mlp(net.mlp1, x))
    pooled = []
    for i, (pool, point) in enumerate(zip(net.csa_pool, net.csa_point)):
        pooled.append(_naive_mlp(pool, f.max(dim=1).values))
        f = _naive_mlp(point, f[:, : scales[i + 1]], torch.cat(pooled, dim=-1))
    s = f.shape[1]
    fine = x[:, :s] / x[:, s - 1].norm(dim=-1)[:, None, None]
    f = torch.cat([f, _naive_mlp(net.fine_mlp, fine)], dim=-1)
    g = _naive_mlp(net.global_mlp, f.max(dim=1).values)
    out = _naive_mlp(net.head, f, torch.cat([g] + pooled, dim=-1))
    offsets = out[..., 1:4].clone()
    offsets[:, 0] = 0.0
    return torch.sigmoid(out[..., 0]) + cfg.weight_eps, offsets


@pytest.mark.parametrize("fold", [False, True])
def test_network_equals_a_naive_batch_major_forward(fold):
    """The point-major layout, the un-materialised context and (folded) the fused kernels change no output."""
    torch.manual_seed(0)
    net = randomise_head(AdaFitNet(ModelConfig(**{**TINY.__dict__, "use_fine_branch": True})))
    net.train()
    with torch.no_grad():  # non-trivial BatchNorm statistics
        for _ in range(3):
            net(paraboloid_patches(16, 48, 0.1, seed=8))
    net.eval()
    p = paraboloid_patches(6, 48, 0.05, seed=9)
    with torch.no_grad():
        want_w, want_o = _naive_forward(net, p)
        if fold:
            net.fuse_batchnorm_().use_fused_kernels_()
        got = net(p)
    assert got.weights.shape == (6, TINY.scales[-1]) and got.offsets.shape == (6, TINY.scales[-1], 3)
    assert torch.allclose(got.weights, want_w, atol=1e-5, rtol=0)
    assert torch.allclose(got.offsets, want_o, atol=1e-5, rtol=0)
    assert got.offsets.is_contiguous()


def test_a_smaller_patch_runs_the_same_layers_over_a_proportional_cascade():
    """``patch=K``: the model's layers over K points, each scale shrunk by K / scales[0] (naive reference)."""
    torch.manual_seed(0)
    net = randomise_head(AdaFitNet(ModelConfig(**{**TINY.__dict__, "use_fine_branch": True}))).eval()
    assert TINY.cascade(None) == TINY.cascade(48) == (48, 32, 16) and TINY.cascade(30) == (30, 20, 10)
    p = paraboloid_patches(5, 30, 0.05, seed=4)
    with torch.no_grad():
        want_w, want_o = _naive_forward(net, p, scales=(30, 20, 10))
        got = net(p, patch=30)
        assert got.weights.shape == (5, 10)
        assert torch.allclose(got.weights, want_w, atol=1e-5, rtol=0)
        assert torch.allclose(got.offsets, want_o, atol=1e-5, rtol=0)
        with pytest.raises(ValueError, match="expected patches of 30 points, got 48"):
            net(paraboloid_patches(5, 48, 0.05, seed=4), patch=30)
    for bad in (49, 0, 12.0, True):  # more than the model's, none, not an integer
        with pytest.raises(ValueError, match="patch: expected an integer of at most the model's patch"):
            TINY.cascade(bad)
    with pytest.raises(ValueError, match=r"patch: expected at least 30 points \(the jet's 10 coefficients"):
        TINY.cascade(29)  # its last scale, 9 points, cannot hold a 3-jet


def test_normals_land_on_their_own_rows(rng):
    """Queries are processed in Z-order; each normal still comes back at its query's row."""
    pts, _ = fibonacci_sphere(1500, rng=np.random.default_rng(3))
    pts = pts[rng.permutation(len(pts))]
    every = estimate_normals_adafit(pts, "adafit-lite")
    q = rng.permutation(len(pts))[:300]
    assert np.abs(estimate_normals_adafit(pts, "adafit-lite", query=q) - every[q]).max() < 1e-6
    assert np.abs(estimate_normals_adafit(pts, "adafit-lite", query=q[:1]) - every[q[:1]]).max() < 1e-6


def test_chunks_on_threads_change_nothing(monkeypatch):
    """Chunks spread over threads give the one-thread normals, and torch's thread count is restored."""
    from adafit import inference

    pts, _ = fibonacci_sphere(1500, rng=np.random.default_rng(4))
    monkeypatch.setattr(inference, "KNN_CHUNK", 256)  # six chunks
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = estimate_normals_adafit(pts, "adafit-lite")
        torch.set_num_threads(2)
        seen = []
        two = estimate_normals_adafit(pts, "adafit-lite", progress=seen.append)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert np.abs(one - two).max() < 1e-6
    assert sum(seen) == len(pts)


def test_adafit_support_widens_on_dense_noisy_clouds_and_beats_the_trained_patch():
    """``k`` of an AdaFit model is its patch's support: "auto" (the default) spans 1,024 points of a dense sphere
    whose noise (10% of the radius) fills a 256-neighbourhood, and beats the plain 512-point patch there; a
    sparser sphere with the same noise keeps the plain patch, as a clean one does."""
    from adafit.auto_k import auto_k
    from adafit.normals import estimate_normals

    for n, want in ((100_000, 1024), (20_000, 512)):
        pts, nrm = fibonacci_sphere(n, rng=np.random.default_rng(0))
        noisy = pts + np.random.default_rng(1).uniform(-0.1, 0.1, size=pts.shape)
        assert auto_k(noisy, "adafit") == want and auto_k(pts, "adafit") == 512
        q = np.arange(0, n, 100)
        err = {k: rms(angle_errors(estimate_normals(noisy, "adafit-lite", k=k, query=q, smooth="never"), nrm[q]))
               for k in (None, "auto", 512)}
        assert err[None] == err["auto"]
        if want == 1024:
            assert err["auto"] < err[512] - 0.5
        else:
            assert err["auto"] == err[512]


def test_adafit_support_of_the_patch_size_is_the_plain_patch_and_bad_supports_raise():
    from adafit.inference import patch_sources

    pts, _ = fibonacci_sphere(3000, rng=np.random.default_rng(4))
    q = np.arange(0, 3000, 50)
    plain = estimate_normals_adafit(pts, "adafit-lite", query=q)
    np.testing.assert_array_equal(estimate_normals_adafit(pts, "adafit-lite", query=q, support=512), plain)
    wide = estimate_normals_adafit(pts, "adafit-lite", query=q, support=1024)
    assert not np.array_equal(wide, plain)
    np.testing.assert_array_equal(estimate_normals_adafit(pts, "adafit-lite", query=q, support=1024), wide)
    # the sources depend on the cloud alone: the query points get the normals the whole cloud's call gives them
    assert np.abs(estimate_normals_adafit(pts, "adafit-lite", support=1024)[q] - wide).max() < 1e-5
    assert len(patch_sources(pts, 512, 1024)) == 1500 and len(patch_sources(pts, 512, 10**6)) == 512
    for bad in (100, 511, 2.5, "wide", True):
        with pytest.raises(ValueError, match="support: expected"):
            estimate_normals_adafit(pts, "adafit-lite", query=q, support=bad)
