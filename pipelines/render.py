"""A PNG of a mesh coloured by a per-vertex value (e.g. distance to the truth), painter's algorithm."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from adafit.data.io import save_figure
from adafit.geometry.knn import query_tree


def render_mesh(vertices: np.ndarray, faces: np.ndarray, values: np.ndarray, path: Path, *, title: str = "",
                vmax: float | None = None, label: str = "distance / diagonal", max_faces: int = 60000) -> None:
    """Two views (front, side) of a mesh (v, 3), (f, 3) shaded and coloured by (v,) ``values``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    values = np.asarray(values, dtype=np.float64)
    if len(f) > max_faces:  # vertex clustering for drawing; values follow the nearest original vertex
        v, f, values = _decimate(v, f, values, max_faces)
    vals = values[f].mean(1)
    vmax = float(np.quantile(vals, 0.98)) if vmax is None else vmax
    vmax = vmax if vmax > 0 else 1.0
    cmap = plt.get_cmap("viridis")
    fig, axes = plt.subplots(1, 2, figsize=(10, 5), dpi=100)
    c = v.mean(0)
    for ax, yaw in zip(axes, (0.0, np.pi / 2)):
        rot = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        w = (v - c) @ rot.T
        tri = w[f]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        shade = 0.35 + 0.65 * np.abs(nrm[:, 2])
        order = np.argsort(tri[:, :, 2].mean(1))  # far to near
        col = cmap(np.clip(vals[order] / vmax, 0, 1))[:, :3] * shade[order, None]
        ax.add_collection(PolyCollection(tri[order][:, :, :2], facecolors=col, edgecolors="none"))
        lo, hi = w[:, :2].min(0), w[:, :2].max(0)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.axis("off")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, vmax))
    fig.colorbar(sm, ax=axes, shrink=0.8, label=label)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def _decimate(v: np.ndarray, f: np.ndarray, values: np.ndarray, max_faces: int):
    """About ``max_faces`` faces of a mesh for drawing, by vertex clustering (linear time: quadric
    decimation of a 1M-face Poisson mesh took 130 s); ``values`` follow the nearest original vertex."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
    voxel = np.sqrt(2.0 * m.get_surface_area() / max_faces)  # a closed surface meshed at voxel size has ~2 area / voxel^2 faces
    for _ in range(3):
        d = m.simplify_vertex_clustering(voxel_size=voxel, contraction=o3d.geometry.SimplificationContraction.Average)
        if len(d.triangles) <= 1.5 * max_faces:
            break
        voxel *= np.sqrt(len(d.triangles) / max_faces)
    dv = np.asarray(d.vertices)
    return dv, np.asarray(d.triangles), values[query_tree(cKDTree(v), dv)[1]]
