"""The AdaFit models' gate: PCA where its neighbourhood is as thin as the cloud's typical one, the network elsewhere."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from adafit import estimate_normals
from adafit.constants import GATE_PATCH_TYPICAL, GATE_Z
from adafit.gate import gate_figures, gate_fires, gate_patch, network_everywhere
from adafit.inference import network_normals
from adafit.normals import DEFAULT_GATE, NormalsConfig, gate_setting
from adafit.settings import build


def right_angle(n, rng, noise=0.01):
    """(n, 3) points of a floor (z = 0, x < 0) meeting a wall (x = 0, z > 0) at a right angle along the y axis, and
    each point's distance to that edge (before the noise)."""
    u, w = rng.uniform(0, 50, n), rng.uniform(0, 100, n)
    wall = rng.random(n) < 0.5
    pts = np.where(wall[:, None], np.column_stack([np.zeros(n), w, u]), np.column_stack([-u, w, np.zeros(n)]))
    return pts + rng.normal(0, noise, pts.shape), u


def test_a_sharp_edge_goes_to_the_network_and_a_noisy_plane_stays_on_pca(rng):
    pts, edge = right_angle(20_000, rng)  # spacing about 0.7
    fires = gate_fires(gate_figures(pts), GATE_Z)
    assert fires[edge < 0.3].mean() > 0.95
    assert fires[edge > 3.0].mean() < 0.02
    for sigma in (0.01, 0.05):  # noise up to a tenth of the spacing: PCA's 16 neighbours still hold the plane
        plane = np.column_stack([rng.uniform(0, 100, (20_000, 2)), rng.normal(0, sigma, 20_000)])
        figures = gate_figures(plane)
        assert not network_everywhere(figures.k) and gate_fires(figures, GATE_Z).mean() < 0.02, sigma
    for sigma in (0.2, 0.5):  # noise that fills them (k="auto" above 16): PCA is trusted nowhere
        plane = np.column_stack([rng.uniform(0, 100, (20_000, 2)), rng.normal(0, sigma, 20_000)])
        figures = gate_figures(plane)
        assert network_everywhere(figures.k) and gate_fires(figures, GATE_Z).all(), sigma
    clean = np.column_stack([rng.uniform(0, 100, (5_000, 2)), np.zeros(5_000)])
    assert not gate_fires(gate_figures(clean), GATE_Z).any()  # typical thickness 0: the flat floor holds


def test_gated_normals_are_the_networks_where_the_gate_fires_and_pcas_elsewhere(rng):
    pts, _ = right_angle(3_000, rng)
    gated = estimate_normals(pts, "adafit-lite", smooth="never", gate=GATE_Z)
    fires = gate_fires(gate_figures(pts), GATE_Z)
    assert 0 < fires.sum() < len(pts)
    assert gate_patch(512, 0.0) == (256, None) and gate_patch(512, 0.0, 2048) == (256, 1024)
    assert gate_patch(512, 0.06) == (512, None) and gate_patch(512, 0.06, 2048) == (512, 2048)
    net = network_normals(pts, np.flatnonzero(fires), "adafit-lite", tree=cKDTree(pts), patch=256)  # clean: half the patch
    whole = estimate_normals(pts, "adafit-lite", smooth="never", gate="never", query=np.flatnonzero(fires))
    pca = estimate_normals(pts, "pca", smooth="never")
    np.testing.assert_allclose(gated[fires], net, atol=1e-9)
    assert np.abs(np.sum(net * whole, axis=1)).min() < 0.9999  # not the model's whole patch
    np.testing.assert_allclose(np.abs(np.sum(gated[~fires] * pca[~fires], axis=1)), 1.0, atol=1e-9)
    query = rng.choice(len(pts), 200, replace=False)  # the gate reads the whole cloud, whatever is asked
    np.testing.assert_allclose(estimate_normals(pts, "adafit-lite", smooth="never", gate=GATE_Z, query=query),
                               gated[query], atol=1e-9)


def test_with_noise_below_pcas_neighbourhoods_the_gated_points_get_the_whole_patch(rng):
    pts, _ = right_angle(3_000, rng, noise=0.35)  # a fifth of the spacing: PCA's k = 16 still, typical 0.077
    figures = gate_figures(pts)
    assert not network_everywhere(figures.k) and figures.typical > GATE_PATCH_TYPICAL
    fires = np.flatnonzero(gate_fires(figures, GATE_Z))
    assert len(fires) > 50, len(fires)
    np.testing.assert_allclose(estimate_normals(pts, "adafit-lite", smooth="never", gate=GATE_Z)[fires],
                               estimate_normals(pts, "adafit-lite", smooth="never", gate="never", query=fires), atol=1e-9)


def test_on_a_cloud_whose_noise_fills_pcas_neighbourhoods_the_gate_is_the_network(rng):
    pts, _ = right_angle(3_000, rng, noise=0.5)  # half the spacing
    assert network_everywhere(gate_figures(pts).k)
    np.testing.assert_allclose(estimate_normals(pts, "adafit-lite", smooth="never", gate=GATE_Z),
                               estimate_normals(pts, "adafit-lite", smooth="never", gate="never"), atol=1e-12)


def test_bad_gates_raise(rng):
    pts = rng.normal(size=(600, 3))
    for bad in (-1, "sometimes", float("nan"), True):
        with pytest.raises(ValueError, match="gate|expected a number"):
            estimate_normals(pts, "adafit-lite", gate=bad)
    with pytest.raises(ValueError, match="gate applies to AdaFit models"):
        estimate_normals(pts, "pca", gate=3)
    with pytest.raises(ValueError, match="normals.gate"):
        build(NormalsConfig, {"gate": "maybe"}, "normals")
    assert build(NormalsConfig, {"gate": "2.5"}, "normals").gate == 2.5


def test_the_gates_name_changes_with_its_normals():
    assert gate_setting("pca", None) == ""
    assert gate_setting("adafit-lite", None) == gate_setting("adafit-lite", DEFAULT_GATE)
    assert len({gate_setting("adafit-lite", g) for g in ("never", GATE_Z, 1.0)}) == 3


def test_at_a_clean_sharp_edge_the_gates_half_patch_is_closer_to_the_truth_than_the_whole():
    """The floor's normal is z, the wall's x: within 3 spacings of the edge, over three clouds, the half patch's median
    error is below the model's whole patch's, and both are far below PCA's."""
    small, whole, pca = [], [], []
    for seed in range(3):
        pts, edge = right_angle(3_000, np.random.default_rng(seed))  # spacing about 1.3
        truth = np.where((np.abs(pts[:, 0]) < 0.1)[:, None], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
        q, tree = np.flatnonzero(edge < 4), cKDTree(pts)
        for out, normals in ((small, network_normals(pts, q, "adafit-lite", tree=tree, patch=256)),
                             (whole, network_normals(pts, q, "adafit-lite", tree=tree)),
                             (pca, estimate_normals(pts, "pca", query=q, smooth="never"))):
            out.append(np.degrees(np.arccos(np.clip(np.abs(np.sum(normals * truth[q], axis=1)), 0, 1))))
    small, whole, pca = (np.median(np.concatenate(e)) for e in (small, whole, pca))
    assert small < whole < 0.5 * pca, (small, whole, pca)
