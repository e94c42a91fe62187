"""Screened Poisson surface reconstruction (Open3D, Kazhdan & Hoppe 2013) with density trimming."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from adafit.geometry.support import submesh

#: Octree depth of the screened Poisson solve (its grid has up to 2**depth cells along the longest side).
POISSON_DEPTH = 9
#: Depths the solver is run at (Open3D's limit is far higher; beyond 12 a single grid outgrows this machine).
POISSON_DEPTHS = (1, 12)
#: Ratio of the reconstruction cube to the samples' bounding cube.
POISSON_SCALE = 1.1
#: Weight of the screening (interpolation) term; Kazhdan & Hoppe's default.
POISSON_POINT_WEIGHT = 4.0


class PoissonMesh(NamedTuple):
    """vertices : (v, 3); faces : (f, 3) int; densities : (v,) Poisson sample densities (after trimming)."""

    vertices: np.ndarray
    faces: np.ndarray
    densities: np.ndarray


def poisson_reconstruct(points: np.ndarray, normals: np.ndarray, *, depth: int = POISSON_DEPTH,
                        scale: float = POISSON_SCALE, point_weight: float = POISSON_POINT_WEIGHT, trim_quantile: float = 0.02, threads: int = 1) -> PoissonMesh:
    """Mesh of an oriented cloud: points, normals (n, 3) -> vertices, faces.

    ``threads``: of Open3D's solve (-1: all cores); one by default: the threaded solve crashes the process now and
    then (Open3D issue #6828) and is not deterministic when the cores are shared.

    Vertices whose density is below the ``trim_quantile`` quantile are removed (with their faces):
    they are where the solver extrapolated far from the samples.
    """
    lo, hi = POISSON_DEPTHS
    if not lo <= depth <= hi:
        raise ValueError(f"poisson depth: expected an integer in [{lo}, {hi}], got {depth}")
    if not 0 <= trim_quantile < 1:
        raise ValueError(f"poisson trim quantile: expected a value in [0, 1), got {trim_quantile}")
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pcd.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pcd, depth=int(depth), scale=float(scale), point_weight=float(point_weight), n_threads=int(threads))
    dens = np.asarray(dens)
    if len(dens) == 0 or len(mesh.triangles) == 0:
        raise ValueError("poisson reconstruction: Open3D returned an empty mesh (too few or inconsistent normals?)")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles, dtype=np.int64)
    keep = dens >= np.quantile(dens, trim_quantile) if trim_quantile > 0 else np.ones(len(v), dtype=bool)
    v, f, used = submesh(v, f, keep[f].all(axis=1))
    return PoissonMesh(v, f, dens[used])
