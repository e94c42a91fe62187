"""Whether ``smooth="auto"`` should filter over a wider support on the noisiest clouds:
``python -m research.studies.smooth_wide [--split train]``.

For every noisy cloud of the split (``--variants``, default medium and high noise), the method's normals are
estimated at every point (cached) and filtered at the scored points as ``smooth="auto"`` does
(:func:`adafit.geometry.normal_filter.filter_normals`, ``SMOOTH_K`` neighbours, ``SMOOTH_SIGMA``), their
neighbours drawn from each fraction of the cloud of the grid (:func:`adafit.geometry.knn.random_sources`).
Beside each cloud's 256-neighbour noise figure (:func:`adafit.normals.smoothing_figures`): the RMS angle error (°)
per fraction, and for all points against each smaller fraction the threshold on the figure above which the
smaller one does best. On train the gain was too small to adopt (research/experiments.md, 2026-12-17, session 17).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from adafit.cli import cli_main
from adafit.constants import SMOOTH_K, SMOOTH_SIGMA, TABLE_COLUMNS
from adafit.data.benchmark import Benchmark
from adafit.data.io import write_lines
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.knn import random_sources
from adafit.geometry.normal_filter import filter_normals
from adafit.normals import smoothing_figures
from evaluation.metrics import angle_errors, rms
from evaluation.normals import cached_normals, machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import report_header
from research.studies.two_step import threshold_row


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.smooth_wide", description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="train")
    ap.add_argument("--methods", nargs="+", default=["adafit-lite"], help="pca runs with k=auto")
    ap.add_argument("--variants", nargs="+", default=["med", "high"], choices=TABLE_COLUMNS)
    ap.add_argument("--fractions", nargs="+", type=float, default=[1.0, 0.5, 0.25, 0.125])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    bench = Benchmark()
    out = args.out or PROJECT_ROOT / "docs" / "studies" / f"smooth_wide_{args.split}.md"
    t0 = time.perf_counter()
    rows = []
    for shape in bench.names(args.split):
        for v in args.variants:
            s = bench.load(shape, v)
            truth = s.normals[s.test_idx]
            row = {"shape": shape, "variant": v, "relative": smoothing_figures(s.points)[0]}
            sources = {f: None if f >= 1 else random_sources(len(s.points), f) for f in args.fractions}
            trees = {f: cKDTree(s.points if src is None else s.points[src]) for f, src in sources.items()}
            for method in args.methods:
                n = cached_normals(bench, s, method, "auto" if method == "pca" else None, everywhere=True)
                row[method] = {}
                for f in args.fractions:
                    src, tree = sources[f], trees[f]
                    est = filter_normals(s.points, n, k=SMOOTH_K, sigma_angle=SMOOTH_SIGMA, query=s.test_idx,
                                         sources=src, tree=tree)
                    row[method][f"{f:g}"] = rms(angle_errors(est, truth))
            rows.append(row)
            print(f"{shape} {v} done ({(time.perf_counter() - t0) / 60:.1f} min)", file=sys.stderr, flush=True)
    md = report_header("A wider filter for smooth=\"auto\"", "python -m research.studies.smooth_wide", argv, __doc__)
    md += [f"Machine: {machine_line()}; {(time.perf_counter() - t0) / 60:.1f} min.", "",
           f"## {args.split} split ({len(rows)} clouds)", ""]
    fr = [f"{f:g}" for f in args.fractions]
    for method in args.methods:
        label = "pca, k=auto" if method == "pca" else method
        md += [f"### {label}", "", "Mean over the clouds of each variant:", ""]
        table = []
        for v in args.variants:
            sel = [r for r in rows if r["variant"] == v]
            figs = [r["relative"] for r in sel]
            table.append([v, f"{min(figs):.3f}-{max(figs):.3f}"] + [f"{np.mean([r[method][f] for r in sel]):.2f}" for f in fr])
        md += markdown_table(["variant", "figure at 256"] + [f"sources {f}" for f in fr], table)
        md += ["", "Per cloud:", ""]
        md += markdown_table(["cloud", "figure at 256"] + [f"sources {f}" for f in fr],
                             [[f"{r['shape']}/{r['variant']}", f"{r['relative']:.3f}"]
                              + [f"{r[method][f]:.2f}" for f in fr] for r in sorted(rows, key=lambda r: r["relative"])])
        md += ["", "Two-step rules: clouds whose figure is at most T filtered over the first fraction, the others over "
               "the second; the best T and the range of T within 0.05° of it:", ""]
        md += markdown_table(["first", "second", "best T", "mean there", "T within 0.05°", "all first"],
                             [threshold_row(rows, method, fr[0], f) for f in fr[1:]])
        md.append("")
    print(f"wrote {write_lines(out, md)}")
    write_lines(out.with_suffix(".json"), [json.dumps(rows, indent=1)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
