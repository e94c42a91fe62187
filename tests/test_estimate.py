"""The command-line tools: one clear error line and a non-zero exit for bad input, outputs written."""

import numpy as np

from adafit.data.io import read_cloud, write_cloud
from adafit.estimate import main as estimate_main
from evaluation.normals import main as evaluate_main
from tests.conftest import fibonacci_sphere


def test_estimate_cli_writes_normals(tmp_path, capsys):
    pts, nrm = fibonacci_sphere(500)
    write_cloud(tmp_path / "s.ply", pts)
    rc = estimate_main([str(tmp_path / "s.ply"), "--method", "jet", "--k", "20", "--quiet"])
    assert rc == 0
    _p2, n2 = read_cloud(tmp_path / "s_normals.ply")
    assert np.abs((n2 * nrm).sum(1)).min() > 0.999


def test_estimate_cli_bad_input(tmp_path, capsys):
    for args, msg in (
        ([str(tmp_path / "missing.xyz")], "no such file"),
        ([str(tmp_path / "s.ply"), "--method", "pca", "--k", "900"], "at least 900 points"),
        ([str(tmp_path / "s.ply"), "--method", "what"], "unknown normal estimator"),
        ([str(tmp_path / "s.ply"), "--out", str(tmp_path / "s.ply")], "other than the input"),
    ):
        write_cloud(tmp_path / "s.ply", fibonacci_sphere(500)[0])
        rc = estimate_main(args + ["--quiet"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and err.startswith("error:") and msg in err and len(err.splitlines()) == 1, err


def test_evaluate_cli_bad_shape(capsys, shared_root):
    rc = evaluate_main(["--method", "pca", "--shapes", "armadillo", "--split", "test", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "in the train split" in err




def test_cli_exit_status_and_version(tmp_path, capsys):
    """Usage errors and bad input exit 2, failures while running exit 1, each as one line; --version names the package."""
    import pytest

    from adafit import __version__
    from adafit.cli import cli_main, k_argument
    from pipelines.reconstruct.cli import main as reconstruct_main

    @cli_main
    def failing(argv):
        raise RuntimeError("poisson: solver diverged")

    assert failing([]) == 1
    err = capsys.readouterr().err.strip()
    assert err == "failed: RuntimeError: poisson: solver diverged"
    with pytest.raises(SystemExit) as stop:
        reconstruct_main(["--version"])
    assert stop.value.code == 0 and __version__ in capsys.readouterr().out
    write_cloud(tmp_path / "x.ply", fibonacci_sphere(500)[0])
    assert estimate_main([str(tmp_path / "x.ply"), "--k", "zero"]) == 2
    assert "error: --k (setting normals.k): expected an integer >= 3, auto" in capsys.readouterr().err
    assert k_argument("auto") == "auto" and k_argument("24") == 24


def test_estimate_cli_auto_k(tmp_path):
    pts, nrm = fibonacci_sphere(2000)
    write_cloud(tmp_path / "s.ply", pts)
    assert estimate_main([str(tmp_path / "s.ply"), "--method", "pca", "--k", "auto", "--quiet"]) == 0
    _p, n = read_cloud(tmp_path / "s_normals.ply")
    assert np.abs((n * nrm).sum(1)).min() > 0.99


def test_estimate_cli_smooth_choices(tmp_path):
    pts, nrm = fibonacci_sphere(3000)
    noisy = pts + np.random.default_rng(0).normal(scale=0.03, size=pts.shape)
    write_cloud(tmp_path / "s.ply", noisy)
    errors = {}
    for choice in ("never", "always"):
        out = tmp_path / f"{choice}.ply"
        assert estimate_main([str(tmp_path / "s.ply"), "--method", "pca", "--k", "16", "--smooth", choice,
                              "--out", str(out), "--quiet"]) == 0
        n = read_cloud(out)[1]
        errors[choice] = np.sqrt(np.mean(np.arccos(np.clip(np.abs((n * nrm).sum(1)), 0, 1)) ** 2))
    assert errors["always"] < 0.7 * errors["never"]


def test_estimate_cli_adafit_support_below_the_patch_is_one_clear_error(tmp_path, capsys):
    write_cloud(tmp_path / "s.ply", fibonacci_sphere(2000)[0])
    out = tmp_path / "n.ply"
    rc = estimate_main([str(tmp_path / "s.ply"), "--method", "adafit-lite", "--k", "100", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error:") and "support: expected" in err and "(512)" in err, err
    assert len(err.splitlines()) == 1 and not out.exists()


def test_estimate_cli_cleans_a_raw_scan_and_no_clean_is_strict(tmp_path, capsys):
    from adafit.data.pcd import write_pcd

    pts, nrm = fibonacci_sphere(2000)
    raw = np.concatenate([pts, pts[:300], np.full((50, 3), np.nan)])  # duplicates and NaN rows, as scanners write
    write_pcd(tmp_path / "raw.pcd", raw)
    out = tmp_path / "n.ply"
    assert estimate_main([str(tmp_path / "raw.pcd"), "--method", "pca", "--k", "16", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "cleaning: 2350 rows, removed 50 non finite, 300 duplicates; 2000 points kept" in err
    p, n = read_cloud(out)
    assert len(p) == 2000 and np.isfinite(p).all()
    assert np.abs((n * nrm).sum(1)).min() > 0.99  # the kept rows are the first 2000, in order
    rc = estimate_main([str(tmp_path / "raw.pcd"), "--method", "pca", "--k", "16", "--out", str(tmp_path / "m.ply"),
                        "--no-clean", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error:") and "clean_cloud" in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "m.ply").exists()
