"""The least normal error any estimator can expect under the benchmark's noise, given the true surface.

The benchmark moves each area sample by independent uniform noise in a box of half-width ``h`` per
coordinate and keeps the sample's own face normal as the label. Seen from the noisy point ``p``,
every surface element inside the box ``|p - x|_inf <= h`` is an equally likely source (area-uniform
prior, flat likelihood), so the label is a draw from the normals of the surface inside that box.
The unit vector that minimises the expected squared sine to such a draw is the principal
eigenvector of the box's mean ``n n^T``, and the expected squared sine it leaves is
``1 - lambda_max``. No estimator, not even one given the exact surface, can expect less; one that
has only the noisy cloud can expect more. :func:`rms_angle_bound` turns these into the least RMS angle
error any estimator can expect, up to the spread of a mean over the scored points.

The surface inside a box is represented by area samples. The squared sines that gives err low on
average: ``lambda_max`` is convex, so the eigenvalue of a sampled mean is on average at least that of
the exact one, and a box that holds no sample is given 0. Only the spread of a box's estimate, small
at hundreds of samples, could lift the RMS figure above the exact one.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from adafit.geometry.validate import as_normals, as_points


class PosteriorNormals(NamedTuple):
    """Per query: the best unoriented normal under the label's posterior and what it leaves.

    normals : (m, 3) float64 unit vectors, the principal eigenvector of the box's mean n n^T
    expected_sin2 : (m,) float64, 1 - its eigenvalue: the least expected squared sine to the label
    counts : (m,) int, surface samples inside each box (the posterior's resolution)
    """

    normals: np.ndarray
    expected_sin2: np.ndarray
    counts: np.ndarray


def posterior_normals(queries, surface_points, surface_normals, half_width: float, *,
                      chunk: int = 512, workers: int = 1) -> PosteriorNormals:
    """The label posterior's best normal at each noisy query, from area samples of the true surface.

    Parameters
    ----------
    queries : (m, 3) float, noisy points
    surface_points : (s, 3) float, area-uniform samples of the true surface
    surface_normals : (s, 3) float, their normals (any sign)
    half_width : the noise box's half-width per coordinate, > 0
    chunk : queries per KD-tree call (bounds memory at high noise)

    Returns
    -------
    PosteriorNormals. A query whose box holds no sample (its point near the box's full reach from the
    surface, where little surface is left inside) gets its nearest sample's normal and an expected
    squared sine of 0, which keeps the floor a lower bound; ``counts`` is 0 there.
    """
    q = as_points(queries, name="posterior_normals: queries")
    s = as_points(surface_points, name="posterior_normals: surface points")
    sn = as_normals(surface_normals, len(s), name="posterior_normals: surface normals")
    if not (np.isfinite(half_width) and half_width > 0):
        raise ValueError(f"posterior_normals: expected a half-width > 0, got {half_width}")
    if chunk < 1:
        raise ValueError(f"posterior_normals: expected chunk >= 1, got {chunk}")
    tree = cKDTree(s)
    # The six distinct entries of n n^T for every sample: xx, yy, zz, xy, xz, yz.
    outer = np.stack([sn[:, 0] ** 2, sn[:, 1] ** 2, sn[:, 2] ** 2,
                      sn[:, 0] * sn[:, 1], sn[:, 0] * sn[:, 2], sn[:, 1] * sn[:, 2]], axis=1)
    normals = np.empty((len(q), 3))
    sin2 = np.empty(len(q))
    counts = np.empty(len(q), dtype=np.int64)
    for a in range(0, len(q), chunk):
        lists = tree.query_ball_point(q[a:a + chunk], r=half_width, p=np.inf, workers=workers, return_sorted=False)
        n = np.array([len(ix) for ix in lists], dtype=np.int64)
        empty = np.flatnonzero(n == 0)
        if len(empty):
            nearest = tree.query(q[a + empty], k=1)[1]
            lists = list(lists)
            for j, near in zip(empty, nearest):
                lists[j] = [int(near)]
        idx = np.concatenate([np.asarray(ix, dtype=np.int64) for ix in lists])
        sizes = np.maximum(n, 1)
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        m6 = np.add.reduceat(outer[idx], starts, axis=0) / sizes[:, None]
        mats = np.empty((len(n), 3, 3))
        mats[:, 0, 0], mats[:, 1, 1], mats[:, 2, 2] = m6[:, 0], m6[:, 1], m6[:, 2]
        mats[:, 0, 1] = mats[:, 1, 0] = m6[:, 3]
        mats[:, 0, 2] = mats[:, 2, 0] = m6[:, 4]
        mats[:, 1, 2] = mats[:, 2, 1] = m6[:, 5]
        evals, evecs = np.linalg.eigh(mats)
        normals[a:a + chunk] = evecs[:, :, 2]
        sin2[a:a + chunk] = np.where(n > 0, np.clip(1.0 - evals[:, 2], 0.0, 1.0), 0.0)
        counts[a:a + chunk] = n
    return PosteriorNormals(normals, sin2, counts)


def rms_angle_bound(expected_sin2: np.ndarray) -> float:
    """The least RMS angle error (degrees) in expectation, from each point's least expected squared sine.

    ``g(s) = arcsin(sqrt(s))^2`` turns a squared sine into a squared angle and is convex and increasing on
    [0, 1] (its power series in ``s`` has positive coefficients). For any estimate at a point,
    ``E[theta^2] = E[g(sin^2)] >= g(E[sin^2]) >= g(expected_sin2)``, so ``sqrt(mean g(expected_sin2))`` bounds
    the RMS angle from below, more tightly than ``sqrt(mean expected_sin2)``.

    expected_sin2 : (m,) float in [0, 1], as :func:`posterior_normals` returns it
    """
    e = np.asarray(expected_sin2, dtype=np.float64)
    if e.ndim != 1 or e.size == 0 or not np.isfinite(e).all() or (e < 0).any() or (e > 1).any():
        raise ValueError(f"rms_angle_bound: expected a non-empty (m,) array of squared sines in [0, 1], got shape "
                         f"{e.shape}")
    return float(np.degrees(np.sqrt(np.mean(np.arcsin(np.sqrt(e)) ** 2))))
