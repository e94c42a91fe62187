"""Spatially coherent orders of a cloud's points (Morton / Z-order curve)."""

from __future__ import annotations

import numpy as np

from adafit.geometry.validate import as_points

#: Bits per axis of :func:`morton_codes` (3 x 21 = 63 bits of a uint64).
MORTON_BITS = 21


def morton_codes(points, *, bits: int = 10) -> np.ndarray:
    """Z-order codes of the points' cells in a ``2**bits`` grid over their bounding cube.

    Parameters
    ----------
    points : (n, 3) float
    bits : bits per axis, 1 <= bits <= 21

    Returns
    -------
    codes : (n,) uint64, the x, y, z bits of the cell index interleaved (x lowest)
    """
    if not isinstance(bits, (int, np.integer)) or not 1 <= bits <= MORTON_BITS:
        raise ValueError(f"morton_codes: expected 1 <= bits <= {MORTON_BITS}, got {bits!r}")
    pts = as_points(points)
    lo = pts.min(axis=0)
    extent = float(np.ptp(pts, axis=0).max())
    scale = (2**bits - 1) / extent if extent > 0 else 0.0
    cells = np.clip(np.floor((pts - lo) * scale), 0, 2**bits - 1).astype(np.uint64)
    codes = np.zeros(len(pts), dtype=np.uint64)
    for b in range(bits):
        for axis in range(3):
            codes |= ((cells[:, axis] >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + axis)
    return codes


def spatial_order(points, *, bits: int = 10) -> np.ndarray:
    """A permutation (n,) int64 of the points along the Z-order curve: points close in it are close in space.

    Searching neighbours in this order keeps the KD-tree's nodes and the gathered points in the CPU's
    caches; any order gives the same per-point results.
    """
    return np.argsort(morton_codes(points, bits=bits), kind="stable").astype(np.int64)
