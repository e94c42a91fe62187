"""Sanity checks of the benchmark protocol against the authentic PCPNet armadillo100k files.

1. Noise model: distance of each noisy point to the tangent plane of its nearest clean point
   (GT normals), in units of the bounding-box diagonal, for the authentic
   ``armadillo100k_noise_white_1.00e-01.xyz`` and for the benchmark's own noise applied to the
   clean armadillo (plus Gaussian noise for contrast).
2. Metric: PCA and jet RMS angle errors on the clean armadillo100k test points.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from adafit.data.benchmark import uniform_noise
from adafit.data.io import read_xyz
from adafit.data.pcpnet import load_pcpnet, pcpnet_dir
from adafit.geometry.knn import query_tree
from adafit.normals import estimate_normals
from evaluation.metrics import angle_errors, rms


def plane_distance_stats(clean: np.ndarray, normals: np.ndarray, noisy: np.ndarray) -> dict:
    """Median, 90th and 99th percentile of |<noisy - nearest clean, its normal>| / diagonal."""
    diag = float(np.linalg.norm(clean.max(0) - clean.min(0)))
    _, nn = query_tree(cKDTree(clean), noisy)
    d = np.abs(((noisy - clean[nn]) * normals[nn]).sum(1)) / diag
    return {"median": float(np.median(d)), "p90": float(np.quantile(d, 0.9)), "p99": float(np.quantile(d, 0.99))}


def noise_model_check(seed: int = 0) -> dict:
    """Distance statistics of the authentic high-noise file and of synthetic noise models."""
    shape = load_pcpnet("armadillo100k")
    authentic = read_xyz(pcpnet_dir() / "armadillo100k_noise_white_1.00e-01.xyz")
    rng = np.random.default_rng(seed)
    diag = shape.diagonal
    rows = {"authentic armadillo100k_noise_white_1.00e-01": plane_distance_stats(shape.points, shape.normals, authentic)}
    rows["benchmark: uniform, range 10% of longest side"] = plane_distance_stats(
        shape.points, shape.normals, uniform_noise(shape.points, 0.1, rng))
    rows["Gaussian, sigma 1.2% of diagonal"] = plane_distance_stats(
        shape.points, shape.normals, shape.points + rng.normal(scale=0.012 * diag, size=shape.points.shape))
    return rows


def armadillo_normals(methods: list[tuple[str, int]]) -> dict:
    """RMS angle error on clean armadillo100k's 5,000 test points for each (method, k)."""
    shape = load_pcpnet("armadillo100k")
    out = {}
    for method, k in methods:
        n = estimate_normals(shape.points, method, k=k, query=shape.test_idx)
        out[f"{method} (k={k})"] = rms(angle_errors(n, shape.normals[shape.test_idx]))
    return out
