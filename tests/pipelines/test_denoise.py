"""The pipelines end to end on small inputs, and every bad input: one clear line, exit 2, nothing half-written."""

import json

import numpy as np

from adafit.data.io import read_scan, write_cloud
from pipelines.denoise.cli import main as denoise_main
from tests.conftest import fibonacci_sphere, organised_scan


def test_denoise_noisy_sphere_file(tmp_path, sphere_mesh, capsys):
    out = tmp_path / "dn"
    rc = denoise_main(["--shape", str(sphere_mesh), "--points", "20000", "--noise", "0.05", "--methods", "lu:pca",
                       "--k", "64", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((out / "report.json").read_text())["results"]
    assert res["lu:pca"]["mean"] < 0.6 * res["noisy input"]["mean"]


def test_denoise_never_overwrites_its_input(tmp_path, capsys):
    pts, _ = fibonacci_sphere(3000, radius=1.0, rng=np.random.default_rng(0))
    inp = tmp_path / "denoised.ply"
    write_cloud(inp, pts)
    before = inp.read_bytes()
    rc = denoise_main(["--shape", str(inp), "--noise", "0.02", "--methods", "lu:pca", "--k", "16", "--out", str(tmp_path),
                       "--quiet"])
    assert rc == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert inp.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [inp.name]



def test_denoise_a_users_file_adds_no_noise(tmp_path, rng, capsys):
    from pipelines.denoise.cli import main as denoise_main

    path, pts, col = organised_scan(tmp_path, rng)
    out = tmp_path / "dn"
    rc = denoise_main(["--shape", str(path), "--normals", "pca", "--k", "16", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    assert rep["noise_width"] == 0 and rep["distance_mode"] is None
    r = rep["results"]["lu:pca"]
    assert r["moved_mean"] < 0.1 and r["thickness_after"] <= r["thickness_before"] + 1e-9  # a clean plane barely moves
    den = read_scan(out / "denoised.ply")
    assert den.normals is not None and np.array_equal(den.colors, col[~np.isnan(pts).any(1)])
