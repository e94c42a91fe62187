"""Virtual scans of a mesh: what a depth sensor at given positions would record, with exact truth.

Rays of a pinhole camera (Open3D's ``RaycastingScene``) aimed at the mesh's centre from each
viewpoint hit the surface; each hit becomes a point, moved along its ray by Gaussian depth noise of
``depth_noise`` times its range. The result has what real scans have and mesh samples do not:
scan-line sampling, density falling with range and angle, occlusion and open boundaries, while the
truth stays exact: each point's face normal (outward for a consistently wound mesh), its sensor
position, and the faces some ray saw.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Directions (from the mesh's centre) of the benchmark's viewpoints, before normalisation.
SINGLE_VIEW = ((1.0, 0.6, 0.8),)
FEW_VIEWS = ((1.0, 0.6, 0.8), (-0.9, 0.7, 0.5), (0.1, -1.0, 0.6))


class VirtualScan(NamedTuple):
    """points : (n, 3); normals : (n, 3) the hit faces' unit normals; sensors : (n, 3) each point's
    viewpoint; visible_faces : (f,) bool, faces hit by some ray."""

    points: np.ndarray
    normals: np.ndarray
    sensors: np.ndarray
    visible_faces: np.ndarray


def viewpoints(vertices: np.ndarray, directions, *, distance: float = 2.0) -> np.ndarray:
    """Sensor positions ``distance`` bounding-box diagonals from the centre of a mesh along ``directions``: (m, 3)."""
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(0), v.max(0)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return 0.5 * (lo + hi) + distance * float(np.linalg.norm(hi - lo)) * d


def virtual_scan(vertices: np.ndarray, faces: np.ndarray, sensors: np.ndarray, *, width: int = 320, height: int = 240,
                 depth_noise: float = 0.001, seed: int = 0) -> VirtualScan:
    """Scan a triangle mesh (v, 3), (f, 3) from each of (m, 3) ``sensors`` with a ``width`` x ``height`` camera
    whose field of view just holds the mesh's bounding sphere."""
    import open3d as o3d

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if width < 2 or height < 2:
        raise ValueError(f"virtual_scan: expected an image of at least 2 x 2 pixels, got {width} x {height}")
    if depth_noise < 0:
        raise ValueError(f"virtual_scan: expected depth_noise >= 0, got {depth_noise}")
    centre = 0.5 * (v.min(0) + v.max(0))
    radius = 0.5 * float(np.linalg.norm(v.max(0) - v.min(0)))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((v - centre).astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    rng = np.random.default_rng(seed)
    pts, nrm, sen = [], [], []
    seen = np.zeros(len(f), dtype=bool)
    for eye in np.asarray(sensors, dtype=np.float64).reshape(-1, 3):
        dist = float(np.linalg.norm(eye - centre))
        if dist <= radius:
            raise ValueError(f"virtual_scan: expected sensors outside the mesh's bounding sphere, got one {dist:.3g} from "
                             f"its centre (radius {radius:.3g})")
        fov = 2 * np.degrees(np.arcsin(radius / dist)) * height / min(width, height)
        view = centre - eye
        up = np.array([0.0, 0.0, 1.0]) if abs(view[2]) < 0.95 * np.linalg.norm(view) else np.array([0.0, 1.0, 0.0])
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            fov_deg=float(fov), center=o3d.core.Tensor(np.zeros(3, dtype=np.float32)),
            eye=o3d.core.Tensor((eye - centre).astype(np.float32)), up=o3d.core.Tensor(up.astype(np.float32)),
            width_px=int(width), height_px=int(height))
        ans = scene.cast_rays(rays)
        t = ans["t_hit"].numpy().ravel()
        hit = np.isfinite(t)
        prim = ans["primitive_ids"].numpy().ravel()[hit].astype(np.int64)
        r = rays.numpy().reshape(-1, 6)[hit].astype(np.float64)
        direction = r[:, 3:] / np.linalg.norm(r[:, 3:], axis=1, keepdims=True)
        rng_t = t[hit] * np.linalg.norm(r[:, 3:], axis=1)  # Open3D's pinhole rays are not unit length
        rng_t = rng_t * (1 + depth_noise * rng.standard_normal(len(rng_t)))
        pts.append(eye + direction * rng_t[:, None])
        nrm.append(fn[prim])
        sen.append(np.broadcast_to(eye, (len(prim), 3)))
        seen[prim] = True
    return VirtualScan(np.concatenate(pts), np.concatenate(nrm), np.concatenate(sen).copy(), seen)
