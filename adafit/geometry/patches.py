"""Neighbourhood patches of a cloud: gathered, centred on the query point, scaled to unit radius."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree

from adafit.geometry.knn import knn_points


class Patches(NamedTuple):
    """A batch of kNN patches.

    points : (m, k, 3) neighbours minus the query point, divided by ``radius``; row 0 is the query
    idx : (m, k) int64 neighbour indices into the cloud, nearest first
    radius : (m,) distance to the farthest neighbour (the scale that was divided out)
    """

    points: torch.Tensor
    idx: np.ndarray
    radius: torch.Tensor


def extract_patches(
    points: np.ndarray,
    query: np.ndarray,
    k: int,
    *,
    tree: cKDTree | None = None,
    dtype: torch.dtype = torch.float64,
    workers: int = -1,
) -> Patches:
    """The ``k``-nearest-neighbour patch of every query index.

    Parameters
    ----------
    points : (n, 3) float cloud
    query : (m,) int indices of the query points
    k : neighbours per patch (the query point included)
    tree : KD-tree on ``points`` to reuse
    dtype : dtype of the returned tensors
    workers : threads of the kNN search (-1: all)
    """
    knn = knn_points(points, points[query], k, tree=tree, workers=workers)
    radius = np.maximum(knn.dists[:, -1], np.finfo(np.float64).tiny)
    # (m, k, 3) float64, a new array: centred and scaled in place (the same values, fewer passes)
    local = points[knn.idx].astype(np.float64, copy=False)
    local -= points[query][:, None, :]
    local /= radius[:, None, None]
    pts = torch.from_numpy(local).to(dtype)
    return Patches(pts, knn.idx, torch.from_numpy(radius).to(dtype))
