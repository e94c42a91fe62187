"""Per-point facts derived from ground-truth normals, for choosing and labelling training patches."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from adafit.geometry.knn import knn_points
from adafit.geometry.validate import as_normals, as_points


def nearest_reference_normals(points, reference, reference_normals, *, tree: cKDTree | None = None,
                              workers: int = 1) -> np.ndarray:
    """The normal of the nearest reference point of each point.

    With ``reference`` the clean samples of a surface and ``points`` a noisy copy, this is the
    label CMG-Net (Wu et al. 2024) calls the Chamfer normal: the normal of the surface where the
    noisy point now lies, instead of that of the sample it was moved from, which at high noise
    may belong to another part of the surface.

    Parameters
    ----------
    points : (n, 3) float
    reference : (m, 3) float
    reference_normals : (m, 3) float unit normals of ``reference``
    tree : a KD-tree already built on ``reference``

    Returns
    -------
    normals : (n, 3) float64
    """
    pts = as_points(points, name="nearest_reference_normals: points")
    ref = as_points(reference, name="nearest_reference_normals: reference")
    ref_n = as_normals(reference_normals, len(ref), name="nearest_reference_normals: reference normals")
    nn = knn_points(ref, pts, 1, tree=tree, workers=workers)
    return ref_n[nn.idx[:, 0]]


def normal_variation(points, normals, *, k: int = 32, tree: cKDTree | None = None, workers: int = 1) -> np.ndarray:
    """How much the normals vary around each point: the mean of sin² of the angle between its
    normal and those of its ``k`` nearest points (itself included), unoriented.

    0 on a plane; large near sharp edges, on thin parts and where a patch mixes surfaces.

    Parameters
    ----------
    points : (n, 3) float
    normals : (n, 3) float unit normals
    k : neighbours, 1 <= k <= n
    tree : a KD-tree already built on ``points``

    Returns
    -------
    variation : (n,) float64 in [0, 1]
    """
    pts = as_points(points, name="normal_variation: points")
    nrm = as_normals(normals, len(pts), name="normal_variation: normals")
    idx = knn_points(pts, pts, k, tree=tree, workers=workers).idx
    cos = np.einsum("nd,nkd->nk", nrm, nrm[idx])
    return np.clip(1.0 - cos**2, 0.0, 1.0).mean(1)
