"""Random training patches from the benchmark's training clouds."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree

from adafit.auto_k import auto_k
from adafit.constants import TRAIN_SUPPORTS
from adafit.data.shape import Shape
from adafit.geometry.knn import random_sources
from adafit.geometry.labels import normal_variation
from adafit.geometry.patches import extract_patches


class PatchBatch(NamedTuple):
    """A batch of training patches.

    patches : (B, K, 3) float32, centred on the query, divided by the patch radius, nearest first
    normals : (B, 3) GT normal of each query
    neighbour_normals : (B, K, 3) GT normals of the patch points
    cloud : (B,) int index of the source cloud
    """

    patches: torch.Tensor
    normals: torch.Tensor
    neighbour_normals: torch.Tensor
    cloud: np.ndarray


class PatchSampler:
    """Draws kNN patches of ``k`` points from a list of shapes with GT normals.

    Each shape's ``test_idx`` is held out: training centres never come from it, validation
    patches (:meth:`validation`) only from it. With ``hard_fraction`` > 0 that share of the
    centres is drawn with probability proportional to the GT normals' variation over the centre's
    ``hard_k`` nearest points (:func:`~adafit.geometry.labels.normal_variation`): near sharp
    features, thin parts and, on noisy clouds, where surfaces mix.

    With ``support="auto"`` every cloud's patches span the support AdaFit's ``k="auto"`` gives that
    cloud at inference (:func:`~adafit.auto_k.auto_k`): where it is wider than ``k``, the neighbours
    other than the centre are drawn from a random share ``k / support`` of the cloud
    (:func:`~adafit.geometry.patches.extract_patches` with ``sources``), drawn anew by
    :meth:`draw_sources`, as inference does.
    """

    def __init__(self, shapes: list[Shape], k: int, *, seed: int = 0, hard_fraction: float = 0.0, hard_k: int = 32,
                 support: str = "patch"):
        if not shapes:
            raise ValueError("PatchSampler: expected at least one training shape, got none")
        for s in shapes:
            if s.normals is None:
                raise ValueError(f"PatchSampler: shape {s.name} has no GT normals")
            if len(s.points) < k:
                raise ValueError(f"PatchSampler: shape {s.name} has {len(s.points)} points, fewer than k={k}")
        if not 0.0 <= hard_fraction <= 1.0:
            raise ValueError(f"PatchSampler: expected 0 <= hard_fraction <= 1, got {hard_fraction}")
        if support not in TRAIN_SUPPORTS:
            raise ValueError(f"PatchSampler: expected support in {TRAIN_SUPPORTS}, got {support!r}")
        self.shapes = shapes
        self.k = k
        self.hard_fraction = hard_fraction
        self.trees = [cKDTree(s.points) for s in shapes]
        self.train_idx = []
        for s in shapes:
            allowed = np.ones(len(s.points), dtype=bool)
            if s.test_idx is not None:
                allowed[s.test_idx] = False
            self.train_idx.append(np.flatnonzero(allowed))
        self.hard_cdf = []
        if hard_fraction > 0:
            for s, tree, idx in zip(shapes, self.trees, self.train_idx):
                v = normal_variation(s.points, s.normals, k=hard_k, tree=tree)[idx]
                cdf = np.cumsum(v)
                if cdf[-1] <= 0:  # a plane: nothing is harder than the rest
                    cdf = np.arange(1, len(idx) + 1, dtype=np.float64)
                self.hard_cdf.append(cdf / cdf[-1])
        self.supports = [auto_k(s.points, "adafit", tree=t) if support == "auto" else k
                         for s, t in zip(shapes, self.trees)]
        self.sources: dict[int, tuple[np.ndarray, cKDTree]] = {}
        self.draw_sources(seed)
        self.rng = np.random.default_rng(seed)

    def draw_sources(self, seed: int | list[int]) -> None:
        """New random sources for every cloud whose support is wider than the patch, from ``seed`` (an int
        or a list of ints, as :func:`numpy.random.default_rng` takes them) and the cloud's index."""
        self.sources = {}
        for c, (s, support) in enumerate(zip(self.shapes, self.supports)):
            if support > self.k:
                src = random_sources(len(s.points), self.k / support, seed=[*np.atleast_1d(seed).tolist(), c])
                self.sources[c] = (src, cKDTree(s.points[src]))

    def _gather(self, cloud: np.ndarray, centre: np.ndarray) -> PatchBatch:
        b = len(cloud)
        pts = np.empty((b, self.k, 3), dtype=np.float32)
        nrm = np.empty((b, self.k, 3), dtype=np.float32)
        qn = np.empty((b, 3), dtype=np.float32)
        for c in np.unique(cloud):
            sel = np.flatnonzero(cloud == c)
            s = self.shapes[c]
            src, tree = self.sources.get(c, (None, self.trees[c]))
            p = extract_patches(s.points, centre[sel], self.k, tree=tree, sources=src, workers=1)
            pts[sel], idx = p.points.numpy(), p.idx
            nrm[sel] = s.normals[idx]
            qn[sel] = s.normals[centre[sel]]
        return PatchBatch(torch.from_numpy(pts), torch.from_numpy(qn), torch.from_numpy(nrm), cloud)

    def batch(self, size: int) -> PatchBatch:
        """``size`` random patches, clouds drawn uniformly, centres uniformly among training points
        (or, for a ``hard_fraction`` of them, by normal variation)."""
        cloud = self.rng.integers(len(self.shapes), size=size)
        centre = np.array([self.train_idx[c][self.rng.integers(len(self.train_idx[c]))] for c in cloud])
        if self.hard_fraction > 0:
            hard = self.rng.random(size) < self.hard_fraction
            u = self.rng.random(size)
            for i in np.flatnonzero(hard):
                c = cloud[i]
                j = min(int(np.searchsorted(self.hard_cdf[c], u[i], side="right")), len(self.train_idx[c]) - 1)
                centre[i] = self.train_idx[c][j]
        return self._gather(cloud, centre)

    def validation(self, per_cloud: int, *, seed: int = 12345) -> PatchBatch:
        """A fixed set of ``per_cloud`` held-out patches per cloud (from its ``test_idx``)."""
        rng = np.random.default_rng(seed)
        clouds, centres = [], []
        for c, s in enumerate(self.shapes):
            pool = s.test_idx if s.test_idx is not None else np.arange(len(s.points))
            pick = rng.choice(pool, size=min(per_cloud, len(pool)), replace=False)
            clouds.append(np.full(len(pick), c))
            centres.append(pick)
        return self._gather(np.concatenate(clouds), np.concatenate(centres))
