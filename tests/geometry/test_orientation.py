"""Poisson on analytic surfaces, normal-guided denoising, orientation and surface distances."""

import numpy as np
import pytest

from adafit.geometry.orientation import HORIZON_COS, average_unoriented, clamp_to_visible, orient_normals
from tests.conftest import box_surface, fibonacci_sphere, torus_samples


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


def test_average_unoriented_aligns_signs():
    a = np.array([[0, 0, 1.0], [1, 0, 0]])
    b = np.array([[0, np.sin(0.2), -np.cos(0.2)], [-1, 0, 0]])  # the first 0.2 rad away, flipped; the second flipped
    avg = average_unoriented([a, b])
    np.testing.assert_allclose(avg[1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(avg[0], [0, -np.sin(0.1), np.cos(0.1)], atol=1e-12)  # the bisector of a and -b
    with pytest.raises(ValueError, match="at least one"):
        average_unoriented([])


def test_orientation_toward_a_viewpoint_on_a_hemisphere(rng):
    pts, nrm = fibonacci_sphere(6000, rng=rng)
    keep = pts[:, 2] > 0.34  # what a sensor at (0, 0, 3) sees of the sphere (z > 1/3), the rim seen edge-on
    pts, nrm = pts[keep], nrm[keep]
    noisy = nrm + rng.normal(scale=0.05, size=nrm.shape)
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    flipped = noisy * rng.choice([-1.0, 1.0], size=(len(pts), 1))
    out = orient_normals(pts, flipped, method="viewpoint", viewpoint=[0, 0, 3.0])
    assert ((out.normals * nrm).sum(1) > 0).all()
    # a sensor below turns them all inward
    inward = orient_normals(pts, flipped, method="viewpoint", viewpoint=[0, 0, -3.0]).normals
    assert ((inward * nrm).sum(1) < 0).mean() > 0.99
    with pytest.raises(ValueError, match="viewpoint"):
        orient_normals(pts, flipped, method="viewpoint", viewpoint=[0, 0])


def test_clamp_to_visible_turns_a_facing_away_normal_onto_the_horizon():
    """Sensor straight above: a normal tilted 20 degrees below the horizon comes out on it, same azimuth; a normal
    facing the sensor is kept as it is; one pointing straight away is flipped."""
    p = np.zeros((3, 3))
    a = np.radians(20)
    n = np.array([[np.cos(a) * np.cos(1.0), np.cos(a) * np.sin(1.0), -np.sin(a)], [0.6, 0.0, 0.8], [0.0, 0.0, -1.0]])
    out = clamp_to_visible(p, n, [0.0, 0.0, 100.0])
    assert out[0] == pytest.approx([np.cos(1.0), np.sin(1.0), 0.0], abs=1e-8) and HORIZON_COS <= out[0, 2] < 1e-8
    assert np.array_equal(out[1], n[1])
    assert out[2] == pytest.approx([0.0, 0.0, 1.0])


def test_clamp_to_visible_never_moves_a_normal_away_from_a_truth_the_sensor_could_see(rng):
    """For random sensors, truths facing them and estimates within 90 degrees of the truth: every clamped estimate
    faces its sensor and is no farther from the truth than before (the projection onto the visible hemisphere)."""
    m = 200_000
    p = rng.normal(size=(m, 3))
    vp = p + rng.normal(size=(m, 3)) * 5
    s = (vp - p) / np.linalg.norm(vp - p, axis=1, keepdims=True)
    t = rng.normal(size=(m, 3))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    t *= np.where((t * s).sum(1) < 0, -1.0, 1.0)[:, None]  # the truth faces the sensor
    n = t + rng.normal(scale=0.6, size=(m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    keep = (n * t).sum(1) >= 0
    n, t, s, p, vp = n[keep], t[keep], s[keep], p[keep], vp[keep]
    out = clamp_to_visible(p, n, vp)
    assert ((out * s).sum(1) > 0).all() and np.allclose(np.linalg.norm(out, axis=1), 1.0)
    away = (n * s).sum(1) < 0
    assert away.mean() > 0.1  # the case is exercised
    assert ((out * t).sum(1) >= (n * t).sum(1) - 1e-12).all()
    assert ((out * t).sum(1)[away] > (n * t).sum(1)[away]).mean() > 0.99
