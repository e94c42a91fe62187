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
    workers: int | None = None,
    sources: np.ndarray | None = None,
) -> Patches:
    """The ``k``-nearest-neighbour patch of every query index.

    With ``sources`` the neighbours are drawn from those points only, which widens the patch at the same
    ``k``: row 0 is still the query itself, followed by its ``k - 1`` nearest sources other than itself.

    Parameters
    ----------
    points : (n, 3) float cloud
    query : (m,) int indices of the query points
    k : neighbours per patch (the query point included)
    tree : KD-tree on ``points`` (on ``points[sources]`` with ``sources``) to reuse
    dtype : dtype of the returned tensors
    workers : threads of the kNN search (-1: all; None: :func:`adafit.geometry.knn.query_threads`)
    sources : (s,) distinct int indices of the points neighbours are drawn from, s >= k; None: all
    """
    if sources is None:
        knn = knn_points(points, points[query], k, tree=tree, workers=workers)
        idx, dists = knn.idx, knn.dists
    else:
        idx, dists = _source_neighbours(points, query, k, sources, tree, workers)
    radius = np.maximum(dists[:, -1], np.finfo(np.float64).tiny)
    # (m, k, 3) float64, a new array: centred and scaled in place (the same values, fewer passes)
    local = points[idx].astype(np.float64, copy=False)
    local -= points[query][:, None, :]
    local /= radius[:, None, None]
    pts = torch.from_numpy(local).to(dtype)
    return Patches(pts, idx, torch.from_numpy(radius).to(dtype))


def _source_neighbours(points, query, k, sources, tree, workers) -> tuple[np.ndarray, np.ndarray]:
    """(m, k) indices and distances of the query itself followed by its k - 1 nearest sources but itself."""
    src = np.asarray(sources)
    knn = knn_points(points[src], points[query], k, tree=tree, workers=workers)
    idx = src[knn.idx]
    # a query that is not a source is put in front of its k - 1 nearest sources; one that is finds itself first
    # (the cloud has no duplicates), and its k neighbours stand
    out_idx, out_d = np.empty_like(idx), np.empty_like(knn.dists)
    out_idx[:, 0], out_idx[:, 1:] = query, idx[:, :-1]
    out_d[:, 0], out_d[:, 1:] = 0.0, knn.dists[:, :-1]
    own = idx[:, 0] == query
    out_idx[own], out_d[own] = idx[own], knn.dists[own]
    return out_idx, out_d
