"""The weighted n-jet solver against analytic surfaces, plain least squares and gradcheck."""

import numpy as np
import pytest
import torch

from adafit.geometry.jet import (
    fit_jet,
    fit_jet_robust,
    jet_normals_at,
    jet_residuals,
    monomial_exponents,
    n_coefficients,
    vandermonde,
)

TOL_DEG = 1e-4


def angle_deg(a, b):
    cos = (a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1))
    return torch.rad2deg(torch.acos(cos.abs().clamp(max=1.0)))


def surface_patch(fn, n=200, seed=0, symmetric=False):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(1, n, 2, generator=g, dtype=torch.float64) * 2 - 1
    if symmetric:
        xy = torch.cat([xy, -xy], dim=1)
    z = fn(xy[..., 0], xy[..., 1])
    return torch.cat([xy, z[..., None]], dim=-1)


def test_monomials_and_counts():
    assert monomial_exponents(1) == ((0, 0), (1, 0), (0, 1))
    for order in (1, 2, 3, 4):
        assert n_coefficients(order) == (order + 1) * (order + 2) // 2
    with pytest.raises(ValueError, match="order"):
        monomial_exponents(5)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_plane_normal_exact(order):
    a, b, c = 0.3, -0.7, 0.2  # z = c + a x + b y
    p = surface_patch(lambda x, y: c + a * x + b * y)
    fit = fit_jet(p, order=order)
    exact = torch.tensor([[-a, -b, 1.0]], dtype=torch.float64)
    assert angle_deg(fit.normals, exact).max() < TOL_DEG
    assert torch.allclose(fit.coeffs[0, :3], torch.tensor([c, a, b], dtype=torch.float64), atol=1e-10)


@pytest.mark.parametrize("order", [2, 3, 4])
def test_paraboloid_normal_exact(order):
    # z = 0.1 x + 0.05 y + 0.8 x^2 - 0.4 x y + 0.3 y^2: normal at the origin (-0.1, -0.05, 1)
    p = surface_patch(lambda x, y: 0.1 * x + 0.05 * y + 0.8 * x**2 - 0.4 * x * y + 0.3 * y**2, seed=order)
    fit = fit_jet(p, order=order)
    assert angle_deg(fit.normals, torch.tensor([[-0.1, -0.05, 1.0]], dtype=torch.float64)).max() < TOL_DEG
    # the jet also gives the exact analytic normals away from the origin
    xy = p[..., :2]
    n_at = jet_normals_at(fit.coeffs, xy, order)
    fx = 0.1 + 1.6 * xy[..., 0] - 0.4 * xy[..., 1]
    fy = 0.05 - 0.4 * xy[..., 0] + 0.6 * xy[..., 1]
    exact = torch.stack([-fx, -fy, torch.ones_like(fx)], dim=-1)
    assert angle_deg(n_at, exact).max() < TOL_DEG


@pytest.mark.parametrize("order", [2, 3, 4])
def test_sphere_cap_normal_exact(order):
    # A cap of a sphere of radius 3 touching the origin: z = R - sqrt(R^2 - x^2 - y^2). The sample is
    # point-symmetric, so the odd coefficients, and with them the gradient at the origin, vanish exactly.
    r = 3.0
    p = surface_patch(lambda x, y: r - torch.sqrt(r**2 - x**2 - y**2), symmetric=True, seed=10 + order)
    w = torch.rand(1, p.shape[1] // 2, dtype=torch.float64, generator=torch.Generator().manual_seed(3)) + 0.1
    fit = fit_jet(p, torch.cat([w, w], dim=1), order=order)
    assert angle_deg(fit.normals, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)).max() < TOL_DEG
    # the sphere's curvature shows in the quadratic terms: z ~ (x^2 + y^2) / (2R)
    if order == 2:
        quad = fit.coeffs[0, 3:6]
        assert abs(quad[0] - 1 / (2 * r)) < 0.02 and abs(quad[2] - 1 / (2 * r)) < 0.02 and abs(quad[1]) < 0.01


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_unit_weights_equal_plain_least_squares(order, rng):
    pts = torch.from_numpy(rng.normal(size=(3, 60, 3)))
    fit = fit_jet(pts, order=order)
    for b in range(3):
        a = vandermonde(pts[b : b + 1, :, :2], order)[0].numpy()
        ref, *_ = np.linalg.lstsq(a, pts[b, :, 2].numpy(), rcond=None)
        np.testing.assert_allclose(fit.coeffs[b].numpy(), ref, rtol=1e-8, atol=1e-10)
    # and weights w act as sqrt(w) row scaling
    w = torch.from_numpy(rng.uniform(0.1, 2.0, size=(3, 60)))
    fitw = fit_jet(pts, w, order=order)
    for b in range(3):
        sw = np.sqrt(w[b].numpy())
        a = vandermonde(pts[b : b + 1, :, :2], order)[0].numpy()
        ref, *_ = np.linalg.lstsq(a * sw[:, None], pts[b, :, 2].numpy() * sw, rcond=None)
        np.testing.assert_allclose(fitw.coeffs[b].numpy(), ref, rtol=1e-8, atol=1e-10)


def test_gradcheck_points_and_weights(rng):
    pts = torch.from_numpy(rng.normal(size=(2, 20, 3))).requires_grad_(True)
    w = torch.from_numpy(rng.uniform(0.2, 1.0, size=(2, 20))).requires_grad_(True)
    for order in (1, 3):
        assert torch.autograd.gradcheck(lambda p, ww, order=order: fit_jet(p, ww, order=order).normals, (pts, w))
        assert torch.autograd.gradcheck(lambda p, ww, order=order: fit_jet(p, ww, order=order).coeffs, (pts, w))


def test_too_few_points_and_degenerate_raise():
    with pytest.raises(ValueError, match="needs at least 10 points"):
        fit_jet(torch.zeros(1, 9, 3, dtype=torch.float64), order=3)
    # collinear points: the 2-D design cannot determine a jet
    t = torch.linspace(-1, 1, 30, dtype=torch.float64)
    line = torch.stack([t, 2 * t, t**2], dim=-1)[None]
    with pytest.raises(ValueError, match="not determined"):
        fit_jet(line, order=2)
    # weights that switch off all but a few points
    p = surface_patch(lambda x, y: x * y, n=50)
    w = torch.zeros(1, 50, dtype=torch.float64)
    w[0, :5] = 1
    with pytest.raises(ValueError, match="not determined"):
        fit_jet(p, w, order=3)
    with pytest.raises(ValueError, match="weights of shape"):
        fit_jet(p, torch.ones(1, 49, dtype=torch.float64), order=3)
    # check=False returns the result and its (tiny) rcond for the caller to handle
    assert fit_jet(line, order=2, check=False).rcond.item() < 1e-9


def _angle_deg(n: torch.Tensor) -> float:
    """Angle of (1, 3) normals to +z."""
    return float(torch.rad2deg(torch.acos(n[0, 2].clamp(-1, 1))))


@pytest.mark.parametrize("order", [1, 2, 3])
def test_robust_fit_equals_plain_fit_on_exact_jets(order, rng):
    """Where the jet fits every point exactly, re-weighting changes nothing."""
    xy = torch.from_numpy(rng.uniform(-1, 1, size=(3, 60, 2)))
    beta = torch.from_numpy(rng.normal(size=(3, n_coefficients(order))))
    z = torch.einsum("bnm,bm->bn", vandermonde(xy, order), beta)
    pts = torch.cat([xy, z[..., None]], -1)
    plain, robust = fit_jet(pts, order=order), fit_jet_robust(pts, order=order, iterations=4)
    assert torch.allclose(robust.coeffs, plain.coeffs, atol=1e-8)
    assert torch.allclose(robust.coeffs, beta, atol=1e-8)
    assert jet_residuals(pts, robust.coeffs, order).abs().max() < 1e-9


@pytest.mark.parametrize("order", [1, 3])
def test_robust_fit_rejects_off_surface_points(order):
    """A noisy plane z = 0 with 8 points 0.6 above it on one side: least squares tilts, the re-fit does not."""
    g = torch.Generator().manual_seed(1)
    xy = torch.rand(1, 200, 2, generator=g, dtype=torch.float64) * 2 - 1
    z = 0.01 * torch.randn(1, 200, generator=g, dtype=torch.float64)
    off = (xy[..., 0] > 0.6) & (torch.arange(200) < 40)
    assert int(off.sum()) == 8
    pts = torch.cat([xy, torch.where(off, z + 0.6, z)[..., None]], -1)
    assert _angle_deg(fit_jet(pts, order=order).normals) > 3.0
    assert _angle_deg(fit_jet_robust(pts, order=order, iterations=5).normals) < 0.5
    assert fit_jet_robust(pts, order=order, iterations=0).coeffs.allclose(fit_jet(pts, order=order).coeffs)


def test_robust_fit_gradcheck_and_bad_arguments(rng):
    pts = torch.from_numpy(rng.normal(size=(2, 20, 3))).requires_grad_(True)
    w = torch.from_numpy(rng.uniform(0.2, 1.0, size=(2, 20))).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p, ww: fit_jet_robust(p, ww, order=1, iterations=2).normals, (pts, w))
    with pytest.raises(ValueError, match="iterations >= 0"):
        fit_jet_robust(pts.detach(), iterations=-1)
    with pytest.raises(ValueError, match="positive tuning"):
        fit_jet_robust(pts.detach(), tuning=0.0)


def _ridge_reference(pts, w, order, ridge):
    """Normal equations (A^T W A + L) beta = A^T W z with L_kk = ridge_d(k) (A^T W A)_kk on the curved terms."""
    out = []
    degrees = [i + j for i, j in monomial_exponents(order)]
    for b in range(pts.shape[0]):
        a = vandermonde(pts[b : b + 1, :, :2], order)[0].numpy()
        ww = w[b].numpy()
        ata = a.T @ (a * ww[:, None])
        pen = np.diag([ridge[b, d - 2].item() * ata[k, k] if d >= 2 else 0.0 for k, d in enumerate(degrees)])
        out.append(np.linalg.solve(ata + pen, a.T @ (ww * pts[b, :, 2].numpy())))
    return np.stack(out)


@pytest.mark.parametrize("order", [2, 3])
def test_ridge_fit_against_normal_equations(order, rng):
    pts = torch.from_numpy(rng.normal(size=(3, 40, 3)))
    w = torch.from_numpy(rng.uniform(0.1, 1.0, size=(3, 40)))
    ridge = torch.from_numpy(rng.uniform(0.0, 3.0, size=(3, order - 1)))
    fit = fit_jet(pts, w, order=order, ridge=ridge)
    np.testing.assert_allclose(fit.coeffs.numpy(), _ridge_reference(pts, w, order, ridge), rtol=1e-8, atol=1e-10)


def test_ridge_limits_plain_fit_and_plane_fit(rng):
    """ridge 0 is the plain 3-jet; a huge ridge on both curved degrees is the order-1 (plane) fit of the same points."""
    pts = torch.from_numpy(rng.normal(size=(2, 50, 3)))
    w = torch.from_numpy(rng.uniform(0.1, 1.0, size=(2, 50)))
    plain = fit_jet(pts, w, order=3)
    zero = fit_jet(pts, w, order=3, ridge=torch.zeros(2, 2, dtype=torch.float64))
    assert torch.allclose(zero.coeffs, plain.coeffs, atol=1e-10)
    plane = fit_jet(pts, w, order=1)
    stiff = fit_jet(pts, w, order=3, ridge=torch.full((2, 2), 1e12, dtype=torch.float64))
    assert angle_deg(stiff.normals, plane.normals).max() < 1e-4
    assert stiff.coeffs[:, 3:].abs().max() < 1e-5
    # stiff on the cubic terms only: the 2-jet
    quad = fit_jet(pts, w, order=3, ridge=torch.tensor([[0.0, 1e12]] * 2, dtype=torch.float64))
    assert angle_deg(quad.normals, fit_jet(pts, w, order=2).normals).max() < 1e-4


def test_ridge_trades_curvature_for_noise():
    """On a noisy plane a ridge lowers the 3-jet's normal error; on an exact paraboloid it costs accuracy."""
    g = torch.Generator().manual_seed(3)
    xy = torch.rand(64, 100, 2, generator=g, dtype=torch.float64) * 2 - 1
    noisy = torch.cat([xy, 0.05 * torch.randn(64, 100, 1, generator=g, dtype=torch.float64)], -1)
    up = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    ridge = torch.full((64, 2), 10.0, dtype=torch.float64)
    rms = lambda n: float(angle_deg(n, up).square().mean().sqrt())
    assert rms(fit_jet(noisy, order=3, ridge=ridge).normals) < 0.5 * rms(fit_jet(noisy, order=3).normals)
    bowl = surface_patch(lambda x, y: 0.2 * x + 1.5 * x**2 + 0.8 * y**2 + x * y * y)
    exact = torch.tensor([[-0.2, 0.0, 1.0]], dtype=torch.float64)
    assert angle_deg(fit_jet(bowl, order=3).normals, exact).max() < TOL_DEG
    assert angle_deg(fit_jet(bowl, order=3, ridge=torch.full((1, 2), 10.0, dtype=torch.float64)).normals, exact).max() > 0.1


def test_ridge_gradcheck_and_bad_ridge(rng):
    pts = torch.from_numpy(rng.normal(size=(2, 20, 3))).requires_grad_(True)
    w = torch.from_numpy(rng.uniform(0.2, 1.0, size=(2, 20))).requires_grad_(True)
    ridge = torch.from_numpy(rng.uniform(0.1, 2.0, size=(2, 2))).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p, ww, r: fit_jet(p, ww, order=3, ridge=r).normals, (pts, w, ridge))
    assert torch.autograd.gradcheck(lambda p, ww, r: fit_jet_robust(p, ww, order=3, iterations=1, ridge=r).normals,
                                    (pts, w, ridge))
    with pytest.raises(ValueError, match=r"ridge of shape \(2, 2\)"):
        fit_jet(pts.detach(), order=3, ridge=torch.ones(2, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="non-negative ridge"):
        fit_jet(pts.detach(), order=3, ridge=-torch.ones(2, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="non-negative ridge"):
        fit_jet(pts.detach(), order=3, ridge=torch.full((2, 2), float("nan"), dtype=torch.float64))
