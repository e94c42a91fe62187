"""The paper-style reconstruction and denoising tables: ``python -m evaluation.reconstruction``.

Rows: the normal source (AdaFit models, pca, jet, open3d, GT normals as the upper bound), each
driving the same chain (``configs/pipelines.yaml``: auto denoise, exterior orientation, screened
Poisson, trim); columns: netsuke, Liberty and every test mesh of the benchmark, at no noise and at
medium noise; values: symmetric surface-distance RMSE / GT diagonal. Then the denoising table
(point-to-surface distance before and after each denoiser, medium noise), the issue's targets
checked, and the points-only distance validated against the exact mesh distance on the test meshes.
Writes ``results/reconstruction.{md,json,png}``, the run folder of the first source's chain for each shape and
noise level (``outputs/reconstruction/<name>/<noise>/<shape>/``: :func:`pipelines.reconstruct.write_outputs`, with
its 3D page; ``--no-runs`` skips them) and the index page ``results/reconstruction.html`` linking each row to its
run's page (:mod:`evaluation.index_page`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from adafit.baselines import cgal_available
from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path, save_figure
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.surface_distance import points_distance
from evaluation.normals import machine_line
from evaluation.report import command_line
from pipelines.cache import StageCache
from pipelines.config import PipelineConfig
from pipelines.denoise import denoise_with, surface_distance
from pipelines.reconstruct import ReconstructResult
from pipelines.reconstruct import run as reconstruct
from pipelines.source import Source, noisy_points, resolve_shape

NOISE_LABEL = {"none": "no noise", "med": "med noise"}


def run_cell(src: Source, noise: str, cfg: PipelineConfig, cache: StageCache, *, seed: int = 0
             ) -> tuple[dict, ReconstructResult]:
    """One reconstruction of ``src`` at ``noise`` with ``cfg``; its scores as a dict and the result."""
    t0 = time.perf_counter()
    rec = reconstruct(src, noise=None if noise == "none" else noise, seed=seed, config=cfg, cache=cache)
    d, r = rec.distance, rec.report
    return {"rmse": d.rmse, "gt_to_rec_rmse": d.gt_to_rec.rmse, "rec_to_gt_rmse": d.rec_to_gt.rmse,
            "coverage": d.coverage, "hausdorff": d.hausdorff, "mode": d.mode, "denoised": r.denoised,
            "thickness_per_diagonal": r.noise["thickness_per_diagonal"], "orientation_agreement": r.orientation_agreement,
            "seconds": round(time.perf_counter() - t0, 1)}, rec


def with_normals(cfg: PipelineConfig, method: str) -> PipelineConfig:
    return cfg.override([f"normals.method={method}"])


def reference_chain(cfg: PipelineConfig) -> PipelineConfig:
    """The issue's reference: PCA (k = 128) + MST orientation + Poisson depth 9, no denoising."""
    return cfg.override(["normals.method=pca", "normals.k=128", "orient.method=mst", "poisson.depth=9", "denoise.mode=never"])


def fmt(v) -> str:
    return "n/a" if v is None else f"{v:.5f}"


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def plot_table(results: dict, sources: list[str], shapes: list[str], noises: list[str], path: Path) -> None:
    """One panel per noise level: RMSE of each source on each shape (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(noises), 1, figsize=(max(8, 0.7 * len(shapes)), 3.2 * len(noises)), dpi=90, squeeze=False)
    width = 0.8 / len(sources)
    for ax, noise in zip(axes[:, 0], noises):
        for i, s in enumerate(sources):
            vals = [results[noise][s].get(sh, {}).get("rmse", np.nan) for sh in shapes]
            ax.bar(np.arange(len(shapes)) + i * width, vals, width, label=s)
        ax.set_xticks(np.arange(len(shapes)) + 0.4 - width / 2, shapes, rotation=45, ha="right", fontsize=8)
        ax.set_ylabel("RMSE / diagonal")
        ax.set_yscale("log")
        ax.set_title(NOISE_LABEL.get(noise, noise), fontsize=10)
    axes[0, 0].legend(fontsize=7, ncol=len(sources))
    fig.tight_layout()
    save_figure(fig, path)


def evaluate_shape(spec: str, sources: list[str], noises: list[str], cfg: PipelineConfig, denoisers: list[str],
                   n_points: int, threads: int | None = None, runs: Path | None = None) -> dict:
    """Every cell of one shape: reconstructions per noise level and source, the denoising row, the
    points-only check (first source, first noise level, benchmark meshes only). With ``runs``, the first source's
    run folder at each noise level is written to ``runs/<noise>/<shape>`` (after its cell is timed)."""
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    src = resolve_shape(spec, n_points=n_points)
    cache = StageCache()
    cells: dict = {n: {} for n in noises}
    validation = None
    for noise in noises:
        for s in sources + (["reference"] if noise == "med" else []):
            if s == "gt" and src.normals is None:
                continue
            c = reference_chain(cfg) if s == "reference" else with_normals(cfg, "reference" if s == "gt" else s)
            try:
                cell, rec = run_cell(src, noise, c, cache)
            except ValueError as exc:  # a failed solve is reported in its cell, never hidden
                cell, rec = {"error": str(exc)}, None
            cells[noise][s] = cell
            if rec is not None and runs is not None and s == sources[0]:
                from pipelines.reconstruct import write_outputs

                write_outputs(rec, Path(runs) / noise / src.name)
            if rec is not None and src.mesh is not None and s == sources[0] and noise == noises[0]:
                pd = points_distance(rec.mesh.vertices, rec.mesh.faces, src.points, n_samples=cfg.eval.samples)
                validation = {"mesh_rmse": rec.distance.rmse, "points_rmse": pd.rmse,
                              "mesh_gt_to_rec": rec.distance.gt_to_rec.rmse, "points_gt_to_rec": pd.gt_to_rec.rmse}
    noisy = noisy_points(src.points, "med", 0)
    before = surface_distance(noisy, src)
    row = {"noisy input": {"mean": float(before.mean()), "rmse": float(np.sqrt(np.mean(before**2)))}}
    for m in denoisers:
        d = surface_distance(denoise_with(m, noisy, cfg, cache)[0], src)
        row[m] = {"mean": float(d.mean()), "rmse": float(np.sqrt(np.mean(d**2)))}
    return {"name": src.name, "cells": cells, "validation": validation, "denoising": row}


@cli_main
def main(argv: list[str] | None = None) -> int:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m evaluation.reconstruction", description=__doc__.splitlines()[0])
    ap.add_argument("--sources", nargs="+", default=["adafit-lite", "pca", "jet", "open3d", "gt"], help="normal sources (rows; gt: the true normals)")
    ap.add_argument("--shapes", nargs="+", default=None, help="default: netsuke, liberty and the test meshes")
    ap.add_argument("--noise", nargs="+", default=["none", "med"], choices=["none", "low", "med", "high"])
    ap.add_argument("--points", type=int, default=100_000, help="points sampled from a mesh given by path")
    ap.add_argument("--samples", type=int, default=None, help="surface samples per distance evaluation (default: config)")
    ap.add_argument("--denoisers", nargs="+", default=None, help="default: lu:<first source>, lu:pca, CGAL's two if present")
    ap.add_argument("--workers", type=int, default=1, help="shapes evaluated in parallel, one thread each")
    ap.add_argument("--config", type=Path, default=PROJECT_ROOT / "configs" / "pipelines.yaml")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "results")
    ap.add_argument("--name", default="reconstruction")
    ap.add_argument("--compare", type=Path, default=None, help="an earlier run's JSON: per-shape ratios of the first source")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="overrides of --config, e.g. denoise.k=30")
    ap.add_argument("--runs", type=Path, default=None,
                    help="where the first source's run folders go (default: outputs/reconstruction/<name> beside --out)")
    ap.add_argument("--no-runs", action="store_true", help="write no run folders (the index page then links none)")
    args = ap.parse_args(argv)
    runs = None if args.no_runs else (args.runs or args.out.resolve().parent / "outputs" / "reconstruction" / args.name)
    t_start = time.perf_counter()
    cfg = PipelineConfig.from_yaml(args.config).override(args.set)
    if args.samples is not None:
        cfg.eval.samples = args.samples
    specs = args.shapes or ["netsuke", "liberty"] + Benchmark().names("test")
    shapes = [resolve_shape(s, n_points=min(args.points, 1000)).name for s in specs]  # fail early on unknown names
    denoisers = args.denoisers or [f"lu:{args.sources[0]}"] + (["lu:pca"] if args.sources[0] != "pca" else []) + (
        ["cgal-jet-smooth", "cgal-bilateral"] if cgal_available() else [])
    jobs = [(spec, args.sources, args.noise, cfg, denoisers, args.points, None, runs) for spec in specs]
    done: dict = {}
    with tqdm(total=len(jobs), unit="shape", miniters=1) as bar:
        if args.workers <= 1:
            for job in jobs:
                bar.set_postfix_str(job[0])
                r = evaluate_shape(*job)
                done[r["name"]] = r
                bar.update(1)
        else:
            import multiprocessing

            # fresh interpreters, not forks of one that has started torch's and Open3D's thread pools
            with ProcessPoolExecutor(max_workers=args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = [pool.submit(evaluate_shape, *job[:6], threads=1, runs=runs) for job in jobs]
                for fut in as_completed(futures):
                    r = fut.result()
                    done[r["name"]] = r
                    bar.set_postfix_str(r["name"])
                    bar.update(1)
    rows = args.sources + ["reference"]
    results = {n: {s: {sh: done[sh]["cells"][n][s] for sh in shapes if s in done[sh]["cells"][n]} for s in rows}
               for n in args.noise}
    validation = {sh: done[sh]["validation"] for sh in shapes if done[sh]["validation"] is not None}
    denoising = {sh: done[sh]["denoising"] for sh in shapes}
    minutes = (time.perf_counter() - t_start) / 60
    md = render_markdown(args, argv, cfg, results, denoising, validation, shapes, denoisers, minutes)
    if args.compare is not None:
        md += comparison_lines(results, args.compare, args.sources[0], shapes)
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / f"{args.name}.md") as tmp:
        tmp.write_text("\n".join(md))
    with atomic_path(args.out / f"{args.name}.json") as tmp:
        tmp.write_text(json.dumps({"machine": machine_line(), "config": cfg.to_dict(), "minutes": round(minutes, 1),
                                   "reconstruction": results, "denoising": denoising, "points_vs_mesh": validation},
                                  indent=1))
    plot_table(results, rows, shapes, args.noise, args.out / f"{args.name}.png")
    from evaluation.index_page import reconstruction_index

    reconstruction_index({"reconstruction": results}, args.out / f"{args.name}.html", runs,
                         source=args.out / f"{args.name}.md", noise_label=NOISE_LABEL)
    print("\n".join(md))
    return 0


def comparison_lines(results: dict, before_path: Path, source: str, shapes: list[str]) -> list[str]:
    """The ``source`` row against the same row of an earlier run's JSON: symmetric RMSE and orientation per shape."""
    before = json.loads(before_path.read_text())["reconstruction"]
    md = [f"## Against `{before_path}` ({source})", "",
          "Symmetric RMSE now / before (ratio) and orientation agreement now / before, per shape. Benchmark meshes "
          "are scored the same way in both; netsuke and Liberty's mesh -> truth direction is now measured to the "
          "reference points' surfels, before to the nearest reference point, so their ratios mix the method and the "
          "metric.", ""]
    for noise, by_source in results.items():
        rows, ratios, fell = [], [], []
        for sh in shapes:
            now, old = by_source.get(source, {}).get(sh), before.get(noise, {}).get(source, {}).get(sh)
            if not now or not old or "rmse" not in now or "rmse" not in old:
                continue
            r = now["rmse"] / old["rmse"]
            a, b = now.get("orientation_agreement"), old.get("orientation_agreement")
            if a is not None and b is not None and a < b - 1e-4:
                fell.append(sh)
            if old["mode"].startswith("mesh"):
                ratios.append(r)
            rows.append([sh, f"{now['rmse']:.5f} / {old['rmse']:.5f} ({r:.3f})",
                         "n/a" if a is None else f"{100 * a:.2f}% / {100 * b:.2f}%"])
        md += [f"### {NOISE_LABEL.get(noise, noise)}", ""] + markdown_table(["shape", "RMSE now / before", "orientation"], rows)
        if ratios:
            md += ["", f"Benchmark meshes: RMSE ratio {min(ratios):.3f}-{max(ratios):.3f} (mean {np.mean(ratios):.3f}); "
                   f"{sum(abs(r - 1) <= 0.02 for r in ratios)} of {len(ratios)} within 2%; orientation agreement lower "
                   f"on {len(fell)} ({', '.join(fell) or 'none'}).", ""]
    return md


def render_markdown(args, argv, cfg, results, denoising, validation, shapes, denoisers, minutes) -> list[str]:
    first = args.sources[0]
    rows_all = args.sources + ["reference"]
    md = ["# Surface reconstruction and denoising against the truth", "",
          f"Command: `{command_line('python -m evaluation.reconstruction', argv)}`  ",
          f"Machine: {machine_line()}  ",
          f"All cells from the same run ({minutes:.0f} min; cached stages reused). Chain: configs/pipelines.yaml "
          f"(denoise {cfg.denoise.mode}, threshold {cfg.denoise.auto_threshold} of the diagonal, {cfg.denoise.rounds} rounds; "
          f"orientation {cfg.orient.method}; Poisson depth {cfg.poisson.depth}, trim {cfg.poisson.trim_quantile} clean / "
          f"{cfg.poisson.noisy_trim_quantile} noisy); classical k = "
          f"{cfg.normals.k}. `reference` = PCA k=128 + MST + Poisson depth 9, no denoising (the issue's baseline).", "",
          "Values: symmetric surface-distance RMSE / GT diagonal. Benchmark meshes: exact point-to-triangle distances "
          "both ways; netsuke and Liberty (no mesh here): reference points -> mesh exact, mesh samples -> the "
          "reference points' surfels. GT normals do not exist for netsuke and Liberty (n/a).", ""]
    for noise in args.noise:
        md += [f"## Reconstruction, {NOISE_LABEL.get(noise, noise)}", ""]
        body = []
        for s in rows_all:
            cells = results[noise][s]
            if not cells:
                continue
            vals = [cells.get(sh, {}).get("rmse") for sh in shapes]
            best = [min((results[noise][r].get(sh, {}).get("rmse", np.inf) for r in rows_all if r != "gt"), default=None)
                    for sh in shapes]
            body.append([s] + [("**" + fmt(v) + "**") if v is not None and v == b else fmt(v) for v, b in zip(vals, best)])
        md += markdown_table(["normals"] + shapes, body) + [""]
        wins = {o: [sh for sh in shapes if _lt(results[noise], first, o, sh)] for o in ("pca", "jet", "open3d") if o in args.sources}
        for o, w in wins.items():
            md.append(f"- {first} below {o} on {len(w)} of {len(shapes)} shapes ({', '.join(w) or 'none'})")
        agree = [(sh, results[noise][first][sh].get("orientation_agreement")) for sh in shapes if sh in results[noise][first]]
        agree = [(sh, a) for sh, a in agree if a is not None]
        if agree:
            md.append(f"- orientation without GT ({cfg.orient.method}, {first} normals) agrees with GT on: "
                      + ", ".join(f"{sh} {100 * a:.2f}%" for sh, a in agree))
        md.append("")
    if "med" in args.noise and "netsuke" in shapes:
        a = results["med"][first].get("netsuke", {}).get("gt_to_rec_rmse")
        r = results["med"]["reference"].get("netsuke", {}).get("gt_to_rec_rmse")
        if a is not None and r is not None:
            md += [f"**netsuke, med noise, points -> mesh RMSE**: {first} chain {a:.5f} against the reference {r:.5f}: "
                   f"{100 * (1 - a / r):.0f}% closer (target >= 20%, aim 30%).", ""]
    md += ["## Denoising, med noise", "", "Mean point-to-surface distance / diagonal (exact to the GT mesh; netsuke and "
           f"Liberty: to the nearest clean point). Lu et al. update: {cfg.denoise.rounds} rounds x "
           f"{cfg.denoise.iterations} iterations, K = {cfg.denoise.k}.", ""]
    cols = ["noisy input"] + denoisers
    body = [[sh] + [f"{denoising[sh][c]['mean']:.5f}" for c in cols] for sh in shapes]
    md += markdown_table(["shape"] + cols, body) + [""]
    for m in denoisers:
        cut = [1 - denoising[sh][m]["mean"] / denoising[sh]["noisy input"]["mean"] for sh in shapes]
        md.append(f"- {m}: mean distance cut by {100 * np.mean(cut):.0f}% on average (min {100 * min(cut):.0f}%)")
    if len(denoisers) > 1:
        a, b = denoisers[0], "lu:pca"
        if b in denoisers and a != b:
            w = [sh for sh in shapes if denoising[sh][a]["mean"] < denoising[sh][b]["mean"]]
            md.append(f"- {a} below {b} on {len(w)} of {len(shapes)} shapes")
    if validation:
        rel = {sh: v["points_rmse"] / v["mesh_rmse"] - 1 for sh, v in validation.items()}
        rel_gt = {sh: v["points_gt_to_rec"] / v["mesh_gt_to_rec"] - 1 for sh, v in validation.items()}
        md += ["", "## Points-only distance against the exact mesh distance", "",
               f"The same meshes ({first}, {NOISE_LABEL.get(args.noise[0], args.noise[0])}) scored both ways, with the "
               "clean input points (the benchmark's 100k, or `--points` samples of a mesh file) standing in for the GT mesh. "
               "truth -> mesh: GT mesh samples (mesh mode) or the reference points (points mode), both exact "
               "point-to-triangle distances; symmetric RMSE: adds mesh -> truth, exact in mesh mode, to the reference "
               "points' surfels in points mode.", ""]
        md += markdown_table(["shape", "truth -> mesh, mesh", "truth -> mesh, points", "difference", "symmetric, mesh",
                              "symmetric, points", "difference"],
                             [[sh, f"{v['mesh_gt_to_rec']:.5f}", f"{v['points_gt_to_rec']:.5f}", f"{100 * rel_gt[sh]:+.1f}%",
                               f"{v['mesh_rmse']:.5f}", f"{v['points_rmse']:.5f}", f"{100 * rel[sh]:+.1f}%"]
                              for sh, v in validation.items()])
        md += ["", f"truth -> mesh, points over mesh mode: median {100 * np.median(list(rel_gt.values())):+.1f}%, range "
               f"{100 * min(rel_gt.values()):+.1f}% to {100 * max(rel_gt.values()):+.1f}%. Symmetric RMSE: median "
               f"{100 * np.median(list(rel.values())):+.1f}%: a surfel (a flat disc of its 8th-neighbour radius) leaves out "
               "the sampling spacing, but not the surface's bend across the disc nor the gaps between discs on thin or "
               "sharp parts, and these count where the true errors are as small as here, so the two symmetric figures "
               "may differ either way and the truth -> mesh direction is the comparable one. That direction reads lower "
               "in points mode because the reference points are the very samples the clean reconstruction was fitted "
               "to; fresh GT samples lie between them."]
    return md + ["", f"![RMSE per shape]({args.name}.png)", ""]


def _lt(table: dict, a: str, b: str, shape: str) -> bool:
    x, y = table[a].get(shape, {}).get("rmse"), table[b].get(shape, {}).get("rmse")
    return x is not None and y is not None and x < y


if __name__ == "__main__":
    sys.exit(main())
