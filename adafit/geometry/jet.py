"""Weighted least-squares n-jet fitting (Cazals & Pouget 2005), batched over patches.

One solver serves the classical jet baseline and AdaFit. A patch is given in a height-field
frame (z along an estimate of the normal, the query point at the origin); the jet

    z = J_n(x, y) = sum_{i + j <= n} beta_ij x^i y^j

is fitted by weighted least squares and its normal at the origin is
(-beta_10, -beta_01, 1) / ||.||.
"""

from __future__ import annotations

from functools import cache
from typing import NamedTuple

import torch

from adafit.constants import JET_RCOND, ROBUST_TUNING


@cache
def monomial_exponents(order: int) -> tuple[tuple[int, int], ...]:
    """Exponents (i, j) of x^i y^j for a jet of ``order``, by total degree: 1, x, y, x^2, xy, y^2, ..."""
    if order not in (1, 2, 3, 4):
        raise ValueError(f"jet order: expected 1, 2, 3 or 4, got {order!r}")
    return tuple((d - j, j) for d in range(order + 1) for j in range(d + 1))


def n_coefficients(order: int) -> int:
    """Number of jet coefficients, (n + 1)(n + 2) / 2."""
    return len(monomial_exponents(order))


def vandermonde(xy: torch.Tensor, order: int) -> torch.Tensor:
    """Design matrix of the jet: (B, N, 2) -> (B, N, M) with columns x^i y^j in :func:`monomial_exponents` order."""
    x, y = xy[..., 0], xy[..., 1]
    xp = [torch.ones_like(x)]
    yp = [torch.ones_like(y)]
    for _ in range(order):
        xp.append(xp[-1] * x)
        yp.append(yp[-1] * y)
    return torch.stack([xp[i] * yp[j] for i, j in monomial_exponents(order)], dim=-1)


class JetFit(NamedTuple):
    """Result of :func:`fit_jet`.

    coeffs : (B, M) jet coefficients in :func:`monomial_exponents` order
    normals : (B, 3) unit normal of the jet at the origin, in the patch's frame (z > 0)
    rcond : (B,) reciprocal condition number of the column-equilibrated weighted design matrix
    """

    coeffs: torch.Tensor
    normals: torch.Tensor
    rcond: torch.Tensor


def monomial_degrees(order: int) -> tuple[int, ...]:
    """Total degree i + j of each jet coefficient, in :func:`monomial_exponents` order."""
    return tuple(i + j for i, j in monomial_exponents(order))


def fit_jet(points: torch.Tensor, weights: torch.Tensor | None = None, *, order: int = 3,
            ridge: torch.Tensor | None = None, check: bool = True) -> JetFit:
    """Weighted least-squares n-jet of each patch, optionally with a ridge on its curved terms.

    Parameters
    ----------
    points : (B, N, 3) patches in a height-field frame, query at the origin
    weights : (B, N) non-negative per-point weights, or None for unit weights
    order : jet order, 1 to 4
    ridge : (B, order - 1) non-negative penalties on the coefficients of degree 2, ..., order, or None.
        The fit minimises ``sum_n w_n r_n^2 + sum_k ridge_d(k) (sum_n w_n A_nk^2) beta_k^2``: each
        penalty is relative to its column's own weighted energy, so it does not depend on the
        patch's scale, point count or weight sum. 0 is the plain fit; as it grows the fit tends to
        the lower-order one (all of them large: the weighted plane fit of order 1).
    check : raise ``ValueError`` where the solve is ill-conditioned (fewer effective points
        than coefficients, or points that do not determine the jet) instead of returning it

    The solve is a QR factorisation of sqrt(W) A with equilibrated columns, so its accuracy
    follows cond(A) rather than cond(A)^2; it is differentiable in ``points``, ``weights`` and ``ridge``.
    """
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"fit_jet: expected points of shape (B, N, 3), got {tuple(points.shape)}")
    m = n_coefficients(order)
    b, n, _ = points.shape
    if n < m:
        raise ValueError(f"fit_jet: a {order}-jet has {m} coefficients and needs at least {m} points per patch, got {n}")
    if weights is None:
        weights = points.new_ones(b, n)
    elif weights.shape != (b, n):
        raise ValueError(f"fit_jet: expected weights of shape {(b, n)}, got {tuple(weights.shape)}")
    a = vandermonde(points[..., :2], order)
    sw = weights.clamp_min(0).sqrt()
    aw = a * sw[..., None]
    zw = points[..., 2] * sw
    col = aw.detach().abs().amax(dim=1).clamp_min(torch.finfo(points.dtype).tiny)  # (B, M)
    aw = aw / col[:, None, :]
    if ridge is not None:
        if ridge.shape != (b, order - 1):
            raise ValueError(f"fit_jet: expected ridge of shape {(b, order - 1)} (one penalty per degree 2..{order}), "
                             f"got {tuple(ridge.shape)}")
        if bool((ridge.detach() < 0).any()) or not bool(torch.isfinite(ridge.detach()).all()):
            raise ValueError("fit_jet: expected finite non-negative ridge penalties")
        degrees = monomial_degrees(order)
        curved = [k for k, d in enumerate(degrees) if d >= 2]
        if curved:
            # the penalty as extra rows sqrt(ridge_d) * ||column k|| e_k with zero targets, so QR still solves it
            degree = torch.tensor([degrees[k] - 2 for k in curved], device=points.device)
            scale = ridge[:, degree].sqrt() * aw[:, :, curved].norm(dim=1)  # (B, C)
            rows = torch.zeros(b, len(curved), m, dtype=aw.dtype, device=aw.device)
            rows[:, torch.arange(len(curved)), curved] = scale
            aw = torch.cat([aw, rows], dim=1)
            zw = torch.cat([zw, zw.new_zeros(b, len(curved))], dim=1)
    q, r = torch.linalg.qr(aw, mode="reduced")
    with torch.no_grad():
        sv = torch.linalg.svdvals(r)
        rcond = sv[:, -1] / sv[:, 0].clamp_min(torch.finfo(points.dtype).tiny)
    if check:
        bad = ~(rcond > JET_RCOND)
        if bool(bad.any()):
            raise ValueError(
                f"fit_jet: the {order}-jet is not determined by {int(bad.sum())} patch(es) "
                f"(reciprocal condition {float(rcond.min()):.2e} < {JET_RCOND:g}: too few weighted points or "
                f"degenerate positions), first at batch index {int(bad.nonzero()[0, 0])}"
            )
    qtz = torch.einsum("bnm,bn->bm", q, zw)
    beta = torch.linalg.solve_triangular(r, qtz[..., None], upper=True)[..., 0] / col
    normals = torch.stack([-beta[:, 1], -beta[:, 2], torch.ones_like(beta[:, 0])], dim=-1)
    normals = normals / normals.norm(dim=-1, keepdim=True)
    return JetFit(beta, normals, rcond)


def jet_normals_at(coeffs: torch.Tensor, xy: torch.Tensor, order: int) -> torch.Tensor:
    """Analytic unit normals of fitted jets at given points.

    coeffs : (B, M); xy : (B, N, 2) in the jet's frame. Returns (B, N, 3): (-f_x, -f_y, 1)/||.||.
    """
    x, y = xy[..., 0], xy[..., 1]
    fx = torch.zeros_like(x)
    fy = torch.zeros_like(x)
    for c, (i, j) in enumerate(monomial_exponents(order)):
        beta = coeffs[:, c : c + 1]
        if i > 0:
            fx = fx + beta * i * x ** (i - 1) * y**j
        if j > 0:
            fy = fy + beta * j * x**i * y ** (j - 1)
    n = torch.stack([-fx, -fy, torch.ones_like(fx)], dim=-1)
    return n / n.norm(dim=-1, keepdim=True)


def jet_residuals(points: torch.Tensor, coeffs: torch.Tensor, order: int) -> torch.Tensor:
    """Height residuals z - J(x, y) of (B, N, 3) points against fitted jets (B, M): (B, N)."""
    return points[..., 2] - torch.einsum("bnm,bm->bn", vandermonde(points[..., :2], order), coeffs)


def fit_jet_robust(points: torch.Tensor, weights: torch.Tensor | None = None, *, order: int = 3, iterations: int = 3,
                   tuning: float = ROBUST_TUNING, ridge: torch.Tensor | None = None, check: bool = True) -> JetFit:
    """Iteratively re-weighted least-squares jet: after each fit every point's weight is its given
    weight times the Cauchy weight 1 / (1 + (r / (tuning * s))^2) of its residual r, with s the
    patch's median absolute residual (robust scale); ``iterations`` re-fits follow the first fit.

    points : (B, N, 3), weights : (B, N) and ridge : (B, order - 1) as in :func:`fit_jet`. Points across a sharp edge or
    off the surface lose weight, so the fit follows the side the query lies on. On points the jet
    fits exactly (r = 0 everywhere) the result equals :func:`fit_jet`'s.
    """
    if iterations < 0:
        raise ValueError(f"fit_jet_robust: expected iterations >= 0, got {iterations}")
    if tuning <= 0:
        raise ValueError(f"fit_jet_robust: expected a positive tuning constant, got {tuning}")
    base = points.new_ones(points.shape[:2]) if weights is None else weights
    fit = fit_jet(points, base, order=order, ridge=ridge, check=check)
    for _ in range(iterations):
        r = jet_residuals(points, fit.coeffs, order)
        scale = r.abs().median(dim=1, keepdim=True).values
        # exact fits have residuals at rounding level: a floor relative to the patch keeps their weights
        floor = 1e-9 * points.detach()[..., :2].abs().amax(dim=(1, 2)).clamp_min(1e-30)[:, None]
        scale = torch.maximum(scale, floor)
        fit = fit_jet(points, base / (1 + (r / (tuning * scale)) ** 2), order=order, ridge=ridge, check=check)
    return fit
