"""The pipelines end to end on small inputs, and every bad input: one clear line, exit 2, nothing half-written."""

import json

import numpy as np
import pytest

from pipelines.config import PipelineConfig


def test_reconstruction_table_on_a_mesh_file(tmp_path, sphere_mesh, capsys):
    import yaml

    from evaluation.reconstruction import main as table_main

    cfg = tmp_path / "fast.yaml"
    cfg.write_text(yaml.safe_dump(PipelineConfig().override(
        ["normals.k=16", "poisson.depth=6", "eval.samples=20000", "denoise.rounds=1"]).to_dict()))
    out = tmp_path / "res"
    rc = table_main(["--shapes", str(sphere_mesh), "--points", "20000", "--sources", "pca", "gt", "--noise", "none", "med",
                     "--denoisers", "lu:pca", "--config", str(cfg), "--out", str(out), "--workers", "2"])
    assert rc == 0, capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["reconstruction.html", "reconstruction.json", "reconstruction.md",
                                                     "reconstruction.png"]
    res = json.loads((out / "reconstruction.json").read_text())
    cells = res["reconstruction"]
    assert cells["none"]["gt"]["ball"]["rmse"] < 0.005
    assert cells["med"]["pca"]["ball"]["denoised"] and not cells["none"]["pca"]["ball"]["denoised"]
    assert cells["med"]["reference"]["ball"]["rmse"] < 0.02
    assert not cells["none"]["reference"]  # the reference chain is the medium-noise baseline only
    den = res["denoising"]["ball"]
    assert den["lu:pca"]["mean"] < den["noisy input"]["mean"]
    v = res["points_vs_mesh"]["ball"]  # 20k clean points standing in for the sphere
    assert v["points_gt_to_rec"] == pytest.approx(v["mesh_gt_to_rec"], rel=0.1)  # exact both: other samples only
    # Surfel distances leave out the sampling spacing (sqrt(area / n) / diagonal, 0.0072 here): the nearest-point
    # distance would add about 0.4 of it (0.0029 against a true 0.00009); what surfels leave is second order in it.
    spacing = np.sqrt(4 * np.pi * 3.0**2 / 20000) / (2 * 3.0 * np.sqrt(3))
    assert abs(v["points_rmse"] - v["mesh_rmse"]) < 0.02 * spacing
