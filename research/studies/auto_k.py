"""How ``k="auto"`` was chosen: the classical methods' error against k and the cloud's measured noise,
``python -m research.studies.auto_k [--split train]``.

For every cloud of the split (all six variants, or ``--variants``) and each k of a grid, the RMS angle error of
PCA and jet at the 5,000 test points, beside the noise test's scale-free figure (``estimate_noise(points,
k=m).relative``: median thickness of m-neighbourhoods over their radius, m = ``--figure-k``). Writes
``research/reports/auto_k.{md,json}`` (or ``--out``): the best k per cloud against its noise figure, and for each pair
of neighbouring k of the grid the threshold on the figure below which the smaller k does best. That is what
:data:`adafit.auto_k.AUTO_K_RULE` is read from.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.constants import TABLE_COLUMNS
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.noise import estimate_noise
from evaluation.metrics import angle_errors, rms
from evaluation.normals import cached_normals, machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line
from research.studies.two_step import threshold_row

K_GRID = (16, 32, 64, 128, 256, 512)


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m research.studies.auto_k", description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="train", choices=("train", "extra_train"))
    ap.add_argument("--methods", nargs="+", default=["pca", "jet"])
    ap.add_argument("--ks", nargs="+", type=int, default=list(K_GRID))
    ap.add_argument("--variants", nargs="+", default=list(TABLE_COLUMNS), choices=TABLE_COLUMNS)
    ap.add_argument("--figure-k", type=int, default=16, help="neighbours of the noise figure")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies" / "auto_k.md")
    args = ap.parse_args(argv)
    bench = Benchmark()
    shapes = bench.names(args.split)
    t0 = time.perf_counter()
    rows = []
    for shape in tqdm(shapes, unit="shape"):
        for v in args.variants:
            s = bench.load(shape, v)
            est = estimate_noise(s.points, k=args.figure_k)
            gt = s.normals[s.test_idx]
            row = {"shape": shape, "variant": v, "relative": est.relative,
                   "thickness_per_diagonal": est.thickness_per_diagonal}
            for m in args.methods:
                row[m] = {str(k): rms(angle_errors(cached_normals(bench, s, m, k), gt)) for k in args.ks}
            rows.append(row)
    command = command_line("python -m research.studies.auto_k", argv)
    md = [f"# Choosing k from the measured noise ({args.split} split)", "",
          f"Command: `{command}` ({(time.perf_counter() - t0) / 60:.1f} min). Machine: {machine_line()}.", "",
          f"Per benchmark variant: the range of the noise figure (`estimate_noise(points, k={args.figure_k}).relative`) "
          "over the split's shapes, and each method's mean RMS angle error (°) at each k; **bold** the best k.", ""]
    for m in args.methods:
        table = []
        for v in args.variants:
            sel = [r for r in rows if r["variant"] == v]
            means = [np.mean([r[m][str(k)] for r in sel]) for k in args.ks]
            best = int(np.argmin(means))
            rel = [r["relative"] for r in sel]
            table.append([v, f"{min(rel):.3f}-{max(rel):.3f}"] + [f"**{x:.2f}**" if i == best else f"{x:.2f}"
                                                                  for i, x in enumerate(means)])
        md += [f"## {m}", ""] + markdown_table(["variant", "noise figure"] + [f"k={k}" for k in args.ks], table) + [""]
        md += ["Best k of each cloud against its noise figure:", ""]
        pts = sorted((r["relative"], args.ks[int(np.argmin([r[m][str(k)] for k in args.ks]))], r["shape"], r["variant"])
                     for r in rows)
        md += markdown_table(["noise figure", "best k", "cloud"], [[f"{a:.3f}", str(b), f"{c}/{d}"] for a, b, c, d in pts])
        md += ["", "Two-step rules: the mean error over these clouds when those whose figure is at most T get the "
               "smaller k and the others the larger; the best T, and the range of T within 0.05° of it:", ""]
        md += markdown_table(["smaller k", "larger k", "best T", "mean there", "T within 0.05°", "all smaller k"],
                             [threshold_row(rows, m, a, b) for a, b in itertools.pairwise(args.ks)])
        md += [""]
    with atomic_path(args.out) as tmp:
        tmp.write_text("\n".join(md))
    with atomic_path(args.out.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps(rows, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
