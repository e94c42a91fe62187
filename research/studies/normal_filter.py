"""Feature-preserving filtering of estimated normals over a wider support (:func:`adafit.geometry.normal_filter.filter_normals`):
``python -m research.studies.normal_filter --split train --methods adafit-lite pca``.

Each method's normals are first estimated at every point of the benchmark cloud (cached), then filtered at the
scored points for every setting of the grid. Rows: method and filter setting (``-``: unfiltered); columns: the
benchmark variants; values: RMS angle error (°) over the scored points, mean over the split's shapes.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from adafit.cli import cli_main
from adafit.constants import TABLE_COLUMNS
from adafit.data.benchmark import Benchmark
from adafit.data.io import write_lines
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.knn import random_sources
from adafit.geometry.normal_filter import FILTER_MODES, filter_normals
from evaluation.metrics import angle_errors, rms
from evaluation.normals import cached_normals, machine_line
from evaluation.report import report_header


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.normal_filter", description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="train")
    ap.add_argument("--shapes", nargs="+", default=None, help="a subset of the split's shapes")
    ap.add_argument("--methods", nargs="+", default=["adafit-lite", "pca"], help="pca runs with k=auto")
    ap.add_argument("--k", nargs="+", type=int, default=[64, 128, 256, 512])
    ap.add_argument("--sigma", nargs="+", type=float, default=[0.15, 0.25, 0.35, 0.5])
    ap.add_argument("--modes", nargs="+", default=list(FILTER_MODES))
    ap.add_argument("--fractions", nargs="+", type=float, default=[1.0],
                    help="fractions of the cloud whose normals are averaged (random_sources)")
    ap.add_argument("--variants", nargs="+", default=list(TABLE_COLUMNS), choices=TABLE_COLUMNS)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    bench = Benchmark()
    shapes = args.shapes or bench.names(args.split)
    out = args.out or PROJECT_ROOT / "docs" / "studies" / f"normal_filter_{args.split}.md"
    grid = [None] + list(itertools.product(args.modes, args.k, args.sigma, args.fractions))
    t0 = time.perf_counter()
    cells = {(m, g): {v: [] for v in args.variants} for m in args.methods for g in grid}
    for shape in shapes:
        for v in args.variants:
            s = bench.load(shape, v)
            trees = {f: (None, cKDTree(s.points)) if f == 1 else
                     (src := random_sources(len(s.points), f), cKDTree(s.points[src])) for f in args.fractions}
            truth = s.normals[s.test_idx]
            for method in args.methods:
                n = cached_normals(bench, s, method, "auto" if method == "pca" else None, everywhere=True)
                for g in grid:
                    if g is None:
                        est = n[s.test_idx]
                    else:
                        mode, k, sigma, f = g
                        src, tree = trees[f]
                        est = filter_normals(s.points, n, k=k, sigma_angle=sigma, mode=mode, query=s.test_idx,
                                             sources=src, tree=tree)
                    cells[(method, g)][v].append(rms(angle_errors(est, truth)))
            print(f"{shape} {v} done ({(time.perf_counter() - t0) / 60:.1f} min)", file=sys.stderr, flush=True)
    md = report_header("Filtering estimated normals over a wider support", "python -m research.studies.normal_filter",
                       argv, __doc__)
    md += [f"Machine: {machine_line()}; {(time.perf_counter() - t0) / 60:.1f} min.", "",
           f"## {args.split} split ({len(shapes)} shapes: {', '.join(shapes)})", "",
           "| method | mode | k | sigma (rad) | sources | " + " | ".join(args.variants) + " | mean |",
           "|---|---|---|---|---|" + "---|" * (len(args.variants) + 1)]
    for (method, g), row in cells.items():
        means = [float(np.mean(row[v])) for v in args.variants]
        label = "pca, k=auto" if method == "pca" else method
        setting = "| - | - | - | - |" if g is None else f"| {g[0]} | {g[1]} | {g[2]:g} | {g[3]:g} |"
        md.append(f"| {label} {setting} " + " | ".join(f"{x:.2f}" for x in means) + f" | {np.mean(means):.2f} |")
    md.append("")
    print(f"wrote {write_lines(out, md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
