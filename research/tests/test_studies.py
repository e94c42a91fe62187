"""Tests of the study code in research/ (moved from the product tests)."""

import numpy as np
import pytest

from evaluation.metrics import angle_errors
from tests.conftest import box_surface


def test_decided_by_step_matches_a_naive_walk_over_the_probe_pairs(rng):
    """research.studies.probe_reliability: the step that decides a point is the first whose own pair tells the sides apart."""
    from adafit.geometry.orientation import grid_exterior_votes
    from research.studies.probe_reliability import decided_by_step

    plate, n_plate = box_surface((0, 0, 0), (30, 30, 2), 2, rng)
    block, n_block = box_surface((-5, -5, 4), (35, 35, 20), 2, rng)
    pts, nrm = np.concatenate([plate, block]), np.concatenate([n_plate, n_block])
    steps = (1.5, 2.5, 4.0)
    decided, votes = decided_by_step(pts, nrm, steps, factors=(1.0, 2.0))
    single = np.stack([grid_exterior_votes(pts, nrm, (1.0, 2.0), probe_steps=(t,)) for t in steps], 1)  # each pair alone
    for g in range(2):
        for i in range(len(pts)):
            first = next((k for k in range(len(steps)) if single[g, k, i] != 0), None)
            assert decided[g, :, i].tolist() == [k == first for k in range(len(steps))]
            if first is not None:
                assert votes[g, first, i] == single[g, first, i]
    assert decided.any(axis=(0, 2)).all()  # every step decides some point here


def test_pipeline_tuning_rejects_a_bad_override(tmp_path, capsys):
    from research.studies.pipeline_tuning import main as tuning_main

    rc = tuning_main(["--shapes", "torus", "--noise", "none", "--variants", "no denoise", "--out", str(tmp_path),
                      "--set", "orient.min_grid_agreemnt=0"])
    assert rc == 2 and "unknown setting 'orient.min_grid_agreemnt'" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_report_header_and_write_lines(tmp_path):
    """A report starts with its title, the exact command and the docstring's body up to its Writes sentence."""
    from adafit.data.io import write_lines
    from evaluation.report import report_header

    doc = "One line.\n\nWhat it measures, over two\nlines. Writes ``x.md``."
    head = report_header("Title", "python -m research.studies.x", ["--split", "val"], doc)
    assert head == ["# Title", "", "Command: `python -m research.studies.x --split val`", "",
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
    from research.studies.weight_usage import derangement

    rng = np.random.default_rng(3)
    for n in (2, 3, 7, 256):
        for _ in range(20):
            perm = derangement(n, rng)
            assert sorted(perm.tolist()) == list(range(n))
            assert np.all(perm != np.arange(n))
    with pytest.raises(ValueError, match="n >= 2"):
        derangement(1, rng)


def test_two_step_threshold_against_a_brute_force_over_every_split():
    """threshold_row's best threshold and mean equal those of trying every way to split the sorted clouds."""
    from research.studies.two_step import threshold_row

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
    from research.studies.denoise_normals import normal_set
    from tests.conftest import fibonacci_sphere

    pts, nrm = fibonacci_sphere(20_000, rng=np.random.default_rng(0))
    signs = np.where(np.random.default_rng(1).random(len(pts)) < 0.5, -1.0, 1.0)[:, None]
    avg = normal_set("labels averaged", pts, nrm * signs, "unused")
    assert np.allclose(np.linalg.norm(avg, axis=1), 1.0)
    assert angle_errors(avg, nrm).max() < 1.0


def test_surface_variation_of_a_plane_and_a_ball():
    from research.studies.low_noise_gate import surface_variation

    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)]
    np.testing.assert_allclose(surface_variation(plane, plane[:10], 64), 0.0, atol=1e-12)
    ball = rng.uniform(-1, 1, (20000, 3))
    ball = ball[np.linalg.norm(ball, axis=1) < 1]
    v = surface_variation(ball, np.zeros((1, 3)), len(ball))
    assert v[0] == pytest.approx(1 / 3, abs=0.02)  # isotropic: three equal eigenvalues


def test_noise_floor_helpers():
    from research.studies.noise_floor import level_samples, table_rows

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


def test_error_tail_cli_bad_input(tmp_path, capsys):
    from research.studies.error_tail import main as tail_main

    for args, msg in (
        (["--threshold", "95"], "degrees in [0, 90)"),
        (["--models", "jet"], "jet:K"),
        (["--models", "adafit-lite:5"], "goes with a classical method"),
    ):
        rc = tail_main(args + ["--out", str(tmp_path)])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and err.startswith("error:") and msg in err and len(err.splitlines()) == 1, err
    assert not list(tmp_path.iterdir())
