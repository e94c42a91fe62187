"""The one record for a shape: a point cloud with what is known about it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from adafit.geometry.validate import as_indices, as_normals, as_points


@dataclass
class Shape:
    """A point cloud and its optional ground truth.

    Attributes
    ----------
    name : identifier, e.g. ``"cow"`` or ``"cow/high"``
    points : (n, 3) float64
    normals : (n, 3) float64 unit ground-truth normals, or None
    test_idx : (m,) int64 indices of the evaluation points, or None (then all points)
    mesh : the ground-truth surface (``trimesh.Trimesh``) in the same coordinates, or None
    curvatures : (n, 2) principal curvatures, or None
    meta : free-form provenance (source file, variant, noise width, ...)
    """

    name: str
    points: np.ndarray
    normals: np.ndarray | None = None
    test_idx: np.ndarray | None = None
    mesh: Any = None
    curvatures: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.points = as_points(self.points, name=f"{self.name}: points")
        n = len(self.points)
        if self.normals is not None:
            self.normals = as_normals(self.normals, n, name=f"{self.name}: normals")
        if self.test_idx is not None:
            self.test_idx = as_indices(self.test_idx, n, name=f"{self.name}: test indices")
        if self.curvatures is not None:
            c = np.asarray(self.curvatures, dtype=np.float64)
            if c.shape != (n, 2):
                raise ValueError(f"{self.name}: curvatures: expected shape {(n, 2)}, got {c.shape}")
            self.curvatures = c

    @property
    def query(self) -> np.ndarray:
        """Indices of the evaluation points (all points when no test indices are set)."""
        return np.arange(len(self.points)) if self.test_idx is None else self.test_idx

    @property
    def diagonal(self) -> float:
        """Length of the cloud's bounding-box diagonal."""
        return float(np.linalg.norm(self.points.max(0) - self.points.min(0)))
