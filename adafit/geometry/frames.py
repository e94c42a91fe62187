"""Local patches and their PCA frames, batched over (B, N, 3) tensors."""

from __future__ import annotations

from typing import NamedTuple

import torch

from adafit.constants import DEGENERATE_EIG_RATIO


class PCAFrame(NamedTuple):
    """Principal axes of a batch of patches.

    eigenvalues : (B, 3) ascending
    axes : (B, 3, 3) columns are unit eigenvectors in the same order, right-handed;
        ``axes[..., 0]`` is the PCA normal. A world vector ``v`` has frame coordinates ``axes^T v``.
    """

    eigenvalues: torch.Tensor
    axes: torch.Tensor


def weighted_covariance(points: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Covariance of each patch about its (weighted) centroid.

    points : (B, N, 3); weights : (B, N) non-negative or None. Returns (B, 3, 3).
    """
    if weights is None:
        d = points - points.mean(dim=1, keepdim=True)
        return d.transpose(1, 2) @ d / points.shape[1]
    w = weights / weights.sum(dim=1, keepdim=True)
    centroid = (w[..., None] * points).sum(dim=1, keepdim=True)
    d = points - centroid
    return torch.einsum("bn,bni,bnj->bij", w, d, d)


def pca_frames(points: torch.Tensor, weights: torch.Tensor | None = None, *, check: bool = True) -> PCAFrame:
    """PCA frame of each patch (B, N, 3); optional per-point weights (B, N).

    With ``check`` a degenerate patch (coincident or collinear points, where the middle
    eigenvalue vanishes against the largest) raises ``ValueError``.
    """
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"pca_frames: expected points of shape (B, N, 3), got {tuple(points.shape)}")
    if points.shape[1] < 3:
        raise ValueError(f"pca_frames: expected at least 3 points per patch, got {points.shape[1]}")
    cov = weighted_covariance(points, weights)
    evals, evecs = torch.linalg.eigh(cov)
    if check:
        scale = evals[:, 2].abs()
        bad = (evals[:, 1] <= DEGENERATE_EIG_RATIO * scale) | (scale == 0)
        if bool(bad.any()):
            raise ValueError(
                f"pca_frames: expected neighbourhoods spanning a surface, got {int(bad.sum())} degenerate "
                f"patch(es) (coincident or collinear points), first at batch index {int(bad.nonzero()[0, 0])}"
            )
    # Right-handed: third axis = first x second.
    third = torch.linalg.cross(evecs[..., 0], evecs[..., 1], dim=-1)
    axes = torch.stack([evecs[..., 0], evecs[..., 1], third], dim=-1)
    return PCAFrame(evals, axes)


def to_height_field_frame(points: torch.Tensor, axes: torch.Tensor) -> torch.Tensor:
    """Express patches in a frame whose z axis is the PCA normal.

    points : (B, N, 3) world coordinates (centred on the query); axes : (B, 3, 3) from
    :func:`pca_frames`. Returns (B, N, 3) with columns (t1, t2, n): ``x`` along the largest
    principal axis, ``y`` along the middle one, ``z`` along the normal.
    """
    return torch.einsum("bni,bij->bnj", points, height_field_rotation(axes))


def height_field_rotation(axes: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) rotation ``F`` with ``world = F @ local`` for the frame of :func:`to_height_field_frame`."""
    frame = torch.stack([axes[..., 2], axes[..., 1], axes[..., 0]], dim=-1)  # columns: t_big, t_mid, normal
    return frame * torch.det(frame)[:, None, None].sign()  # a rotation, not a reflection


def orient_axes_by_first_moment(points: torch.Tensor, axes: torch.Tensor) -> torch.Tensor:
    """Fix the sign ambiguity of PCA axes so that frames rotate with the cloud.

    points : (B, N, 3) patches centred on their query point; axes : (B, 3, 3) columns from
    :func:`pca_frames`. Each of the two principal axes (columns 1, 2) is flipped so that the
    patch's mean lies on its positive side; column 0 becomes their cross product. Returns (B, 3, 3).
    """
    mean = points.mean(dim=1)  # (B, 3)
    a1 = axes[..., 1] * torch.where((mean * axes[..., 1]).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(axes)
    a2 = axes[..., 2] * torch.where((mean * axes[..., 2]).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(axes)
    a0 = torch.linalg.cross(a1, a2, dim=-1)
    return torch.stack([a0, a1, a2], dim=-1)
