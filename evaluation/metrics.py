"""Normal-estimation metrics in the PCPNet convention.

The angle error is unoriented (a normal and its negation are equally right); a shape's score is
the RMS of its test points' errors; a table cell averages shapes' scores.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Thresholds (degrees) of the PGP curve.
PGP_THRESHOLDS = np.arange(0, 91, 1.0)


def angle_errors(pred: np.ndarray, gt: np.ndarray, *, oriented: bool = False) -> np.ndarray:
    """Angles in degrees between (m, 3) predicted and GT normals; unoriented unless ``oriented``.

    Both are normalised first; a zero vector raises ``ValueError``.
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 2 or pred.shape[1] != 3:
        raise ValueError(f"angle_errors: expected two (m, 3) arrays of equal shape, got {pred.shape} and {gt.shape}")
    np_, ng = np.linalg.norm(pred, axis=1), np.linalg.norm(gt, axis=1)
    if (np_ == 0).any() or (ng == 0).any() or not (np.isfinite(np_).all() and np.isfinite(ng).all()):
        raise ValueError("angle_errors: expected finite non-zero normals, got zero or non-finite rows")
    cos = (pred * gt).sum(axis=1) / (np_ * ng)
    if not oriented:
        cos = np.abs(cos)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def rms(errors: np.ndarray) -> float:
    """Root mean square of an error array."""
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        raise ValueError("rms: expected at least one error, got none")
    return float(np.sqrt(np.mean(e**2)))


class ErrorTail(NamedTuple):
    """How much of a mean squared error comes from the errors above a threshold.

    point_share : share of the errors above the threshold, in [0, 1]
    squared_share : their share of the summed squared error, in [0, 1]
    """

    point_share: float
    squared_share: float


def error_tail(errors: np.ndarray, threshold: float) -> ErrorTail:
    """The share of points and of the squared error (what RMS averages) above ``threshold``.

    errors : (n,) non-negative angle errors (degrees); threshold : in the same unit.
    """
    e = np.asarray(errors, dtype=np.float64).ravel()
    if e.size == 0:
        raise ValueError("error_tail: expected at least one error, got none")
    above = e > threshold
    total = float(np.sum(e**2))
    return ErrorTail(float(above.mean()), float(np.sum(e[above] ** 2)) / total if total > 0 else 0.0)


def pgp_curve(errors: np.ndarray, thresholds: np.ndarray = PGP_THRESHOLDS) -> np.ndarray:
    """Percentage of good points: share of errors at or below each threshold, (t,) in [0, 1]."""
    e = np.sort(np.asarray(errors, dtype=np.float64))
    return np.searchsorted(e, thresholds, side="right") / len(e)


def pgp_auc(curve: np.ndarray, thresholds: np.ndarray = PGP_THRESHOLDS) -> float:
    """Area under a PGP curve, normalised by the threshold range (1 = every error is 0°)."""
    return float(np.trapezoid(curve, thresholds) / (thresholds[-1] - thresholds[0]))
