"""Angle errors, RMS, PGP curves, the table layout and the studies' helpers against hand-computed values."""

import numpy as np
import pytest

from evaluation.metrics import angle_errors, error_tail, pgp_auc, pgp_curve, rms
from evaluation.report import NormalTable


def test_angle_errors_unoriented_and_oriented():
    gt = np.array([[0, 0, 1.0], [0, 0, 1.0], [1, 0, 0.0]])
    pred = np.array([[0, 0, -2.0], [0, 1, 1.0], [1, 1, 0.0]])
    np.testing.assert_allclose(angle_errors(pred, gt), [0, 45, 45], atol=1e-9)
    np.testing.assert_allclose(angle_errors(pred, gt, oriented=True), [180, 45, 45], atol=1e-9)
    assert angle_errors(pred, gt).max() <= 90
    with pytest.raises(ValueError, match="equal shape"):
        angle_errors(pred[:2], gt)
    with pytest.raises(ValueError, match="non-zero"):
        angle_errors(np.zeros((3, 3)), gt)


def test_rms_pgp_auc():
    e = np.array([0.0, 3.0, 4.0, 90.0])
    assert rms(e) == pytest.approx(np.sqrt((9 + 16 + 8100) / 4))
    t = np.array([0.0, 3.0, 10.0, 90.0])
    np.testing.assert_allclose(pgp_curve(e, t), [0.25, 0.5, 0.75, 1.0])
    assert pgp_auc(pgp_curve(np.zeros(10))) == pytest.approx(1.0)
    assert pgp_auc(pgp_curve(np.full(10, 90.0))) == pytest.approx(0.5 / 90)  # only the last threshold counts them
    with pytest.raises(ValueError):
        rms(np.array([]))


def test_error_tail_against_hand_counts():
    e = np.array([0.0, 3.0, 4.0, 90.0])
    tail = error_tail(e, 45.0)
    assert tail.point_share == pytest.approx(0.25)
    assert tail.squared_share == pytest.approx(8100 / (9 + 16 + 8100))
    assert error_tail(e, 90.0) == (0.0, 0.0)  # strictly above
    assert error_tail(np.zeros(3), 1.0) == (0.0, 0.0)
    with pytest.raises(ValueError, match="at least one error"):
        error_tail(np.array([]), 45.0)


def test_table_averages_shapes_then_columns():
    t = NormalTable(columns=("none", "high"))
    t.add("m", "none", "a", 2.0, np.array([2.0]))
    t.add("m", "none", "b", 4.0, np.array([4.0]))
    t.add("m", "high", "a", 10.0, np.array([10.0]))
    assert t.value("m", "none") == 3.0 and t.average("m") == 6.5
    md = t.to_markdown()
    assert "| m | **3.00** | **10.00** | **6.50** |" in md
    assert t.to_json()["methods"]["m"]["per_shape"]["none"] == {"a": 2.0, "b": 4.0}


def test_report_header_and_write_lines(tmp_path):
    """A report starts with its title, the exact command and the docstring's body up to its Writes sentence."""
    from adafit.data.io import write_lines
    from evaluation.report import report_header

    doc = "One line.\n\nWhat it measures, over two\nlines. Writes ``x.md``."
    head = report_header("Title", "python -m evaluation.studies.x", ["--split", "val"], doc)
    assert head == ["# Title", "", "Command: `python -m evaluation.studies.x --split val`", "",
                    "What it measures, over two\nlines.", ""]
    assert report_header("T", "python -m y", [], doc)[2] == "Command: `python -m y`"
    # an argument with spaces stays one argument when the command is pasted back into a shell
    import shlex

    quoted = report_header("T", "python -m y", ["--variants", "1 round, K 20", "med"], doc)[2]
    assert shlex.split(quoted[len("Command: `"):-1]) == ["python", "-m", "y", "--variants", "1 round, K 20", "med"]
    out = write_lines(tmp_path / "sub" / "r.md", head)
    assert out.read_text() == "\n".join(head) + "\n"
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["r.md"]  # no temporary file left beside it


def test_weight_usage_derangement_has_no_fixed_point():
    from evaluation.studies.weight_usage import derangement

    rng = np.random.default_rng(3)
    for n in (2, 3, 7, 256):
        for _ in range(20):
            perm = derangement(n, rng)
            assert sorted(perm.tolist()) == list(range(n))
            assert np.all(perm != np.arange(n))
    with pytest.raises(ValueError, match="n >= 2"):
        derangement(1, rng)


def test_model_rows_name_their_support_after_an_at_sign():
    from evaluation.adafit_table import model_spec

    assert model_spec("adafit-lite@512") == ("adafit-lite", 512)
    assert model_spec("adafit-lite+smooth@1024") == ("adafit-lite+smooth", 1024)
    assert model_spec("runs/a@b/last.pt") == ("runs/a@b/last.pt", None) and model_spec("adafit-lite") == ("adafit-lite", None)


def test_column_lists_do_not_confuse_no_columns_with_the_none_column():
    from evaluation.adafit_table import _columns

    assert _columns([], 6) == "0 of 6 columns"
    assert _columns(["none", "high"], 6) == "2 of 6 columns (none, high)"


def test_cache_key_of_auto_k_follows_its_rule_and_the_smoothing_settings(monkeypatch):
    import adafit.auto_k
    import adafit.constants
    import adafit.normals
    from evaluation.normals import _method_key

    before = {m: _method_key(m, "auto") for m in ("pca", "jet", "pca+smooth")}
    assert before["pca"] != before["jet"] and before["pca+smooth"].startswith(before["pca"] + "-smooth")
    assert _method_key("pca", 450) == "pca-k450"
    monkeypatch.setitem(adafit.auto_k.AUTO_K_RULE, "pca", ((16, 0.1, 16), (16, float("inf"), 1024)))
    assert _method_key("pca", "auto") != before["pca"] and _method_key("jet", "auto") == before["jet"]
    jet_smoothed = _method_key("jet+smooth", "auto")
    monkeypatch.setattr(adafit.constants, "SMOOTH_NOISE_GATE", 0.3)
    assert _method_key("jet+smooth", "auto") != jet_smoothed


def test_cache_key_of_an_adafit_model_names_its_support_and_rule(monkeypatch):
    """AdaFit's default support is "auto": its key follows the rule; a fixed support is named as it is."""
    import adafit.auto_k
    import adafit.normals
    from evaluation.normals import _method_key

    auto = _method_key("adafit-lite", None)
    assert auto == _method_key("adafit-lite", "auto") and "-kauto-" in auto
    assert _method_key("adafit-lite", 512).endswith("-k512") and _method_key("adafit-lite", 512) != auto
    monkeypatch.setitem(adafit.auto_k.AUTO_K_RULE, "adafit", ((16, float("inf"), 512),))
    assert _method_key("adafit-lite", None) != auto and _method_key("pca", "auto") == _method_key("pca", None)
    monkeypatch.setattr(adafit.normals, "ADAFIT_DEFAULT_K", None)
    assert _method_key("adafit-lite", None) == auto.split("-kauto-")[0]


def test_two_step_threshold_against_a_brute_force_over_every_split():
    """threshold_row's best threshold and mean equal those of trying every way to split the sorted clouds."""
    from evaluation.studies.two_step import threshold_row

    rng = np.random.default_rng(0)
    rows = [{"relative": float(f), "m": {"a": float(ea), "b": float(eb)}}
            for f, ea, eb in zip(rng.random(9), rng.random(9) * 10, rng.random(9) * 10)]
    figs = sorted(r["relative"] for r in rows)
    # split i: the i clouds of lowest figure take "a", the rest "b"
    means = [np.mean([r["m"]["a" if r["relative"] in figs[:i] else "b"] for r in rows]) for i in range(10)]
    i = int(np.argmin(means))
    cells = threshold_row(rows, "m", "a", "b")
    assert cells[:2] == ["a", "b"] and float(cells[3]) == pytest.approx(means[i], abs=0.006)
    t = float(cells[2])
    assert sum(f <= t for f in figs) == i
    assert float(cells[5]) == pytest.approx(means[9], abs=0.006)


def test_averaged_labels_follow_the_surface_whatever_the_labels_signs():
    """The denoise study's smoothed exact field: on a sphere whose labels have random signs, the labels averaged over
    64 neighbours stay within a degree of the exact normals (averaging without aligning the signs would not)."""
    from evaluation.studies.denoise_normals import normal_set
    from tests.conftest import fibonacci_sphere

    pts, nrm = fibonacci_sphere(20_000, rng=np.random.default_rng(0))
    signs = np.where(np.random.default_rng(1).random(len(pts)) < 0.5, -1.0, 1.0)[:, None]
    avg = normal_set("labels averaged", pts, nrm * signs, "unused")
    assert np.allclose(np.linalg.norm(avg, axis=1), 1.0)
    assert angle_errors(avg, nrm).max() < 1.0


def test_surface_variation_of_a_plane_and_a_ball():
    from evaluation.studies.low_noise_gate import surface_variation

    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)]
    np.testing.assert_allclose(surface_variation(plane, plane[:10], 64), 0.0, atol=1e-12)
    ball = rng.uniform(-1, 1, (20000, 3))
    ball = ball[np.linalg.norm(ball, axis=1) < 1]
    v = surface_variation(ball, np.zeros((1, 3)), len(ball))
    assert v[0] == pytest.approx(1 / 3, abs=0.02)  # isotropic: three equal eigenvalues


def test_noise_floor_helpers():
    from evaluation.studies.noise_floor import level_samples, table_rows

    noise = {"low": 0.01, "med": 0.05, "high": 0.1}
    counts = [level_samples(1000, noise, v) for v in ("low", "med", "high")]
    assert counts[0] == 1000 and counts[0] >= counts[1] >= counts[2] > 0  # at most the given count, fewer when wider
    table = {"test": {"table": {"methods": {
        "adafit-lite, smoothed": {"columns": {"low": 1.0}, "average": 5.0},
        "pca (k=auto)": {"columns": {"low": 2.0}, "average": 7.0},
        "jet (k=auto)": {"columns": {"low": 3.0}, "average": 6.0}}}}}
    name, _, best, cols = table_rows(table, "test")
    assert (name, best, cols) == ("adafit-lite, smoothed", "jet (k=auto)", {"low": 3.0})
    with pytest.raises(ValueError, match="classical row"):
        table_rows({"test": {"table": {"methods": {"adafit-lite, smoothed": {}}}}}, "test")
