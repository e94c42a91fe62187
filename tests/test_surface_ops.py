"""Poisson on analytic surfaces, normal-guided denoising, orientation and surface distances."""

import numpy as np
import pytest
import trimesh

from adafit.geometry.denoise import normal_guided_update
from adafit.geometry.orientation import average_unoriented, orient_normals
from adafit.geometry.poisson import poisson_reconstruct
from adafit.geometry.surface_distance import mesh_distance, point_to_mesh, points_distance
from tests.conftest import fibonacci_sphere


def torus_samples(n, rng, big=1.0, small=0.35):
    u, v = rng.uniform(0, 2 * np.pi, (2, n))
    # area-uniform: accept v with probability proportional to (big + small cos v)
    keep = rng.uniform(0, big + small, n) < big + small * np.cos(v)
    u, v = u[keep], v[keep]
    c = np.stack([np.cos(u), np.sin(u), np.zeros_like(u)], 1)
    nrm = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], 1)
    return big * c + small * nrm, nrm, (big, small)


def test_poisson_sphere_close_to_analytic(rng):
    pts, nrm = fibonacci_sphere(20000, radius=2.0, rng=rng)
    mesh = poisson_reconstruct(pts, nrm, depth=7, trim_quantile=0.0)
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(r - 2.0).max() < 0.02 * 4  # within 2% of the diagonal (4)
    assert np.abs(r - 2.0).mean() < 0.005 * 4


def test_poisson_torus_close_to_analytic(rng):
    pts, nrm, (big, small) = torus_samples(40000, rng)
    mesh = poisson_reconstruct(pts, nrm, depth=7, trim_quantile=0.0)
    v = mesh.vertices
    ring = np.linalg.norm(v[:, :2], axis=1)
    dist = np.sqrt((ring - big) ** 2 + v[:, 2] ** 2) - small
    diag = np.linalg.norm([2 * (big + small)] * 2 + [2 * small])
    assert np.abs(dist).mean() < 0.003 * diag and np.abs(dist).max() < 0.02 * diag
    with pytest.raises(ValueError, match="depth"):
        poisson_reconstruct(pts, nrm, depth=20)


def test_denoising_reduces_radial_error(rng):
    pts, nrm = fibonacci_sphere(5000, rng=rng)
    noisy = pts + rng.normal(scale=0.01, size=pts.shape)
    before = np.abs(np.linalg.norm(noisy, axis=1) - 1)
    after = np.abs(np.linalg.norm(normal_guided_update(noisy, nrm, k=15, iterations=15), axis=1) - 1)
    assert after.mean() < 0.5 * before.mean()
    # flipping normal signs changes nothing (the update uses n n^T)
    flipped = nrm * rng.choice([-1, 1], size=(5000, 1))
    np.testing.assert_allclose(normal_guided_update(noisy, flipped), normal_guided_update(noisy, nrm))


def test_denoise_update_matches_the_formula(rng):
    p = rng.normal(size=(30, 3))
    n = rng.normal(size=(30, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    idx = np.argsort(((p[:, None] - p[None]) ** 2).sum(-1), axis=1)[:, :5]
    out = normal_guided_update(p, n, neighbours=idx, iterations=1)
    ref = p.copy()
    for i in range(30):
        acc = sum((np.outer(n[j], n[j]) + np.outer(n[i], n[i])) @ (p[j] - p[i]) for j in idx[i])
        ref[i] = p[i] + acc / (3 * 5)
    np.testing.assert_allclose(out, ref, atol=1e-12)


def test_orientation_closed_shapes(rng):
    for pts, nrm in (fibonacci_sphere(8000, rng=rng), torus_samples(20000, rng)[:2]):
        unoriented = nrm * rng.choice([-1, 1], size=(len(nrm), 1))
        o = orient_normals(pts, unoriented, method="exterior")
        assert ((o.normals * nrm).sum(1) > 0).mean() > 0.999
        m = orient_normals(pts, unoriented, method="mst").normals
        assert ((m * nrm).sum(1) > 0).mean() > 0.999  # consistent and outward (the flux sign)
    ref = orient_normals(pts, unoriented, method="reference", reference=nrm)
    assert ((ref.normals * nrm).sum(1) > 0).all()
    with pytest.raises(ValueError, match="reference normals"):
        orient_normals(pts, unoriented, method="reference")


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


def test_mst_orientation_of_one_and_two_points():
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    nrm = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    np.testing.assert_array_equal(orient_normals(pts[:1], nrm[:1], method="mst").normals, nrm[:1])
    out = orient_normals(pts, nrm, method="mst", k=10).normals
    assert out[0] @ out[1] > 0  # k larger than the cloud: clipped, still consistent


def test_outward_flux_signs_on_closed_and_flat_components(rng):
    from adafit.geometry.orientation import outward_flux_signs

    sphere, sn = fibonacci_sphere(3000, radius=0.5, rng=rng)
    torus, tn = torus_samples(6000, rng)[:2]
    pts = np.concatenate([sphere + [3.0, 0, 0], torus])
    nrm = np.concatenate([-sn, tn])  # the sphere inward, the torus (not star-shaped about its centre) outward
    comp = np.r_[np.zeros(len(sphere), int), np.ones(len(torus), int)]
    np.testing.assert_array_equal(outward_flux_signs(pts, nrm, comp, 2), [-1.0, 1.0])
    # 20% of the normals wrong still leaves the sign right
    wrong = rng.uniform(size=len(nrm)) < 0.2
    np.testing.assert_array_equal(outward_flux_signs(pts, np.where(wrong[:, None], -nrm, nrm), comp, 2), [-1.0, 1.0])
    # a flat patch has no outside: its largest-x point's normal decides, as in the classic rule
    xy = rng.uniform(-1, 1, (500, 2))
    flat = np.c_[xy, 0.001 * rng.standard_normal(500)]
    tilted = np.tile([0.6, 0.0, -0.8], (500, 1))
    np.testing.assert_array_equal(outward_flux_signs(flat, tilted, np.zeros(500, int), 1), [1.0])
    np.testing.assert_array_equal(outward_flux_signs(flat, -tilted, np.zeros(500, int), 1), [-1.0])


def test_mst_orientation_ignores_a_misleading_extreme_point(rng):
    pts, nrm = fibonacci_sphere(4000, rng=rng)
    unoriented = nrm * rng.choice([-1, 1], size=(len(nrm), 1))
    top = np.argmax(pts[:, 0])
    unoriented[top] = [0.0, 0.0, 1.0]  # a noisy estimate at the root: the +x rule would decide at random
    m = orient_normals(pts, unoriented, method="mst", k=10).normals
    rest = np.arange(len(pts)) != top
    assert ((m[rest] * nrm[rest]).sum(1) > 0).mean() > 0.999


def test_vote_consistency_against_a_naive_count(rng):
    from adafit.geometry.orientation import knn_graph, vote_consistency

    pts, nrm = fibonacci_sphere(2000, rng=rng)
    flips = rng.choice([-1.0, 1.0], size=len(nrm))
    unoriented = nrm * flips[:, None]
    i, j = knn_graph(pts, 8)
    comp = (pts[:, 0] > 0).astype(int)  # two labelled halves (edges counted on the side of i)
    votes = flips.copy()  # consistent exterior votes: +1 where the unoriented normal points outward
    votes[:50] = 0  # undecided points are left out
    noisy = np.where(rng.uniform(size=len(votes)) < 0.3, -votes, votes)
    for v in (votes, noisy):
        got = vote_consistency(unoriented, v, i, j, comp, 2)
        for c in (0, 1):
            agree = total = 0
            for a, b in zip(i, j):
                d = unoriented[a] @ unoriented[b]
                if comp[a] == c and v[a] != 0 and v[b] != 0 and abs(d) > 0.7:
                    total += 1
                    agree += np.sign(v[a]) * np.sign(v[b]) * np.sign(d) > 0
            assert got[c] == pytest.approx(agree / total)
    assert vote_consistency(unoriented, votes, i, j, comp, 2).min() == 1.0
    assert vote_consistency(unoriented, noisy, i, j, comp, 2).max() < 0.7


def test_orientation_falls_back_to_mst_where_votes_disagree(rng, monkeypatch):
    """An open surface whose exterior votes are noise (the flood fill leaked inside) is oriented by MST."""
    from adafit.geometry import orientation

    pts, nrm = fibonacci_sphere(6000, rng=rng)
    keep = pts[:, 2] < 0.5  # a sphere with a wide hole at the top
    pts, nrm = pts[keep], nrm[keep]
    unoriented = nrm * rng.choice([-1, 1], size=(len(nrm), 1))
    monkeypatch.setattr(orientation, "trusted_exterior_votes",
                        lambda p, n, comp, n_comp, **kw: orientation.ExteriorVotes(*[rng.choice([-1.0, 1.0], size=len(p))] * 2))
    checked = orient_normals(pts, unoriented, method="exterior").normals
    agree = ((checked * nrm).sum(1) > 0).mean()
    assert agree > 0.999 or agree < 0.001  # consistent, as MST orients it
    unchecked = orient_normals(pts, unoriented, method="exterior", min_vote_consistency=0.0).normals
    assert 0.02 < ((unchecked * nrm).sum(1) > 0).mean() < 0.98
    with pytest.raises(ValueError, match="min_vote_consistency"):
        orient_normals(pts, unoriented, method="exterior", min_vote_consistency=1.5)
    monkeypatch.undo()
    with pytest.raises(ValueError, match="voxel weights"):
        orient_normals(pts, unoriented, method="exterior", voxel_factors=(1.0, 2.0), voxel_weights=(1.0,))
    with pytest.raises(ValueError, match="voxel weights"):
        orient_normals(pts, unoriented, method="exterior", voxel_factors=(1.0, 2.0), voxel_weights=(0.0, 0.0))
    with pytest.raises(ValueError, match="voxel factors"):
        orient_normals(pts, unoriented, method="exterior", voxel_factors=(2.0, 1.0), voxel_weights=(1.0, 1.0))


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


def test_far_probes_across_a_narrow_gap_are_not_used(rng):
    """A 2-voxel plate 2 voxels under a wider block: on the plate's top face both near probe pairs stay
    in the occupied band, and a pair 4 voxels out lands inside the block on one side and below the
    plate on the other, i.e. votes the face inward. The default probe pairs leave it undecided."""
    from adafit.geometry.orientation import exterior_votes

    plate, n_plate = box_surface((0, 0, 0), (30, 30, 2), 8, rng)
    block, n_block = box_surface((-5, -5, 4), (35, 35, 20), 8, rng)
    pts, nrm = np.concatenate([plate, block]), np.concatenate([n_plate, n_block])
    top = (np.abs(pts[:, 2] - 2) < 1e-9) & (nrm[:, 2] > 0) & (np.abs(pts[:, :2] - 15).max(1) < 10)
    far = exterior_votes(pts, nrm, voxel=1.0, probe_steps=(1.5, 2.5, 4.0))[top]
    assert (far < 0).mean() > 0.99
    default = exterior_votes(pts, nrm, voxel=1.0)[top]
    assert not (default < 0).any()
    side = (np.abs(nrm[:, 0]) > 0.5) & (pts[:, 2] > 6)  # the block's side faces: open space, decided right
    assert (exterior_votes(pts, nrm, voxel=1.0)[side] > 0).mean() > 0.99




@pytest.mark.parametrize("steps", [(), (2.5, 1.5), (0.0, 1.5), (1.5, 1.5)])
def test_exterior_probe_steps_are_validated(rng, steps):
    from adafit.geometry.orientation import exterior_votes

    pts, nrm = fibonacci_sphere(200, rng=rng)
    with pytest.raises(ValueError, match="probe steps: expected increasing positive"):
        exterior_votes(pts, nrm, probe_steps=steps)


def test_grid_agreement_against_a_naive_count(rng):
    from adafit.geometry.orientation import grid_agreement

    a = rng.choice([-1.0, -0.5, 0.0, 0.5, 1.0], size=500)
    b = rng.choice([-1.0, 0.0, 1.0], size=500)
    comp = rng.integers(0, 3, size=500)
    got = grid_agreement(a, b, comp, 4)
    for c in range(3):
        both = [(x, y) for x, y, k in zip(a, b, comp) if k == c and x != 0 and y != 0]
        assert got[c] == pytest.approx(sum(np.sign(x) == np.sign(y) for x, y in both) / len(both))
    assert got[3] == 1.0  # no points: nothing speaks against the grid


def test_a_fine_grid_voting_at_chance_is_not_used(rng, monkeypatch):
    """A sphere whose finest grid leaked (votes at chance level, with the largest weight): with the
    grid-agreement rule the orientation follows the sound coarse grid; trusting every grid, it does not."""
    from adafit.geometry import orientation

    pts, nrm = fibonacci_sphere(4000, rng=rng)
    flips = rng.choice([-1.0, 1.0], size=len(nrm))
    unoriented = nrm * flips[:, None]
    sound = flips.copy()  # +1 where the unoriented normal points outward
    leaked = rng.choice([-1.0, 1.0], size=len(pts))
    monkeypatch.setattr(orientation, "grid_exterior_votes", lambda p, n, factors, **kw: np.stack([leaked, sound]))
    kw = {"method": "exterior", "voxel_factors": (1.0, 3.0), "voxel_weights": (3.0, 1.0), "min_vote_consistency": 0.0}
    used = orient_normals(pts, unoriented, **kw).normals
    assert ((used * nrm).sum(1) > 0).mean() > 0.999
    every = orient_normals(pts, unoriented, min_grid_agreement=0.0, **kw).normals
    assert ((every * nrm).sum(1) > 0).mean() < 0.99
    with pytest.raises(ValueError, match="min_grid_agreement"):
        orient_normals(pts, unoriented, min_grid_agreement=-0.1, **kw)


def test_feature_safe_update_keeps_a_thin_slab_apart_and_smooths_a_single_sheet(rng):
    """Two noisy parallel sheets 0.1 apart (a thin slab): the wide update pulls them together, the
    feature-safe one keeps the narrow result there; on one noisy sheet it smooths like the wide one."""
    from adafit.geometry.denoise import feature_safe_update, normal_guided_update

    xy = rng.uniform(0, 1, size=(8000, 2))
    side = np.where(np.arange(8000) < 4000, 0.05, -0.05)
    noise = rng.uniform(-0.02, 0.02, size=8000)
    slab = np.column_stack([xy, side + noise])
    nz = np.tile([0.0, 0.0, 1.0], (8000, 1))
    gap = lambda p: p[:4000, 2].mean() - p[4000:, 2].mean()
    kw = {"k": 15, "iterations": 15}
    narrow = normal_guided_update(slab, nz, **kw)
    wide = normal_guided_update(slab, nz, k=120, iterations=15)
    safe = feature_safe_update(slab, nz, k_wide=120, scale=0.012, max_disagreement=1.5, **kw)
    assert gap(wide) < 0.08 < gap(narrow)  # the wide neighbourhood reaches across the slab
    assert abs(gap(safe) - gap(narrow)) < 0.005
    sheet = np.column_stack([xy, noise])
    err = lambda p: np.abs(p[:, 2]).mean()
    safe_sheet = feature_safe_update(sheet, nz, k_wide=120, scale=0.012, max_disagreement=1.5, **kw)
    assert err(safe_sheet) == pytest.approx(err(normal_guided_update(sheet, nz, k=120, iterations=15)), rel=0.05)
    assert err(safe_sheet) < err(normal_guided_update(sheet, nz, **kw))
    with pytest.raises(ValueError, match="k_wide"):
        feature_safe_update(sheet, nz, k_wide=10, scale=0.01, max_disagreement=1.5, **kw)
    with pytest.raises(ValueError, match="scale"):
        feature_safe_update(sheet, nz, k_wide=30, scale=float("nan"), max_disagreement=1.5, **kw)


def test_average_unoriented_aligns_signs():
    a = np.array([[0, 0, 1.0], [1, 0, 0]])
    b = np.array([[0, np.sin(0.2), -np.cos(0.2)], [-1, 0, 0]])  # the first 0.2 rad away, flipped; the second flipped
    avg = average_unoriented([a, b])
    np.testing.assert_allclose(avg[1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(avg[0], [0, -np.sin(0.1), np.cos(0.1)], atol=1e-12)  # the bisector of a and -b
    with pytest.raises(ValueError, match="at least one"):
        average_unoriented([])
