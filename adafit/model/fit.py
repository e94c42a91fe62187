"""AdaFit's forward pass as geometry: align a patch, let the network predict, fit the jet.

Everything here except the call of ``net`` is a pure function of tensors.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from adafit.geometry.frames import orient_axes_by_first_moment, pca_frames
from adafit.geometry.jet import fit_jet_robust, jet_normals_at
from adafit.model.network import AdaFitNet


class AdaFitOutput(NamedTuple):
    """Result of :func:`adafit_forward`.

    normals : (B, 3) unit normals in the world frame of the input patches
    weights : (B, S) fit weights of the S nearest points
    offsets : (B, S, 3) their offsets, in the PCA frame (units of the patch radius)
    fitted : (B, S, 3) the moved points the jet was fitted to, in the PCA frame
    neighbour_normals : (B, S, 3) the jet's analytic normals at the fitted points, world frame, or None
    rcond : (B,) reciprocal condition numbers of the solves
    ridge : (B, jet_order - 1) the predicted ridge penalties of the fit, or None
    """

    normals: torch.Tensor
    weights: torch.Tensor
    offsets: torch.Tensor
    fitted: torch.Tensor
    neighbour_normals: torch.Tensor
    rcond: torch.Tensor
    ridge: torch.Tensor | None = None


def patch_frame(patches: torch.Tensor, *, check: bool = False) -> torch.Tensor:
    """(B, K, 3) patches centred on their query -> (B, 3, 3) PCA frame (columns: normal, mid, major),
    signs fixed so that it rotates with the patch; frame coordinates are ``p @ frame``. With ``check`` a collinear
    or coincident patch raises ``ValueError``, as the classical estimators' frames do."""
    frame = pca_frames(patches, check=check).axes
    return orient_axes_by_first_moment(patches, frame)


def height_field_patches(patches: torch.Tensor, *, check: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, K, 3) patches -> (B, K, 3) the same points in their PCA height-field frame (x major, y mid,
    z the PCA normal) and that frame (B, 3, 3), with ``local = patches @ frame``."""
    frame = patch_frame(patches, check=check)
    hf = torch.stack([frame[..., 2], frame[..., 1], frame[..., 0]], dim=-1)
    return patches @ hf, hf


def adafit_forward(net: AdaFitNet, patches: torch.Tensor, *, check: bool = True,
                   neighbour_normals: bool = True, refit: int = 0, patch: int | None = None) -> AdaFitOutput:
    """Normals of (B, K, 3) patches (centred on the query, unit radius, nearest first).

    The patch is rotated into its PCA frame with z the PCA normal; the network predicts weights
    and offsets of the ``scales[-1]`` nearest points (and, with ``adaptive_ridge``, the jet's ridge
    penalties); a weighted ``jet_order``-jet is fitted to the moved points and its normal at the
    origin rotated back. With ``check`` an ill-conditioned solve raises ``ValueError``. Without
    ``neighbour_normals`` (inference) that output is None.
    ``refit`` > 0: that many robust re-fits on top of the predicted weights (:func:`fit_jet_robust`).
    ``patch``: K when the patches are smaller than the model's (``AdaFitNet.forward``'s ``patch``).
    """
    local, hf = height_field_patches(patches, check=check)
    pred = net(local, patch=patch)
    s = pred.weights.shape[1]
    rot = pred.rotation
    # points seen by the head live in the transformer's frame: the jet is fitted there
    fitted = local[:, :s] @ rot + pred.offsets
    fit = fit_jet_robust(fitted, pred.weights, order=net.cfg.jet_order, iterations=refit, ridge=pred.ridge, check=check)
    to_world = hf @ rot  # world = to_world @ jet-frame vector
    normals = torch.einsum("bij,bj->bi", to_world, fit.normals)
    nn_world = None
    if neighbour_normals:
        nn_local = jet_normals_at(fit.coeffs, fitted[..., :2], net.cfg.jet_order)
        nn_world = torch.einsum("bij,bsj->bsi", to_world, nn_local)
    return AdaFitOutput(normals, pred.weights, pred.offsets, fitted, nn_world, fit.rcond, pred.ridge)
