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
    assert "-k512-" in _method_key("adafit-lite", 512) and _method_key("adafit-lite", 512) != auto
    # the gate is named too: gated normals never reuse the network's everywhere
    assert _method_key("adafit-lite", None).endswith("-gatenever")
    assert _method_key("adafit-lite+gated", None) != auto and "-gatez3-" in _method_key("adafit-lite+gated", None)
    monkeypatch.setitem(adafit.auto_k.AUTO_K_RULE, "adafit", ((16, float("inf"), 512),))
    assert _method_key("adafit-lite", None) != auto and _method_key("pca", "auto") == _method_key("pca", None)
    monkeypatch.setitem(adafit.normals.DEFAULT_K, "adafit", 512)
    assert _method_key("adafit-lite", None) == _method_key("adafit-lite", 512)








