"""Surface distances between a reconstruction and the truth, in units of the GT bounding-box diagonal.

``mesh_distance``: exact point-to-triangle distances both ways between area samples of the two
meshes (Open3D's RaycastingScene). ``points_distance``: where the truth is only a reference
cloud, the reference points -> reconstruction distance is exact, the reconstruction ->
reference distance is to the surfel (a disc along the local tangent plane) of the nearest
reference point, so the sampling spacing does not count as error.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from adafit.geometry.knn import query_tree


class DistanceStats(NamedTuple):
    """Distances of one direction, divided by the GT diagonal."""

    rmse: float
    mean: float
    p95: float
    max: float

    @classmethod
    def of(cls, d: np.ndarray, diag: float) -> DistanceStats:
        d = np.asarray(d) / diag
        return cls(float(np.sqrt(np.mean(d**2))), float(d.mean()), float(np.quantile(d, 0.95)), float(d.max()))


class SurfaceDistance(NamedTuple):
    """gt_to_rec, rec_to_gt : per direction; rmse : symmetric RMSE over both; hausdorff : max of both;
    coverage : share of GT samples within ``coverage_tol`` (x diagonal) of the reconstruction; mode : how computed."""

    gt_to_rec: DistanceStats
    rec_to_gt: DistanceStats
    rmse: float
    hausdorff: float
    coverage: float
    mode: str


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator):
    """Area-uniform samples of a triangle mesh with their exact face normals.

    vertices : (v, 3); faces : (f, 3) int. Returns points (n, 3), normals (n, 3), face index (n,).
    """
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    ok = area2 > 0
    if not ok.any():
        raise ValueError("sample_surface: expected triangles with positive area, got none")
    p = np.where(ok, area2, 0) / area2[ok].sum()
    face = rng.choice(len(faces), size=n, p=p)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    nrm = cross[face] / area2[face, None]
    return pts, nrm, face


def sample_mesh(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` area-uniform points on a triangle mesh (v, 3), (f, 3) -> (n, 3)."""
    return sample_surface(np.asarray(vertices, dtype=np.float64), np.asarray(faces), n, np.random.default_rng(seed))[0]


def point_to_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact unsigned distance of each of (n, 3) points to a triangle mesh: (n,).

    Computed in a frame centred on the mesh (Open3D's scene works in float32), so coordinates far
    from the origin keep their precision.
    """
    import open3d as o3d

    v = np.asarray(vertices, dtype=np.float64)
    c = 0.5 * (v.min(0) + v.max(0)) if len(v) else np.zeros(3)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((v - c).astype(np.float32)), o3d.core.Tensor(np.asarray(faces, dtype=np.uint32)))
    q = (np.asarray(points, dtype=np.float64) - c).astype(np.float32)
    return scene.compute_distance(o3d.core.Tensor(q)).numpy().astype(np.float64)


def _combine(d_gt, d_rec, diag, coverage_tol, mode):
    both = np.concatenate([d_gt, d_rec]) / diag
    return SurfaceDistance(DistanceStats.of(d_gt, diag), DistanceStats.of(d_rec, diag), float(np.sqrt(np.mean(both**2))),
                           float(both.max()), float(np.mean(d_gt / diag <= coverage_tol)), mode)


def mesh_distance(rec_vertices, rec_faces, gt_vertices, gt_faces, *, n_samples: int = 200_000, coverage_tol: float = 0.005,
                  seed: int = 0) -> SurfaceDistance:
    """Distances between a reconstruction and a GT mesh, both ways, from ``n_samples`` samples each."""
    gt_v = np.asarray(gt_vertices, dtype=np.float64)
    diag = float(np.linalg.norm(gt_v.max(0) - gt_v.min(0)))
    gt_s = sample_mesh(gt_v, gt_faces, n_samples, seed)
    rec_s = sample_mesh(rec_vertices, rec_faces, n_samples, seed + 1)
    return _combine(point_to_mesh(gt_s, rec_vertices, rec_faces), point_to_mesh(rec_s, gt_v, gt_faces), diag, coverage_tol,
                    "mesh: exact point-to-triangle distances both ways")


def reference_surface_distance(queries: np.ndarray, reference: np.ndarray, *, normals: np.ndarray | None = None,
                               k: int = 16) -> np.ndarray:
    """Distance of (m, 3) queries to the surface that (r, 3) reference points sample: to the disc (surfel)
    of the nearest reference point, centred on it, perpendicular to its normal, with radius its 8th-neighbour
    distance. ``normals`` (r, 3): the reference's normals (GT where known), else PCA normals of its ``k``
    neighbours. Unlike the distance to the nearest point, this is not inflated by the sampling spacing
    between the reference points."""
    from adafit.geometry.frames import pca_frames
    from adafit.geometry.patches import extract_patches

    ref = np.asarray(reference, dtype=np.float64)
    tree = cKDTree(ref)
    d8 = query_tree(tree, ref, k=9)[0][:, -1]
    if normals is None:
        normals = np.empty_like(ref)
        for s in range(0, len(ref), 20000):
            idx = np.arange(s, min(s + 20000, len(ref)))
            normals[idx] = pca_frames(extract_patches(ref, idx, k, tree=tree).points, check=False).axes[..., 0].numpy()
    q = np.asarray(queries, dtype=np.float64)
    _, nearest = query_tree(tree, q)
    rel = q - ref[nearest]
    n = np.asarray(normals, dtype=np.float64)[nearest]
    along = np.abs((rel * n).sum(1))
    across = np.sqrt(np.maximum((rel**2).sum(1) - along**2, 0.0))
    return np.sqrt(along**2 + np.maximum(across - d8[nearest], 0.0) ** 2)


def points_distance(rec_vertices, rec_faces, reference: np.ndarray, *, n_samples: int = 200_000, coverage_tol: float = 0.005,
                    seed: int = 0, reference_normals: np.ndarray | None = None) -> SurfaceDistance:
    """Distances between a reconstruction and a reference cloud (the truth known only by samples):
    reference points -> mesh exact; mesh samples -> the surface the reference samples
    (:func:`reference_surface_distance`)."""
    ref = np.asarray(reference, dtype=np.float64)
    diag = float(np.linalg.norm(ref.max(0) - ref.min(0)))
    rec_s = sample_mesh(rec_vertices, rec_faces, n_samples, seed + 1)
    d_rec = reference_surface_distance(rec_s, ref, normals=reference_normals)
    return _combine(point_to_mesh(ref, rec_vertices, rec_faces), d_rec, diag, coverage_tol,
                    "points: reference points -> mesh exact; mesh samples -> surfels of the reference points")
