"""Feature-preserving smoothing of estimated normals over a wider neighbourhood than they were fitted on."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from adafit.constants import SMOOTH_K, SMOOTH_SIGMA
from adafit.geometry.knn import knn_points
from adafit.geometry.validate import as_indices, as_normals, as_points

#: ``"average"``: the weighted mean of the sign-aligned neighbour normals (a bilateral normal filter);
#: ``"pca"``: the least-variance axis of the neighbour positions, weighted the same way (a plane fit over
#: the wider support that leaves out the points of other surfaces).
FILTER_MODES = ("average", "pca")


def filter_weights(dots: np.ndarray, dists: np.ndarray, sigma_angle: float) -> np.ndarray:
    """Bilateral weights of each centre's neighbours: a spatial Gaussian (scale: the distance to the farthest
    neighbour) times a range Gaussian in the unoriented angle between the neighbour's normal and the centre's.

    Parameters
    ----------
    dots : (m, k) float dot products of each centre's unit normal with those of its k neighbours
    dists : (m, k) float distances of the neighbours, ascending
    sigma_angle : range-kernel scale in radians

    Returns
    -------
    weights : (m, k) float64, positive, the centre's own weight (distance 0, angle 0) being 1
    """
    radius = np.maximum(dists[:, -1:], np.finfo(float).tiny)
    angle = np.arccos(np.clip(np.abs(dots), 0.0, 1.0))
    return np.exp(-((dists / radius) ** 2) - (angle / sigma_angle) ** 2)


def filter_normals(points, normals, *, k: int = SMOOTH_K, sigma_angle: float = SMOOTH_SIGMA, mode: str = "average", query=None,
                   sources=None, tree: cKDTree | None = None, batch_size: int = 4096) -> np.ndarray:
    """Normals re-estimated from the ``k`` nearest points, each weighted by how near it lies and how close
    its given normal is to the point's own (:func:`filter_weights`).

    The given normals (any estimator's) decide which neighbours belong to the point's surface; the wider
    support then averages their noise out, while neighbours across a sharp edge, whose normals differ by
    more than ``sigma_angle``, are left out. With ``sources``, the neighbours are drawn from those points
    only: a random fraction f of the cloud as sources spans about the support of k / f neighbours at the
    cost of k.

    Parameters
    ----------
    points : (n, 3) float, finite
    normals : (n, 3) float unit normals of ``points`` (sign ignored)
    k : neighbours per point, 2 <= k <= n
    sigma_angle : range-kernel scale in radians, > 0
    mode : one of :data:`FILTER_MODES`
    query : (m,) int indices of the points to filter; all points when None
    sources : (s,) int indices of the points whose normals are averaged, k <= s; all points when None. A
        centre that is not among them votes for itself with weight 1, as one that is does as its own
        nearest neighbour (``"average"`` mode; ``"pca"`` fits the sources' positions alone)
    tree : a KD-tree already built on ``points`` (all of them, or the sources when ``sources`` is given)

    Returns
    -------
    (m, 3) float64 unit normals, each sign-aligned with its input normal
    """
    pts = as_points(points, name="filter_normals: points", min_points=2)
    nrm = as_normals(normals, len(pts), name="filter_normals: normals")
    src = None if sources is None else np.unique(as_indices(sources, len(pts)))
    n_src = len(pts) if src is None else len(src)
    if not isinstance(k, (int, np.integer)) or not 2 <= k <= n_src:
        raise ValueError(f"filter_normals: expected an integer k with 2 <= k <= {n_src} (the sources), got {k!r}")
    if not (isinstance(sigma_angle, (int, float)) and np.isfinite(sigma_angle) and sigma_angle > 0):
        raise ValueError(f"filter_normals: expected sigma_angle > 0 (radians), got {sigma_angle!r}")
    if mode not in FILTER_MODES:
        raise ValueError(f"filter_normals: expected mode in {FILTER_MODES}, got {mode!r}")
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    centres_all = np.arange(len(pts)) if query is None else as_indices(query, len(pts))
    src_pts = pts if src is None else pts[src]
    tree = cKDTree(src_pts) if tree is None else tree
    out = np.empty((len(centres_all), 3))
    for start in range(0, len(centres_all), batch_size):
        centres = centres_all[start:start + batch_size]
        nn = knn_points(src_pts, pts[centres], int(k), tree=tree)
        nb_idx = nn.idx if src is None else src[nn.idx]
        own, nb = nrm[centres], nrm[nb_idx]
        dots = np.einsum("mkd,md->mk", nb, own)
        w = filter_weights(dots, nn.dists, float(sigma_angle))
        if mode == "average":
            new = np.einsum("mk,mkd->md", np.where(dots < 0, -w, w), nb)
            if src is not None:  # the centre's own vote, unless it came as its own nearest source
                new += np.where((nb_idx[:, :1] == centres[:, None]), 0.0, 1.0) * own
        else:
            local = pts[nb_idx]
            mean = np.einsum("mk,mkd->md", w, local) / w.sum(axis=1, keepdims=True)
            centred = local - mean[:, None, :]
            cov = np.einsum("mk,mki,mkj->mij", w, centred, centred)
            new = np.linalg.eigh(cov)[1][:, :, 0]
        # "average": the centre votes for itself with weight 1 and every vote is sign-aligned with it, so the
        # sum is never zero; "pca": eigenvectors are unit vectors already.
        new /= np.linalg.norm(new, axis=1, keepdims=True)
        flip = np.einsum("md,md->m", new, own) < 0
        new[flip] *= -1
        out[start:start + len(centres)] = new
    return out
