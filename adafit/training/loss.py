"""DeepFit's loss, which AdaFit follows: pure functions of predictions and ground truth."""

from __future__ import annotations

from typing import NamedTuple

import torch

from adafit.model.config import LossConfig


def sine_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """|a x b| for unit vectors (..., 3): the sine of the unoriented angle between them."""
    return torch.linalg.cross(a, b, dim=-1).norm(dim=-1)


def variant_rms(sine: torch.Tensor, groups: torch.Tensor | None, mask: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Mean over the groups present of sqrt(mean sine^2) within each group: sine, groups, mask (B,)."""
    if groups is None or groups.shape != sine.shape:
        raise ValueError(f"variant_rms: expected groups of shape {tuple(sine.shape)}, got "
                         f"{None if groups is None else tuple(groups.shape)}")
    n_groups = int(groups.max()) + 1
    count = torch.zeros(n_groups, dtype=sine.dtype, device=sine.device).index_add_(0, groups, mask)
    total = torch.zeros(n_groups, dtype=sine.dtype, device=sine.device).index_add_(0, groups, mask * sine**2)
    present = count > 0
    return torch.sqrt(total[present] / count[present] + eps).mean()


class LossTerms(NamedTuple):
    """Scalar loss terms; ``total`` is what is minimised."""

    total: torch.Tensor
    normal: torch.Tensor
    consistency: torch.Tensor
    weight_reg: torch.Tensor
    offset_reg: torch.Tensor


def adafit_loss(
    normals: torch.Tensor,
    gt_normals: torch.Tensor,
    neighbour_normals: torch.Tensor,
    gt_neighbour_normals: torch.Tensor,
    weights: torch.Tensor,
    offsets: torch.Tensor,
    cfg: LossConfig,
    mask: torch.Tensor | None = None,
    groups: torch.Tensor | None = None,
) -> LossTerms:
    """The training loss of a batch; ``cfg.normal`` picks the sine or its square as the normal term.

    normals, gt_normals : (B, 3); neighbour_normals, gt_neighbour_normals : (B, S, 3);
    weights : (B, S); offsets : (B, S, 3); mask : (B,) bool of the patches to count (all if None);
    groups : (B,) int noise variant of each patch (needed by ``variant_rms``).
    """
    if mask is None:
        mask = torch.ones(normals.shape[0], dtype=torch.bool, device=normals.device)
    m = mask.to(normals.dtype)
    denom = m.sum().clamp_min(1.0)

    def mean_b(x: torch.Tensor) -> torch.Tensor:
        return (x * m).sum() / denom

    sine = sine_error(normals, gt_normals)
    if cfg.normal == "variant_rms":
        normal = variant_rms(sine, groups, m)
    else:
        normal = mean_b(sine**2 if cfg.normal == "sine_squared" else sine)
    consistency = mean_b((weights * sine_error(neighbour_normals, gt_neighbour_normals)).mean(dim=1))
    weight_reg = mean_b((-torch.log(weights)).mean(dim=1))
    offset_reg = mean_b((offsets**2).sum(dim=-1).mean(dim=1))
    total = normal + cfg.consistency * consistency + cfg.weight_reg * weight_reg + cfg.offset_reg * offset_reg
    return LossTerms(total, normal, consistency, weight_reg, offset_reg)
