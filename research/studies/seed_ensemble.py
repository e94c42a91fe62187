"""Is AdaFit's error the spread of one training run? ``python -m research.studies.seed_ensemble``.

Averages the normals of several trained models (signs aligned to the first model's) at every scored point and
scores the average beside each model alone. If the runs' errors were mostly their own (the spread between seeds),
the average would gain much; if they share their errors, little. Normals come from the tables' cache. Writes
``research/reports/seed_ensemble.{md,json}``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.constants import TABLE_COLUMN_TITLES, TABLE_COLUMNS
from adafit.data.benchmark import Benchmark
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.orientation import average_unoriented
from evaluation.metrics import angle_errors, rms
from evaluation.normals import cached_normals, machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line, write_study


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.seed_ensemble", description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+",
                    default=["adafit-lite", "runs/adafit-lite-seed1/last.pt", "runs/adafit-lite-patch-ft/last.pt"])
    ap.add_argument("--split", default="val", choices=["train", "test", "val", "extra_train"])
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies" / "seed_ensemble.md")
    args = ap.parse_args(argv)
    if len(args.models) < 2:
        raise ValueError(f"--models: expected at least two models to average, got {args.models}")
    t0 = time.perf_counter()
    bench = Benchmark()
    rows = {m: {} for m in args.models}
    rows.update({f"average of the first {j}": {} for j in range(2, len(args.models) + 1)})
    for v in TABLE_COLUMNS:
        per = {r: [] for r in rows}
        for name in bench.names(args.split):
            s = bench.load(name, v)
            labels = s.normals[s.test_idx]
            normals = [cached_normals(bench, s, m, "auto") for m in args.models]
            for m, n in zip(args.models, normals):
                per[m].append(rms(angle_errors(n, labels)))
            for j in range(2, len(args.models) + 1):
                per[f"average of the first {j}"].append(rms(angle_errors(average_unoriented(normals[:j]), labels)))
        for r, values in rows.items():
            values[v] = float(np.mean(per[r]))
    minutes = (time.perf_counter() - t0) / 60
    md = ["# Is AdaFit's error the spread of one training run?", "",
          f"Command: `{command_line('python -m research.studies.seed_ensemble', argv)}` ({minutes:.1f} min). "
          f"Machine: {machine_line()}.", "",
          f"{args.split} split; each model with `k=\"auto\"`, its normals from the tables' cache; averages of the models' normals, signs aligned. "
          "RMS angle error (°), mean over the split's shapes.", ""]
    md += markdown_table(["normals"] + [TABLE_COLUMN_TITLES[c] for c in TABLE_COLUMNS] + ["Average"],
                         [[r] + [f"{vals[c]:.2f}" for c in TABLE_COLUMNS] + [f"{np.mean(list(vals.values())):.2f}"]
                          for r, vals in rows.items()]) + [""]
    write_study(args.out, md, rows)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
