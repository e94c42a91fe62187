"""How the jet's order trades sharpness for noise: ``python -m research.studies.jet_order [--split val]``.

The classical jet (plain least squares, no learning) at orders 1, 2 and 3 and a few k, on the split's
clouds at the four noise levels: RMS angle error (degrees) at the 5,000 scored points, mean over the
split's shapes. Order 1 is a plane fit (the same normals as PCA). AdaFit fits the same jet on its
128 nearest points, so this shows what the fit's order costs before any weight or offset is learned.
Writes ``research/reports/jet_order_<split>.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.data.benchmark import NOISE_VARIANTS, Benchmark
from adafit.data.io import write_lines
from adafit.data.root import PROJECT_ROOT
from adafit.normals import estimate_normals
from evaluation.metrics import angle_errors, rms
from evaluation.normals import machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import report_header


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.jet_order", description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="val", choices=("train", "val", "extra_train"))
    ap.add_argument("--orders", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--ks", nargs="+", type=int, default=[64, 128])
    ap.add_argument("--out", type=Path, default=None, help="default research/reports/jet_order_<split>.md")
    args = ap.parse_args(argv)
    bench = Benchmark()
    t0 = time.perf_counter()
    shapes = bench.names(args.split)
    fits = [(k, o) for k in args.ks for o in args.orders]
    err = {f: {v: [] for v in NOISE_VARIANTS} for f in fits}
    for shape in shapes:
        for v in NOISE_VARIANTS:
            s = bench.load(shape, v)
            for k, o in fits:
                n = estimate_normals(s.points, "jet", k=k, order=o, query=s.test_idx)
                err[(k, o)][v].append(rms(angle_errors(n, s.normals[s.test_idx])))
        print(f"{shape} done", file=sys.stderr, flush=True)
    md = report_header(f"Jet order against noise ({args.split} split)", "python -m research.studies.jet_order", argv, __doc__)
    md.insert(3, f"Machine: {machine_line()}; {(time.perf_counter() - t0) / 60:.1f} min, {len(shapes)} shapes.")
    rows = [[str(k), str(o)] + [f"{np.mean(err[(k, o)][v]):.2f}" for v in NOISE_VARIANTS]
            + [f"{np.mean([np.mean(err[(k, o)][v]) for v in NOISE_VARIANTS]):.2f}"] for k, o in fits]
    md += markdown_table(["k", "order", *NOISE_VARIANTS, "mean"], rows)
    out = args.out or PROJECT_ROOT / "docs" / "studies" / f"jet_order_{args.split}.md"
    print(f"wrote {write_lines(out, md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
