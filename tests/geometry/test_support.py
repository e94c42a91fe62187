"""Real-scan handling: the PCD reader, cleaning, the local frame, support trimming and metrics,
orientation toward a viewpoint, and every bad input of a scan (one clear line, exit 2, nothing written)."""


import numpy as np
import pytest
import trimesh

from adafit.geometry.poisson import poisson_reconstruct
from adafit.geometry.support import mesh_support, point_spacing, trim_unsupported
from tests.conftest import fibonacci_sphere


def plane_grid(n: int = 50, step: float = 0.02) -> np.ndarray:
    g = np.arange(n) * step
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)


def test_support_trim_keeps_a_closed_sphere_and_caps_no_hemisphere(rng):
    pts, nrm = fibonacci_sphere(20000, rng=rng)
    m = poisson_reconstruct(pts, nrm, depth=7, trim_quantile=0)
    t = trim_unsupported(m.vertices, m.faces, pts, factor=3.0)
    assert len(t.faces) == len(m.faces) and t.removed_area_share == 0.0
    top = pts[:, 2] > 0
    hm = poisson_reconstruct(pts[top], nrm[top], depth=7, trim_quantile=0)  # Poisson closes it into a bubble
    spacing = point_spacing(pts[top])
    assert hm.vertices[:, 2].min() < -0.5
    t = trim_unsupported(hm.vertices, hm.faces, pts[top], factor=3.0)
    below = t.vertices[t.vertices[:, 2] < 0]
    assert below[:, 2].min() > -5 * spacing  # at most a skirt along the rim ...
    assert (np.linalg.norm(below[:, :2], axis=1) > 0.9).all()  # ... and no cap across it
    area = trimesh.Trimesh(t.vertices, t.faces).area
    assert 0.98 * 2 * np.pi < area < 2 * np.pi * (1 + 5 * spacing)  # the hemisphere is kept, and a skirt at most
    sup = mesh_support(t.vertices, t.faces, pts[top])
    assert sup.invented_area < 0.001 and sup.data_coverage > 0.999


def test_invented_area_and_coverage_of_a_known_mesh():
    plane = plane_grid(60, 0.01)  # the data: a 0.59 x 0.59 square
    sq = np.array([[0, 0, 0], [0.59, 0, 0], [0.59, 0.59, 0], [0, 0.59, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    verts = np.concatenate([sq, sq + [0, 0, 1.0]])  # the data's square and an equal one far above it
    sup = mesh_support(verts, faces, plane)
    assert sup.invented_area == pytest.approx(0.5, abs=0.01) and sup.data_coverage == 1.0
    half = mesh_support(sq * [0.5, 1, 1], faces[:2], plane)  # only the left half of the data
    assert half.data_coverage == pytest.approx(np.mean(plane[:, 0] <= 0.295 + 3 * sup.spacing), abs=1e-9)
