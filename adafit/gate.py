"""Where PCA's normal can be trusted and the network is not needed: the gate of the AdaFit models.

A point's PCA neighbourhood (``k="auto"``, the same as ``estimate_normals(points, "pca")``) has a relative
thickness: the RMS distance of its points to their plane over the neighbourhood's radius. On a smooth surface that
is the noise's (and the sampling's) share; where the neighbourhood straddles an edge, a corner or a step, or bends
more than the rest of the cloud, it is thicker. A k-point thickness fluctuates by about 1/sqrt(k) of itself from
point to point on the same surface, so a point goes to the network where its thickness exceeds the cloud's typical
one (the median) by more than ``z`` such fluctuations, ``typical * (1 + z / sqrt(k))``, and exceeds
:data:`adafit.constants.GATE_FLAT`; the others keep PCA's normal. On a cloud whose noise fills PCA's fine
neighbourhoods (its ``k="auto"`` above :data:`adafit.constants.GATE_CLEAN_K`) PCA is trusted nowhere: there the
network's gain is spread over the smooth parts, and every point goes to it. On a cloud with no noise to speak of the
network's patches are smaller than the model's (:func:`gate_patch`): a thick neighbourhood there is a crease or a bend,
which a wide patch reaches across, and there is no noise for a wide one to average. How the rule, ``z`` and the patch
were chosen, on the train split: ``research/reports/gate.md``, ``research/reports/gate_hybrid.md`` and
``research/reports/gate_patch.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from adafit.auto_k import auto_k
from adafit.constants import GATE_CLEAN_K, GATE_FLAT, GATE_PATCH_SHARE, GATE_PATCH_TYPICAL
from adafit.geometry.frames import pca_frames
from adafit.geometry.noise import estimate_noise
from adafit.geometry.patches import extract_patches
from adafit.geometry.validate import as_indices, as_points


class GateFigures(NamedTuple):
    """What :func:`gate_figures` measures at the query points.

    normals : (m, 3) PCA unit normals (``k`` neighbours)
    thickness : (m,) RMS distance of the neighbourhood to its plane over its radius
    typical : the cloud's median of ``thickness`` (``estimate_noise(points, k=k).relative``)
    k : the neighbourhood size (PCA's ``k="auto"``)
    """

    normals: np.ndarray
    thickness: np.ndarray
    typical: float
    k: int


#: Neighbours gathered per batch of :func:`gate_figures` (16,384 queries at k = 16: 6 MB of float64 patches). Few
#: large searches: each threaded search starts its threads anew.
GATE_BATCH_NEIGHBOURS = 1 << 18


def gate_figures(points, query=None, *, tree: cKDTree | None = None, k: int | None = None) -> GateFigures:
    """PCA's normals and the gate's figures of an (n, 3) cloud at ``query`` ((m,) indices; all points if None).

    ``tree``: a KD-tree already built on ``points``; ``k``: PCA's ``k="auto"`` of the cloud where already known."""
    pts = as_points(points, min_points=16)
    idx = np.arange(len(pts)) if query is None else as_indices(query, len(pts))
    tree = cKDTree(pts) if tree is None else tree
    k = auto_k(pts, "pca", tree=tree) if k is None else int(k)
    batch_size = max(1, GATE_BATCH_NEIGHBOURS // k)
    normals, thickness = np.empty((len(idx), 3)), np.empty(len(idx))
    for start in range(0, len(idx), batch_size):
        sl = slice(start, start + batch_size)
        frame = pca_frames(extract_patches(pts, idx[sl], k, tree=tree).points)
        normals[sl] = frame.axes[..., 0].numpy()
        thickness[sl] = frame.eigenvalues[:, 0].clamp(min=0).sqrt().numpy()  # the patch has unit radius
    typical = estimate_noise(pts, k=k, tree=tree).relative
    return GateFigures(normals, thickness, typical, k)


def network_everywhere(k: int) -> bool:
    """Whether a cloud whose PCA ``k="auto"`` is ``k`` sends every point to the network (its noise fills PCA's fine
    neighbourhoods: ``k`` above :data:`adafit.constants.GATE_CLEAN_K`)."""
    return int(k) > GATE_CLEAN_K


def gate_patch(model_patch: int, typical: float, support: int | None = None) -> tuple[int, int | None]:
    """The network's patches at the points the gate sends it on a clean cloud whose typical thickness is ``typical``
    (:attr:`GateFigures.typical`), for a model whose input patch is ``model_patch`` points drawn from the ``support``
    nearest (None: the patch's own): ``(points, support)``. Where ``typical`` is at most
    :data:`adafit.constants.GATE_PATCH_TYPICAL` (no noise to speak of) both are :data:`adafit.constants.GATE_PATCH_SHARE`
    of the model's (``adafit-lite``: 256 of 512, from the nearest 256); elsewhere the model's own."""
    if not typical <= GATE_PATCH_TYPICAL:
        return int(model_patch), support
    points = int(model_patch * GATE_PATCH_SHARE)
    return points, None if support is None else max(points, int(support * GATE_PATCH_SHARE))


def gate_fires(figures: GateFigures, z: float) -> np.ndarray:
    """(m,) bool: the points :func:`gate_figures` measured that go to the network at ``z`` (>= 0): every point of a
    cloud :func:`network_everywhere` names, else those thicker than ``typical * (1 + z / sqrt(k))`` and than
    :data:`adafit.constants.GATE_FLAT`."""
    if isinstance(z, bool) or not isinstance(z, (int, float, np.floating)) or not z >= 0 or not np.isfinite(z):
        raise ValueError(f"gate: expected a finite z >= 0, got {z!r}")
    if network_everywhere(figures.k):
        return np.ones(len(figures.thickness), dtype=bool)
    return figures.thickness > max(figures.typical * (1.0 + z / np.sqrt(figures.k)), GATE_FLAT)
