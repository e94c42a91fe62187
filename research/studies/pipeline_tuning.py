"""How the pipeline defaults were chosen, on the benchmark's train split:
``python -m research.studies.pipeline_tuning [--normals pca] [--shapes ...]``.

Each variant is ``configs/pipelines.yaml`` with a few overrides; every variant reconstructs every
chosen train shape at each noise level with the same normal source, and the tables give the
symmetric and the one-way surface-distance RMSEs / diagonal averaged over the shapes
(and the number of shapes on which the variant is the best). Also lists the noise estimate that drives ``denoise.mode: auto``.
Writes ``research/reports/pipeline_tuning.{md,json}``.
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
from evaluation.normals import machine_line
from evaluation.reconstruction import markdown_table, run_cell
from evaluation.report import command_line
from pipelines.cache import StageCache
from pipelines.config import PipelineConfig
from pipelines.source import resolve_shape

#: label -> (overrides of configs/pipelines.yaml, noise levels it runs at); the normal source is --normals.
#: Every variant sets its trim for clean and noisy clouds alike (0.02 unless its label says otherwise),
#: and its denoising rounds and K as its label says (K = 15, Lu et al.'s, where it says none).
VARIANTS = {
    "no denoise": (["denoise.mode=never"], ("none", "low", "med")),
    "denoise 2 rounds": (["denoise.mode=always", "denoise.k=15", "denoise.rounds=2"], ("none", "low", "med")),
    "denoise 1 round": (["denoise.mode=always", "denoise.k=15", "denoise.rounds=1"], ("med",)),
    "denoise 3 rounds": (["denoise.mode=always", "denoise.k=15", "denoise.rounds=3"], ("med",)),
    "no denoise, depth 10": (["denoise.mode=never", "poisson.depth=10"], ("none",)),
    "no denoise, no trim": (["denoise.mode=never", "trim=0.0"], ("none",)),
    "2 rounds, depth 8": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=15", "poisson.depth=8"], ("med",)),
    "2 rounds, depth 10": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=15", "poisson.depth=10"], ("med",)),
    "2 rounds, no trim": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=15", "trim=0.0"], ("med",)),
    "2 rounds, trim 0.05": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=15", "trim=0.05"], ("med",)),
    "2 rounds, point weight 1": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=15", "poisson.point_weight=1"], ("med",)),
    "2 rounds, point weight 10": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=15", "poisson.point_weight=10"], ("med",)),
    "2 rounds, K 30": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=30"], ("med",)),
    "2 rounds, K 20": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=20"], ("med",)),
    "2 rounds, T 30": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=15", "denoise.iterations=30"], ("med",)),
    "2 rounds, T 8": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=15", "denoise.iterations=8"], ("med",)),
    "2 rounds, K 15 / 30 feature-safe": (["denoise.mode=always", "denoise.rounds=2", "denoise.k=15", "denoise.k_wide=30"], ("med",)),
    "1 round, K 20": (["denoise.mode=always", "denoise.k=20", "denoise.rounds=1"], ("med",)),
}


def variant_overrides(label: str) -> list[str]:
    """The variant's overrides, with ``trim=q`` (default 0.02) applied to clean and noisy clouds alike."""
    over = VARIANTS[label][0]
    trim = next((o.split("=", 1)[1] for o in over if o.startswith("trim=")), "0.02")
    return [o for o in over if not o.startswith("trim=")] + [f"poisson.trim_quantile={trim}", f"poisson.noisy_trim_quantile={trim}"]


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m research.studies.pipeline_tuning", description=__doc__.splitlines()[0])
    ap.add_argument("--normals", default="pca", help="normal source of every variant")
    ap.add_argument("--shapes", nargs="+", default=None, help="train shapes (default: the whole train split)")
    ap.add_argument("--noise", nargs="+", default=["none", "low", "med"], choices=["none", "low", "med", "high"])
    ap.add_argument("--samples", type=int, default=100_000, help="surface samples of each distance evaluation")
    ap.add_argument("--variants", nargs="+", default=None, help=f"some of: {', '.join(VARIANTS)}")
    ap.add_argument("--config", type=Path, default=PROJECT_ROOT / "configs" / "pipelines.yaml")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies")
    ap.add_argument("--name", default="pipeline_tuning")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="overrides of --config under every variant, e.g. orient.min_grid_agreement=0")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    base = PipelineConfig.from_yaml(args.config).override([f"normals.method={args.normals}", f"eval.samples={args.samples}", *args.set])
    train = Benchmark().names("train")
    shapes = args.shapes or train
    bad = [s for s in shapes if s not in train]
    if bad:
        raise ValueError(f"--shapes: expected train shapes ({', '.join(train)}), got {', '.join(bad)}")
    labels = args.variants or list(VARIANTS)
    unknown = [v for v in labels if v not in VARIANTS]
    if unknown:
        raise ValueError(f"--variants: unknown {unknown}; expected some of {list(VARIANTS)}")
    cfgs = {v: base.override(variant_overrides(v)) for v in labels}
    cache = StageCache()
    cells: dict = {n: {v: {} for v in labels if n in VARIANTS[v][1]} for n in args.noise}
    thickness: dict = {n: {} for n in args.noise}
    bar = tqdm(total=len(shapes) * sum(len(c) for c in cells.values()), unit="run", miniters=1)
    for shape in shapes:
        src = resolve_shape(shape)
        for noise in args.noise:
            for v in cells[noise]:
                bar.set_postfix_str(f"{shape} {noise} {v}")
                cells[noise][v][shape] = run_cell(src, noise, cfgs[v], cache)[0]
                thickness[noise][shape] = cells[noise][v][shape]["thickness_per_diagonal"]  # the same cloud for every variant
                bar.update(1)
    bar.close()
    minutes = (time.perf_counter() - t0) / 60
    md = ["# Pipeline defaults, tuned on the train split", "",
          f"Command: `{command_line('python -m research.studies.pipeline_tuning', argv)}`  ",
          f"Machine: {machine_line()}  ",
          f"One run, {minutes:.0f} min. Normals: {args.normals} (k = {base.normals.k} where classical), re-estimated after "
          f"each denoising round; orientation {base.orient.method}. Shapes ({len(shapes)}): {', '.join(shapes)}.", "",
          "Values: surface-distance RMSE / diagonal (exact, mesh to mesh), mean over the shapes; in brackets the "
          "number of shapes on which the variant is the best of the table. Symmetric (the reports' headline):", ""]

    def table(metric: str) -> list[str]:
        body = []
        for v in labels:
            row = [v]
            for n in args.noise:
                if v not in cells[n]:
                    row.append("")
                    continue
                vals = [cells[n][v][s][metric] for s in shapes]
                wins = sum(cells[n][v][s][metric] == min(cells[n][u][s][metric] for u in cells[n]) for s in shapes)
                row.append(f"{np.mean(vals):.5f} ({wins})")
            body.append(row)
        return markdown_table(["variant"] + [f"{n} noise" for n in args.noise], body)

    md += table("rmse")
    md += ["", "Truth -> reconstruction only (the direction of the netsuke target; it does not see spurious surface):", ""]
    md += table("gt_to_rec_rmse")
    md += ["", "Reconstruction -> truth only (spurious surface and residual bumps):", ""]
    md += table("rec_to_gt_rmse")
    md += ["", "Neighbourhood thickness / bounding-box diagonal (k = 16; `denoise.mode: auto` denoises above "
           f"{base.denoise.auto_threshold}):", ""]
    md += markdown_table(["noise", "min", "median", "max"], [
        [n, f"{min(t.values()):.5f}", f"{np.median(list(t.values())):.5f}", f"{max(t.values()):.5f}"] for n, t in thickness.items() if t])
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / f"{args.name}.md") as tmp:
        tmp.write_text("\n".join(md + [""]))
    with atomic_path(args.out / f"{args.name}.json") as tmp:
        tmp.write_text(json.dumps({"machine": machine_line(), "normals": args.normals, "variants": {v: variant_overrides(v) for v in labels},
                                   "cells": cells, "thickness_per_diagonal": thickness, "minutes": round(minutes, 1)}, indent=1))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
