"""How noisy a cloud is, from the thickness of its local neighbourhoods (no ground truth needed)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from adafit.geometry.knn import query_tree
from adafit.geometry.validate import as_points


class NoiseEstimate(NamedTuple):
    """Result of :func:`estimate_noise` (medians over the sampled points).

    thickness : RMS distance of a point's k neighbours to their best-fit plane (units of the cloud)
    radius : distance to the k-th neighbour (units of the cloud)
    relative : median of thickness / radius per point: near 0 on a clean smooth surface, about
        0.2 when the noise is larger than the sampling spacing; scale-free
    diagonal : the cloud's bounding-box diagonal
    """

    thickness: float
    radius: float
    relative: float
    diagonal: float

    @property
    def thickness_per_diagonal(self) -> float:
        """``thickness`` as a fraction of the bounding-box diagonal (scale-free)."""
        return self.thickness / self.diagonal


def estimate_noise(points: np.ndarray, *, k: int = 16, samples: int = 5000, seed: int = 0,
                   tree: cKDTree | None = None) -> NoiseEstimate:
    """The relative thickness of the cloud's k-neighbourhoods, at ``samples`` random points.

    points : (n, 3) float, n >= k. A clean sample of a surface with curvature radius R gives
    a relative thickness of order radius / R (tiny when sampling is dense); noise of standard
    deviation sigma normal to the surface gives about sigma / radius once sigma dominates.
    tree : a KD-tree already built on ``points``
    """
    pts = as_points(points, name="estimate_noise: points", min_points=k)
    rng = np.random.default_rng(seed)
    sel = rng.choice(len(pts), min(samples, len(pts)), replace=False)
    dists, idx = query_tree(cKDTree(pts) if tree is None else tree, pts[sel], k=k)
    nb = pts[idx]  # (m, k, 3)
    nb = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", nb, nb) / k
    lam_min = np.clip(np.linalg.eigvalsh(cov)[:, 0], 0.0, None)
    thickness = np.sqrt(lam_min)
    radius = dists[:, -1]
    ok = radius > 0
    if not ok.any():
        raise ValueError("estimate_noise: expected distinct points, got neighbourhoods of zero radius")
    rel = thickness[ok] / radius[ok]
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    return NoiseEstimate(float(np.median(thickness)), float(np.median(radius)), float(np.median(rel)), diag)
