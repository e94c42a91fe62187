"""Surface distances against an independent implementation: MeshLab's Hausdorff filter (pymeshlab).

Our distances come from Open3D's RaycastingScene in a centred float32 frame; MeshLab's come from its
own point-to-face search in double precision. The meshes sit 1e5 units from the origin, where an
uncentred float32 computation would be off by ~0.01.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from adafit.geometry.surface_distance import mesh_distance, point_to_mesh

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
