"""Shared fixtures: analytic surfaces with exact normals, and the data root when present."""

from __future__ import annotations

import numpy as np
import pytest


def fibonacci_sphere(n: int, *, radius: float = 1.0, centre=(0.0, 0.0, 0.0), rng=None):
    """Near-uniform points on a sphere and their exact outward normals, (n, 3) each."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    nrm = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
    if rng is not None:  # jitter along the sphere so the sampling is irregular
        nrm = nrm + rng.normal(scale=0.3 / np.sqrt(n), size=nrm.shape)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return np.asarray(centre) + radius * nrm, nrm


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def shared_root():
    from adafit.data.root import data_root

    try:
        root = data_root()
    except ValueError:
        pytest.skip("no data root (../shared/data) on this machine")
    if not (root / "meshes").is_dir():
        pytest.skip("data root has no meshes/")
    return root


#: Job flags that keep a test run small: PCA normals, a coarse Poisson grid, few distance samples, no progress.
FAST = ["--normals", "pca", "--k", "16", "--depth", "6", "--samples", "20000", "--quiet"]


def torus_samples(n, rng, big=1.0, small=0.35):
    """Area-uniform samples of a torus (radii ``big``, ``small``) with their exact outward normals."""
    u, v = rng.uniform(0, 2 * np.pi, (2, n))
    # area-uniform: accept v with probability proportional to (big + small cos v)
    keep = rng.uniform(0, big + small, n) < big + small * np.cos(v)
    u, v = u[keep], v[keep]
    c = np.stack([np.cos(u), np.sin(u), np.zeros_like(u)], 1)
    nrm = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], 1)
    return big * c + small * nrm, nrm, (big, small)


@pytest.fixture
def sphere_mesh(tmp_path):
    """An icosphere of radius 3 as an OBJ file."""
    import trimesh

    path = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=4, radius=3.0).export(path)
    return path


def organised_scan(tmp_path, rng):
    """A 60 x 50 organised 'depth image' of a tilted plane seen from the origin, with NaN holes and colours."""
    u, v = np.meshgrid(np.linspace(-0.4, 0.4, 60), np.linspace(-0.3, 0.3, 50))
    depth = 2.0 + 0.3 * u
    pts = np.stack([u * depth, v * depth, depth], axis=-1).reshape(-1, 3)
    pts[rng.random(len(pts)) < 0.2] = np.nan
    col = rng.integers(0, 256, size=(len(pts), 3)).astype(np.uint8)
    path = tmp_path / "scan.pcd"
    from adafit.data.pcd import write_pcd

    write_pcd(path, pts, colors=col, width=60, height=50)
    return path, pts, col


def box_surface(lo, hi, density, rng):
    """Points uniformly on the faces of the box [lo, hi] (about ``density`` per unit area) and their outward normals."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pts, nrm = [], []
    for ax in range(3):
        other = [a for a in range(3) if a != ax]
        for side, value in ((-1.0, lo[ax]), (1.0, hi[ax])):
            m = int(np.prod(hi[other] - lo[other]) * density)
            q = rng.uniform(lo, hi, size=(m, 3))
            q[:, ax] = value
            nn = np.zeros((m, 3))
            nn[:, ax] = side
            pts.append(q)
            nrm.append(nn)
    return np.concatenate(pts), np.concatenate(nrm)
