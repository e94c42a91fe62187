"""How well a mesh is supported by the points it was made from, with no ground truth: point spacing,
trimming of unsupported surface, the invented area and the data coverage.

The spacing of a cloud is the median distance of a point to its 8th nearest neighbour. A mesh's
**invented area** is the share of its area farther than 5 spacings from every point (surface where
no data is); the **data coverage** is the share of points within 3 spacings of the mesh.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from adafit.geometry.knn import query_tree
from adafit.geometry.surface_distance import point_to_mesh, sample_mesh

#: Neighbour whose distance defines the spacing (the 8th, not counting the point itself).
SPACING_NEIGHBOUR = 8
#: Mesh area farther than this many spacings from every point counts as invented.
INVENTED_SPACINGS = 5.0
#: Points within this many spacings of the mesh count as covered.
COVERAGE_SPACINGS = 3.0
#: The reconstruction keeps mesh vertices within this many spacings of the data (:func:`trim_unsupported`):
#: what Poisson closes over holes and open boundaries goes (``results/real_scans.md``).
SUPPORT_TRIM_SPACINGS = 3.0
#: Surface samples of :func:`mesh_support`.
SUPPORT_SAMPLES = 200_000


def neighbour_distances(points: np.ndarray, *, tree: cKDTree | None = None, k: int = SPACING_NEIGHBOUR,
                        query: np.ndarray | None = None) -> np.ndarray:
    """Distance of each point (or of the ``query`` rows) to its ``k``-th nearest other point: (m,)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) <= k:
        raise ValueError(f"spacing: expected more than {k} points, got {len(pts)}")
    tree = cKDTree(pts) if tree is None else tree
    q = pts if query is None else pts[query]
    d, _ = query_tree(tree, q, k=k + 1)
    return d[:, -1]


def point_spacing(points: np.ndarray, *, samples: int = 20000, seed: int = 0, tree: cKDTree | None = None) -> float:
    """The cloud's spacing: median distance to the 8th nearest neighbour, over ``samples`` random points.

    points : (n, 3) float, n > 8. Raises ``ValueError`` when the spacing is zero (duplicate points).
    """
    pts = np.asarray(points, dtype=np.float64)
    rng = np.random.default_rng(seed)
    sel = rng.choice(len(pts), min(samples, len(pts)), replace=False) if len(pts) > samples else None
    s = float(np.median(neighbour_distances(pts, tree=tree, query=sel)))
    if not s > 0:
        raise ValueError("spacing: expected distinct points, got a median 8th-neighbour distance of 0 "
                         "(clean the cloud first with adafit.clean_cloud)")
    return s


class SupportTrim(NamedTuple):
    """Result of :func:`trim_unsupported`: the kept mesh and what was removed.

    vertices : (v', 3); faces : (f', 3); kept_vertices : (v,) bool mask over the input vertices;
    removed_area_share : share of the input mesh's area removed
    """

    vertices: np.ndarray
    faces: np.ndarray
    kept_vertices: np.ndarray
    removed_area_share: float


def trim_unsupported(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, *, factor: float,
                     cap: float = INVENTED_SPACINGS, spacing: float | None = None,
                     tree: cKDTree | None = None) -> SupportTrim:
    """Remove the mesh vertices (and their faces) farther from the data than ``factor`` spacings.

    vertices : (v, 3), faces : (f, 3) int, points : (n, 3) the cloud the mesh was made from.
    A vertex is kept when its distance to the nearest point p is at most ``factor`` times the larger of
    the cloud's spacing and p's own 8th-neighbour distance (so sparse regions keep their surface), and
    never more than ``cap`` spacings (what the invented area counts as made up). ``factor`` <= 0 keeps
    everything.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if factor <= 0 or len(v) == 0:
        return SupportTrim(v, f, np.ones(len(v), dtype=bool), 0.0)
    pts = np.asarray(points, dtype=np.float64)
    tree = cKDTree(pts) if tree is None else tree
    spacing = point_spacing(pts, tree=tree) if spacing is None else spacing
    d, nearest = query_tree(tree, v, k=1)
    used_pts = np.unique(nearest)
    local_of = np.zeros(len(pts))
    local_of[used_pts] = neighbour_distances(pts, tree=tree, query=used_pts)
    keep = d <= np.minimum(factor * np.maximum(spacing, local_of[nearest]), max(cap, factor) * spacing)
    face_keep = keep[f].all(axis=1)
    area = _face_areas(v, f)
    total = float(area.sum())
    removed = float(area[~face_keep].sum()) / total if total > 0 else 0.0
    sv, sf, used = submesh(v, f, face_keep)
    return SupportTrim(sv, sf, used, removed)


def submesh(vertices: np.ndarray, faces: np.ndarray, face_keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The faces selected by (f,) bool ``face_keep`` and the vertices they use: vertices (v', 3), faces
    (f', 3) renumbered, and the (v,) bool mask of the kept vertices."""
    f = np.asarray(faces, dtype=np.int64)
    used = np.zeros(len(vertices), dtype=bool)
    used[f[face_keep].ravel()] = True
    remap = np.cumsum(used) - 1
    return np.asarray(vertices)[used], remap[f[face_keep]], used


def _face_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    tri = v[f]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


class Support(NamedTuple):
    """No-ground-truth figures of a mesh made from a cloud (:func:`mesh_support`).

    invented_area : share of the mesh area farther than 5 spacings from every point
    data_coverage : share of the points within 3 spacings of the mesh
    spacing : the cloud's spacing (its units)
    mesh_to_data : (v,) each mesh vertex's distance to the nearest point, in spacings (for pictures)
    """

    invented_area: float
    data_coverage: float
    spacing: float
    mesh_to_data: np.ndarray


def mesh_support(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, *, samples: int = SUPPORT_SAMPLES,
                 spacing: float | None = None, seed: int = 0) -> Support:
    """The invented area and the data coverage of a mesh (v, 3), (f, 3) made from (n, 3) points."""
    pts = np.asarray(points, dtype=np.float64)
    tree = cKDTree(pts)
    spacing = point_spacing(pts, tree=tree) if spacing is None else spacing
    if len(faces) == 0:
        return Support(0.0, 0.0, spacing, np.zeros(len(vertices)))
    s = sample_mesh(vertices, faces, samples, seed)
    far = query_tree(tree, s, k=1)[0] > INVENTED_SPACINGS * spacing
    covered = point_to_mesh(pts, vertices, faces) <= COVERAGE_SPACINGS * spacing
    per_vertex = query_tree(tree, np.asarray(vertices, dtype=np.float64), k=1)[0] / spacing
    return Support(float(far.mean()), float(covered.mean()), spacing, per_vertex)
