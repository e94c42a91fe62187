"""Robust re-weighted re-fits of the jet (``refit``), for the classical jet and for AdaFit at inference:
``python -m research.studies.robust_refit [--splits train val] [--refits 0 2 4]``.

Each re-fit multiplies every neighbour's weight by the Cauchy weight of its residual to the previous
jet (:func:`adafit.geometry.jet.fit_jet_robust`). Rows: jet with ``k="auto"`` and ``adafit-lite``
(not retrained: the re-fit runs on its predicted weights), per ``refit``; columns: the benchmark
variants; values: RMS angle error (°) over the scored points, mean over the split's shapes.
Writes ``research/reports/robust_refit.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.constants import TABLE_COLUMNS
from adafit.data.benchmark import Benchmark
from adafit.data.io import write_lines
from adafit.data.root import PROJECT_ROOT
from adafit.normals import estimate_normals
from evaluation.metrics import angle_errors, rms
from evaluation.normals import machine_line
from evaluation.report import report_header


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.robust_refit", description=__doc__.splitlines()[0])
    ap.add_argument("--splits", nargs="+", default=["train", "val"])
    ap.add_argument("--refits", nargs="+", type=int, default=[0, 2, 4])
    ap.add_argument("--methods", nargs="+", default=["jet", "adafit-lite"])
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies" / "robust_refit.md")
    args = ap.parse_args(argv)
    bench = Benchmark()
    t0 = time.perf_counter()
    md = report_header("Robust re-fits of the jet", "python -m research.studies.robust_refit", argv, __doc__)
    for split in args.splits:
        shapes = bench.names(split)
        table = {}
        for method in args.methods:
            for refit in args.refits:
                cells = {v: [] for v in TABLE_COLUMNS}
                for shape in shapes:
                    for v in TABLE_COLUMNS:
                        s = bench.load(shape, v)
                        k = "auto" if method == "jet" else None
                        n = estimate_normals(s.points, method, k=k, query=s.test_idx, refit=refit)
                        cells[v].append(rms(angle_errors(n, s.normals[s.test_idx])))
                table[(method, refit)] = {v: float(np.mean(c)) for v, c in cells.items()}
                print(f"{split} {method} refit={refit}: " + " ".join(f"{v}={x:.2f}" for v, x in table[(method, refit)].items()),
                      file=sys.stderr, flush=True)
        md += [f"## {split} split ({len(shapes)} shapes)", "",
               "| method | refit | " + " | ".join(TABLE_COLUMNS) + " | mean |", "|---|---|" + "---|" * (len(TABLE_COLUMNS) + 1)]
        for (method, refit), row in table.items():
            label = "jet, k=auto" if method == "jet" else method
            md.append(f"| {label} | {refit} | " + " | ".join(f"{row[v]:.2f}" for v in TABLE_COLUMNS) +
                      f" | {np.mean(list(row.values())):.2f} |")
        md.append("")
    md.insert(3, f"Machine: {machine_line()}; {(time.perf_counter() - t0) / 60:.1f} min.")
    print(f"wrote {write_lines(args.out, md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
