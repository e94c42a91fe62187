"""Surface distances against an independent implementation: MeshLab's Hausdorff filter (pymeshlab).

Our distances come from Open3D's RaycastingScene in a centred float32 frame; MeshLab's come from its
own point-to-face search in double precision. The meshes sit 1e5 units from the origin, where an
uncentred float32 computation would be off by ~0.01."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from adafit.geometry.surface_distance import mesh_distance, point_to_mesh, points_distance

pymeshlab = pytest.importorskip("pymeshlab")

OFFSET = np.array([1e5, -2e5, 3e4])


def _meshes(seed: int = 0):
    """A bumpy sphere (vertices moved radially by 5%) and a coarse exact one, both far from the origin."""
    rng = np.random.default_rng(seed)
    bumpy = trimesh.creation.icosphere(subdivisions=3)
    coarse = trimesh.creation.icosphere(subdivisions=2)
    va = bumpy.vertices * (1 + 0.05 * rng.standard_normal((len(bumpy.vertices), 1))) + OFFSET
    return (va, bumpy.faces), (coarse.vertices + OFFSET, coarse.faces)


def _meshlab(sampled, target, **sampling) -> dict:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(*sampled))
    ms.add_mesh(pymeshlab.Mesh(*target))
    return ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, maxdist=pymeshlab.PercentageValue(50), **sampling)


def test_point_to_mesh_matches_meshlab_at_vertices():
    a, b = _meshes()
    ref = _meshlab(a, b, samplevert=True, sampleedge=False, samplefauxedge=False, sampleface=False, samplenum=len(a[0]))
    assert ref["n_samples"] == len(a[0])
    d = point_to_mesh(a[0], *b)
    assert d.max() == pytest.approx(ref["max"], rel=1e-5)
    assert d.mean() == pytest.approx(ref["mean"], rel=1e-5)
    assert np.sqrt(np.mean(d**2)) == pytest.approx(ref["RMS"], rel=1e-5)


def test_mesh_distance_rms_matches_meshlab_face_sampling():
    a, b = _meshes(seed=1)
    d = mesh_distance(a[0], a[1], b[0], b[1], n_samples=100_000)
    diag = float(np.linalg.norm(b[0].max(0) - b[0].min(0)))
    ab = _meshlab(a, b, samplevert=False, sampleedge=False, samplefauxedge=False, sampleface=True, samplenum=100_000)
    ba = _meshlab(b, a, samplevert=False, sampleedge=False, samplefauxedge=False, sampleface=True, samplenum=100_000)
    # both estimate the same area integral from different random samples: agreement within sampling error
    assert d.rec_to_gt.rmse * diag == pytest.approx(ab["RMS"], rel=0.02)
    assert d.gt_to_rec.rmse * diag == pytest.approx(ba["RMS"], rel=0.02)
    assert d.rec_to_gt.max * diag == pytest.approx(ab["max"], rel=0.05)


def test_points_distance_agrees_with_mesh_distance():
    gt = trimesh.creation.icosphere(subdivisions=4)
    rec = trimesh.creation.icosphere(subdivisions=3, radius=1.01)
    exact = mesh_distance(rec.vertices, rec.faces, gt.vertices, gt.faces, n_samples=50000)
    ref_pts = trimesh.sample.sample_surface(gt, 100000, seed=0)[0]
    approx = points_distance(rec.vertices, rec.faces, ref_pts, n_samples=50000)
    assert abs(approx.gt_to_rec.rmse - exact.gt_to_rec.rmse) < 0.05 * exact.gt_to_rec.rmse
    assert approx.rec_to_gt.rmse == pytest.approx(exact.rec_to_gt.rmse, rel=0.05)
    assert approx.rmse == pytest.approx(exact.rmse, rel=0.05)
    # a sparse reference: the distance to the nearest point counts its spacing, the surfel distance does not
    from scipy.spatial import cKDTree

    from adafit.geometry.surface_distance import reference_surface_distance, sample_mesh

    sparse = trimesh.sample.sample_surface(gt, 5000, seed=1)[0]
    on_truth = sample_mesh(gt.vertices, gt.faces, 20000, 3)
    exact_d = point_to_mesh(on_truth, gt.vertices, gt.faces)
    surfel = reference_surface_distance(on_truth, sparse)
    nearest = cKDTree(sparse).query(on_truth)[0]
    assert np.sqrt(np.mean(surfel**2)) < 0.2 * np.sqrt(np.mean(nearest**2))
    assert np.abs(surfel - exact_d).max() < 0.01
    # the distances themselves are right: a sphere of radius 1.01 against 1 (diagonal 2 sqrt 3)
    d = point_to_mesh(np.array([[0, 0, 2.0]]), gt.vertices, gt.faces)
    assert abs(d[0] - 1.0) < 0.01
    assert exact.coverage > 0.99
