"""Normal-based point position update of Lu et al. 2020 ("Low rank matrix approximation for 3D
geometry filtering", TVCG), and the guards that keep it to noise.

With normals fixed, each of T iterations moves every point by

    p_i <- p_i + 1 / (3 |N_i|) * sum_{j in N_i} (n_j n_j^T + n_i n_i^T) (p_j - p_i)

over its K nearest neighbours N_i (itself included, contributing nothing): :func:`normal_guided_update`.

On survey data a plain update flattens what is not noise: a car a few spacings wide is pulled toward the ground
around it, a crown toward a plane through its returns, a roof's eave toward the ground. :func:`surface_test` and
:func:`guarded_update` move a point only

- against the points of its own group (a class: ground against ground, never against the crown above it);
- where its neighbourhood is a resolved surface: a plane explains it to within a few times the noise level its
  group's flattest neighbourhoods show, and it is no line;
- along its range direction where the sensor is known (vertical for airborne data, the ray to the scanner);
- never farther than a few times its neighbourhood's own noise estimate.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from adafit.geometry.knn import query_tree

#: Neighbours of the update, the point itself included (Lu et al. use 15; 20 was better with AdaFit normals on the
#: train meshes at medium noise, ``research/reports/pipeline_tuning_rounds_adafit.md``).
UPDATE_K = 20
#: Iterations of the update per call (Lu et al.'s default).
UPDATE_ITERATIONS = 15


def normal_guided_update(points: np.ndarray, normals: np.ndarray, *, k: int = UPDATE_K, iterations: int = UPDATE_ITERATIONS,
                         neighbours: np.ndarray | None = None) -> np.ndarray:
    """T iterations of the update above.

    points : (n, 3); normals : (n, 3) unit (sign does not matter); k : neighbours including the
    point; iterations : T; neighbours : (n, k) indices to use instead of a kNN search.
    Returns the moved (n, 3) points.
    """
    p = np.array(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if p.shape != n.shape or p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"normal_guided_update: expected points and normals of equal shape (N, 3), got {p.shape} and {n.shape}")
    if not 1 <= k <= len(p):
        raise ValueError(f"normal_guided_update: expected 1 <= k <= {len(p)}, got {k}")
    idx = query_tree(cKDTree(p), p, k=k)[1] if neighbours is None else neighbours
    if idx.ndim == 1:
        idx = idx[:, None]
    nj = n[idx]  # (n, k, 3)
    for _ in range(iterations):
        d = p[idx] - p[:, None, :]  # (n, k, 3)
        move = (nj * (nj * d).sum(-1, keepdims=True)).sum(1) + n * (n[:, None, :] * d).sum(-1).sum(1, keepdims=True)
        p = p + move / (3.0 * idx.shape[1])
    return p


#: A point moves where a plane explains its neighbourhood to within this many times its class's noise level: wide
#: enough for the spread of a 20-point estimate of pure noise (a noisy plane: over 97% of it moves, tested).
MAX_NOISE_RATIO = 2.0
#: A class's noise level: this quantile of its neighbourhoods' plane residuals.
NOISE_QUANTILE = 0.1
#: No point moves farther than this many times its neighbourhood's noise estimate.
MAX_MOVE = 3.0
#: The noise estimate of the bound also looks at this many times k neighbours: over 20 points a plane residual reads
#: the benchmark's medium noise low, over 80 it reads it (train and val meshes:
#: ``research/reports/denoise_noise_scale.md``).
NOISE_SCALE = 4
#: A neighbourhood narrower than this (its middle over its largest extent) is a line, not a surface.
MIN_SPREAD = 0.3
#: Why a point is not moved (:attr:`SurfaceTest.held`): 0 moved; the others as :data:`HELD_REASONS` names them.
MOVED, HELD_CLASS, HELD_FEW, HELD_NOT_SURFACE, HELD_GRAZING = 0, 1, 2, 3, 4
HELD_REASONS = {HELD_CLASS: "class not denoised", HELD_FEW: "too few points of its class",
                HELD_NOT_SURFACE: "not a resolved surface", HELD_GRAZING: "surface seen edge-on by the sensor"}
#: The noise histogram's bins: geometric, 1% wide, from 1e-9 to 1e6 units of the cloud (any survey's units fit).
NOISE_BIN_EDGES = np.geomspace(1e-9, 1e6, round(np.log(1e15) / np.log(1.01)) + 1)
#: Along a range direction, only neighbours whose normals lie within this many degrees of the point's count.
RANGE_NORMAL_ANGLE = 10.0
#: Below this |cos| between a point's normal and its range direction a move along the range is not attempted.
MIN_RANGE_COSINE = 0.5


def group_neighbours(points: np.ndarray, groups: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` nearest neighbours of every point among the points of its own group, itself included.

    points : (n, 3); groups : (n,) int labels, negative for points in no group (their row is themselves only).
    Returns (n, k) indices into ``points``; a group of m < k points pads each row with the point itself (which adds
    nothing to the update).
    """
    p = np.asarray(points, dtype=np.float64)
    g = np.asarray(groups)
    if p.ndim != 2 or p.shape[1] != 3 or g.shape != (len(p),):
        raise ValueError(f"group_neighbours: expected points (n, 3) and groups (n,), got {p.shape} and {g.shape}")
    if k < 1:
        raise ValueError(f"group_neighbours: expected k >= 1, got {k}")
    out = np.repeat(np.arange(len(p))[:, None], k, axis=1)
    for label in np.unique(g[g >= 0]):
        rows = np.flatnonzero(g == label)
        kk = min(k, len(rows))
        idx = query_tree(cKDTree(p[rows]), p[rows], k=kk)[1]
        out[rows, :kk] = rows[np.asarray(idx).reshape(len(rows), kk)]
    return out


class NeighbourhoodShape(NamedTuple):
    """noise : (n,) RMS distance of each neighbourhood to its least-squares plane (the square root of its covariance's
    smallest eigenvalue), in the cloud's units: pure noise of deviation s on a smooth, densely sampled surface gives
    about s, structure a plane cannot follow (a step, a crown, an edge) more. spread : (n,) the square root of the
    middle over the largest eigenvalue: about 1 on a patch of surface, near 0 along a line (a wire, a pole, a kerb's
    edge), which any plane through it explains. normal : (n, 3) that plane's unit normal (sign arbitrary)."""

    noise: np.ndarray
    spread: np.ndarray
    normal: np.ndarray


def neighbourhood_shape(points: np.ndarray, neighbours: np.ndarray) -> NeighbourhoodShape:
    """:class:`NeighbourhoodShape` of each neighbourhood: points (n, 3), neighbours (n, k)."""
    nb = np.asarray(points, dtype=np.float64)[neighbours]
    nb = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", nb, nb) / neighbours.shape[1]
    lam, vec = np.linalg.eigh(cov)
    lam = np.clip(lam, 0.0, None)
    return NeighbourhoodShape(np.sqrt(lam[:, 0]), np.sqrt(lam[:, 1] / np.where(lam[:, 2] > 0, lam[:, 2], 1.0)),
                              vec[:, :, 0])


def noise_histogram(noise: np.ndarray) -> np.ndarray:
    """Counts of ``noise`` (m,) in :data:`NOISE_BIN_EDGES`' bins (values outside fall in the end bins): tiles' counts
    add up to the whole cloud's, so a level taken from them is the same in tiles as untiled."""
    v = np.clip(np.asarray(noise, dtype=np.float64), NOISE_BIN_EDGES[0], NOISE_BIN_EDGES[-1] * 0.999999)
    return np.bincount(np.searchsorted(NOISE_BIN_EDGES, v, side="right") - 1, minlength=len(NOISE_BIN_EDGES) - 1)


def noise_level(histogram: np.ndarray, quantile: float) -> float:
    """The ``quantile`` of a :func:`noise_histogram` (the geometric centre of its bin), or 0 for an empty one."""
    h = np.asarray(histogram)
    if not 0 < quantile < 1:
        raise ValueError(f"noise_level: expected 0 < quantile < 1, got {quantile}")
    total = int(h.sum())
    if total == 0:
        return 0.0
    i = int(np.searchsorted(np.cumsum(h), quantile * total))
    return float(np.sqrt(NOISE_BIN_EDGES[i] * NOISE_BIN_EDGES[i + 1]))


class SurfaceTest(NamedTuple):
    """Where a point may move, and how far (:func:`surface_test`).

    neighbours : (n, k) indices, each point's own group only
    noise : (n,) the neighbourhood's noise estimate, cloud units: the larger of the plane residuals
        (:class:`NeighbourhoodShape`) of its k and its ``NOISE_SCALE * k`` nearest of its group
    level : (n,) the noise level of the point's group (0 for a point in none)
    held : (n,) int8, :data:`MOVED` or the reason it stays (:data:`HELD_REASONS`)
    limit : (n,) the farthest the point may move (``max_move`` x ``noise``; 0 where held)
    plane : (n, 3) the unit normal of the plane fitted to the neighbourhood
    """

    neighbours: np.ndarray
    noise: np.ndarray
    level: np.ndarray
    held: np.ndarray
    limit: np.ndarray
    plane: np.ndarray


def surface_test(points: np.ndarray, groups: np.ndarray, *, k: int, levels: dict | None = None,
                 max_noise_ratio: float, quantile: float, max_move: float, min_points: int | None = None,
                 normals: np.ndarray | None = None, directions: np.ndarray | None = None) -> SurfaceTest:
    """Which points lie on a resolved surface, and how far each may move.

    A point's neighbourhood (its ``k`` nearest of its own group) is a resolved surface when a plane explains it (the
    plane residual of :class:`NeighbourhoodShape`) to
    within ``max_noise_ratio`` times its group's noise level: the ``quantile`` of the noise estimates over the group
    (``levels``: {group: level} given instead, e.g. from a whole survey's tiles). Sensor noise is what the flattest
    neighbourhoods of a class show; a crown's inside, an object a few spacings wide (its neighbours reach the ground)
    or an edge leave a plane residual far above it, and stay where they are; so do points along a line (a wire: spread
    under :data:`MIN_SPREAD`), which every plane through it explains.

    points : (n, 3); groups : (n,) int labels (negative: held by class); directions : (n, 3) unit range directions: a
    point whose normal (``normals``, default the fitted plane's) is within 60 degrees of perpendicular to its range is
    held (a move along the range cannot correct it). A group of fewer than ``min_points`` (default ``k``) points, or with ``levels``
    one they do not name, is held.
    """
    if not (max_noise_ratio > 0 and max_move > 0):
        raise ValueError(f"surface_test: expected max_noise_ratio > 0 and max_move > 0, got {max_noise_ratio}, {max_move}")
    g = np.asarray(groups)
    nbr = group_neighbours(points, g, k)
    residual, spread, plane = neighbourhood_shape(points, nbr)
    # the bound's estimate: a plane residual reads low where the noise is not much smaller than the neighbourhood, so
    # the larger of the residuals over k and over NOISE_SCALE * k neighbours (the test itself stays at k)
    wide = neighbourhood_shape(points, group_neighbours(points, g, NOISE_SCALE * k)).noise
    noise = np.maximum(residual, wide)
    level = np.zeros(len(g))
    held = np.where(g < 0, HELD_CLASS, MOVED).astype(np.int8)
    for label in np.unique(g[g >= 0]):
        rows = g == label
        few = label not in levels if levels is not None else rows.sum() < (k if min_points is None else min_points)
        if few:
            held[rows] = HELD_FEW
            continue
        lv = levels[int(label)] if levels is not None else noise_level(noise_histogram(residual[rows]), quantile)
        level[rows] = lv
        held[rows & ((residual > max_noise_ratio * lv) | (spread < MIN_SPREAD))] = HELD_NOT_SURFACE
    if directions is not None:
        cos = np.abs(((plane if normals is None else np.asarray(normals)) * np.asarray(directions)).sum(1))
        held[(held == MOVED) & (cos < MIN_RANGE_COSINE)] = HELD_GRAZING
    limit = np.where(held == MOVED, max_move * noise, 0.0)
    return SurfaceTest(nbr, noise, level, held, limit, plane)


def guarded_update(points: np.ndarray, normals: np.ndarray, neighbours: np.ndarray, limit: np.ndarray, *,
                   iterations: int = UPDATE_ITERATIONS, directions: np.ndarray | None = None,
                   range_angle: float = RANGE_NORMAL_ANGLE, start: np.ndarray | None = None) -> np.ndarray:
    """The update of Lu et al. over given neighbourhoods, each point kept within ``limit`` of ``start``.

    points : (n, 3); normals : (n, 3) unit; neighbours : (n, k); limit : (n,) the farthest each point may end from
    ``start`` (default ``points``; 0 holds it); directions : (n, 3) unit range directions or None. With directions a
    point moves only along its range, by the step that corrects there the offset the update gives it along its
    normal ((n . m) / (n . r) r for the update's move m), and only neighbours whose normals lie within ``range_angle``
    degrees of its own count (the mean over them): near a crease the other side's planes pull a free point along its
    surface toward the crease (Lu et al.'s feature sharpening), but a point held to its range would be lifted off
    it instead. Each iteration's result is projected back into the ball (or segment) of radius ``limit``. Returns
    the moved (n, 3) points.
    """
    p = np.array(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    lim = np.asarray(limit, dtype=np.float64)
    if p.shape != n.shape or p.ndim != 2 or p.shape[1] != 3 or lim.shape != (len(p),) or neighbours.shape[0] != len(p):
        raise ValueError(f"guarded_update: expected points, normals (n, 3), neighbours (n, k) and limit (n,), got "
                         f"{p.shape}, {n.shape}, {neighbours.shape} and {lim.shape}")
    p0 = p.copy() if start is None else np.asarray(start, dtype=np.float64)
    live = lim > 0
    idx = neighbours[live]
    nj = n[idx]
    ni = n[live]
    w = np.ones(idx.shape)
    if directions is not None:
        r = np.asarray(directions, dtype=np.float64)[live]
        nr = (ni * r).sum(1)
        nr = np.where(np.abs(nr) < 1e-12, np.inf, nr)
        w = (np.abs((nj * ni[:, None, :]).sum(-1)) >= np.cos(np.radians(range_angle))).astype(np.float64)
    wsum = 3.0 * np.maximum(w.sum(1, keepdims=True), 1.0)
    for _ in range(iterations):
        q = p[live]
        d = (p[idx] - q[:, None, :]) * w[..., None]
        move = ((nj * (nj * d).sum(-1, keepdims=True)).sum(1) + ni * (ni[:, None, :] * d).sum(-1).sum(1, keepdims=True)) / wsum
        if directions is not None:
            move = ((ni * move).sum(1) / nr)[:, None] * r
        q = q + move
        off = q - p0[live]
        dist = np.linalg.norm(off, axis=1)
        over = dist > lim[live]
        q[over] = p0[live][over] + off[over] * (lim[live][over] / dist[over])[:, None]
        p[live] = q
    return p


def cgal_jet_smooth(points: np.ndarray, *, k: int = 30) -> np.ndarray:
    """CGAL's ``jet_smooth_point_set`` (project each point onto its local 2-jet): (n, 3) -> (n, 3)."""
    from adafit.baselines import cgal_available, cgal_point_set, cgal_vectors

    if not cgal_available():
        raise ValueError("cgal jet smoothing: the optional 'cgal' package is not installed (pip install cgal)")
    from CGAL import CGAL_Point_set_processing_3 as psp

    ps = cgal_point_set(points)
    psp.jet_smooth_point_set(ps, k)
    return cgal_vectors(ps.points())


def cgal_bilateral_smooth(points: np.ndarray, normals: np.ndarray, *, k: int = 15, iterations: int = 3,
                          sharpness_angle: float = 25.0) -> np.ndarray:
    """CGAL's ``bilateral_smooth_point_set`` (Huang et al. 2013), ``iterations`` passes: (n, 3) -> (n, 3)."""
    from adafit.baselines import cgal_available, cgal_vectors

    if not cgal_available():
        raise ValueError("cgal bilateral smoothing: the optional 'cgal' package is not installed (pip install cgal)")
    from CGAL import CGAL_Point_set_processing_3 as psp
    from CGAL.CGAL_Kernel import Point_3, Vector_3
    from CGAL.CGAL_Point_set_3 import Point_set_3

    ps = Point_set_3()
    ps.add_normal_map()
    for p, n in zip(np.asarray(points, dtype=float), np.asarray(normals, dtype=float)):
        ps.insert(Point_3(*p), Vector_3(*n))
    for _ in range(iterations):
        psp.bilateral_smooth_point_set(ps, k, sharpness_angle=sharpness_angle)
    return cgal_vectors(ps.points())
