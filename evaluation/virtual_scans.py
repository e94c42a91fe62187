"""Virtual scans of the test meshes (:mod:`adafit.data.virtual_scan`): orientation and reconstruction
over the visible part, ``python -m evaluation.virtual_scans``.

Each test mesh (the benchmark's normalised, where listed Loop-subdivided, GT mesh) is scanned from one
viewpoint (``single``) and from three (``few``), 320 x 240 rays each, 2 bounding-box diagonals away,
with Gaussian depth noise of 0.1% of the range. Chains compared on the same cloud:

- ``default``: the product's chain (``configs/pipelines.yaml``), told the sensor positions;
- ``default, no viewpoint``: the same chain not told them (exterior / MST orientation);
- ``open3d``: Open3D's PCA normals (k = 30) turned toward each point's sensor, screened Poisson depth 9,
  the 5% lowest-density vertices dropped (the recipe a careful Open3D user runs).

Orientation agreement: share of points whose normal agrees with its face's outward normal. Distances
(units of the mesh's diagonal): truth -> mesh from area samples of the faces some ray hit (the visible
part), mesh -> truth to the whole mesh (exact both ways); RMSE over both. Writes
``results/virtual_scans.{md,json}``.

Besides the table: the default chain's run folder per shape and setting (``outputs/virtual_scans/<setting>/<shape>/``,
:func:`pipelines.reconstruct.write_outputs` with its 3D page; ``--no-runs``: none) and the index page
``results/virtual_scans.html`` linking each row to it (:mod:`evaluation.index_page`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT
from adafit.data.virtual_scan import FEW_VIEWS, SINGLE_VIEW, viewpoints, virtual_scan
from adafit.geometry.support import mesh_support, submesh
from adafit.geometry.surface_distance import point_to_mesh, sample_mesh
from evaluation.normals import machine_line
from evaluation.real_scans import open3d_recipe
from evaluation.reconstruction import markdown_table
from pipelines.cache import StageCache
from pipelines.config import PipelineConfig
from pipelines.reconstruct import run as reconstruct
from pipelines.source import Source
from pipelines.stages import stage_clean

SETTINGS = {"single": SINGLE_VIEW, "few": FEW_VIEWS}
CHAINS = ("default", "default, no viewpoint", "open3d")
DEPTH_NOISE = 0.001


def visible_rmse(rec_v: np.ndarray, rec_f: np.ndarray, gt_v: np.ndarray, gt_f: np.ndarray, visible: np.ndarray, *,
                 samples: int = 100_000) -> dict:
    """Symmetric RMSE / diagonal: visible-truth samples -> mesh and mesh samples -> whole truth."""
    diag = float(np.linalg.norm(gt_v.max(0) - gt_v.min(0)))
    vv, vf, _ = submesh(gt_v, gt_f, visible)
    d_gt = point_to_mesh(sample_mesh(vv, vf, samples, 0), rec_v, rec_f) / diag
    d_rec = point_to_mesh(sample_mesh(rec_v, rec_f, samples, 1), gt_v, gt_f) / diag
    both = np.concatenate([d_gt, d_rec])
    return {"rmse": float(np.sqrt(np.mean(both**2))), "gt_to_rec": float(np.sqrt(np.mean(d_gt**2))),
            "rec_to_gt": float(np.sqrt(np.mean(d_rec**2)))}


def evaluate(name: str, setting: str, cfg: PipelineConfig, cache: StageCache, bench: Benchmark,
             runs: Path | None = None) -> dict:
    mesh = bench.mesh(name)
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
    sensors = viewpoints(v, SETTINGS[setting])
    scan = virtual_scan(v, f, sensors, depth_noise=DEPTH_NOISE, seed=0)
    vp = sensors[0] if len(sensors) == 1 else scan.sensors
    row = {"shape": name, "setting": setting, "points": len(scan.points), "visible_faces": float(scan.visible_faces.mean())}
    for chain in CHAINS:
        t0 = time.perf_counter()
        written = 0.0  # seconds spent writing the run folder, left out of the chain's
        if chain == "open3d":
            clean = stage_clean(cache, scan.points, cfg.clean)
            n, m = open3d_recipe(clean.points, scan.sensors[clean.index])
            agree = float(((n * scan.normals[clean.index]).sum(1) > 0).mean())
            mv, mf = m.vertices, m.faces
            sup = mesh_support(mv, mf, clean.points, spacing=clean.spacing)
        else:
            src = Source(name, "virtual scan", scan.points, scan.normals, viewpoint=None if chain != "default" else vp,
                         viewpoint_from=None if chain != "default" else "scan")
            rec = reconstruct(src, config=cfg, cache=cache)
            agree, mv, mf, sup = rec.report.orientation_agreement, rec.mesh.vertices, rec.mesh.faces, rec.support
            if runs is not None and chain == "default":
                from pipelines.reconstruct import write_outputs

                t1 = time.perf_counter()
                write_outputs(rec, Path(runs) / setting / name)
                written = time.perf_counter() - t1
        row[chain] = {"orientation_agreement": agree, **visible_rmse(mv, mf, v, f, scan.visible_faces),
                      "invented_area": sup.invented_area, "data_coverage": sup.data_coverage,
                      "seconds": round(time.perf_counter() - t0 - written, 1)}
    return row


def write_report(rows: list[dict], path: Path, seconds: float, shapes: list[str]) -> None:
    md = ["# Virtual scans of the test meshes", "",
          f"Command: `python -m evaluation.virtual_scans` ({seconds / 60:.1f} min). Machine: {machine_line()}.", "",
          __doc__.split("\n\n", 1)[1].split("Writes")[0].strip(), ""]
    for setting, views in SETTINGS.items():
        sel = [r for r in rows if r["setting"] == setting]
        if not sel:
            continue
        md += [f"## {setting} view{'s' if setting == 'few' else ''} ({len(views)})", "",
               "Orientation agreement (%) and RMSE over the visible part (/ diagonal):", ""]
        head = ["shape", "points"] + [f"{c}: orient." for c in CHAINS] + [f"{c}: RMSE" for c in CHAINS]
        table = [[r["shape"], str(r["points"])] + [f"{100 * r[c]['orientation_agreement']:.2f}" for c in CHAINS] +
                 [f"{r[c]['rmse']:.5f}" for c in CHAINS] for r in sel]
        mean = ["**mean**", ""] + [f"{100 * np.mean([r[c]['orientation_agreement'] for r in sel]):.2f}" for c in CHAINS] + \
               [f"{np.mean([r[c]['rmse'] for r in sel]):.5f}" for c in CHAINS]
        md += markdown_table(head, table + [mean]) + [""]
        md += ["Invented area / data coverage (%), no ground truth needed:", ""]
        md += markdown_table(["shape"] + list(CHAINS), [[r["shape"]] + [
            f"{100 * r[c]['invented_area']:.2f} / {100 * r[c]['data_coverage']:.2f}" for c in CHAINS] for r in sel]) + [""]
        wins = sum(r["default"]["rmse"] < r["open3d"]["rmse"] for r in sel)
        low = min(r["default"]["orientation_agreement"] for r in sel)
        md += [f"Default chain: RMSE below the Open3D recipe on {wins} of {len(sel)} shapes; lowest orientation "
               f"agreement {100 * low:.2f}%.", ""]
    with atomic_path(path.with_suffix(".md")) as tmp:
        tmp.write_text("\n".join(md))
    with atomic_path(path.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps({"shapes": shapes, "depth_noise": DEPTH_NOISE, "rows": rows}, indent=1))


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m evaluation.virtual_scans", description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", nargs="+", default=None, help="default: the test meshes")
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--config", type=Path, default=PROJECT_ROOT / "configs" / "pipelines.yaml")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="pipeline config overrides")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "results" / "virtual_scans.md")
    ap.add_argument("--runs", type=Path, default=None,
                    help="where the default chain's run folders go (default: outputs/virtual_scans beside --out's folder)")
    ap.add_argument("--no-runs", action="store_true", help="write no run folders")
    args = ap.parse_args(argv)
    runs = None if args.no_runs else (args.runs or args.out.resolve().parent.parent / "outputs" / "virtual_scans")
    bench = Benchmark()
    shapes = args.shapes or bench.names("test")
    cfg = PipelineConfig.from_yaml(args.config).override(args.set)
    cache = StageCache()
    t0 = time.perf_counter()
    rows = []
    for setting in args.settings:
        for name in tqdm(shapes, desc=setting, unit="shape"):
            rows.append(evaluate(name, setting, cfg, cache, bench, runs))
    write_report(rows, args.out, time.perf_counter() - t0, shapes)
    from evaluation.index_page import virtual_scans_index

    virtual_scans_index(rows, args.out.with_suffix(".html"), runs, chains=CHAINS, source=args.out.with_suffix(".md"))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
