"""Where the RMS angle error comes from: ``python -m research.studies.error_tail [--models adafit-lite ...]``.

For every model and benchmark column, the test points of all test shapes pooled: the share of
points whose unoriented error exceeds ``--threshold`` degrees and their share of the summed
squared error (the quantity RMS averages). Normals come from the same cache as the tables.
Writes ``research/reports/<name>.md``.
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
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT
from adafit.normals import CLASSICAL
from evaluation.metrics import angle_errors, error_tail
from evaluation.normals import cached_normals, machine_line, method_label
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line


def parse_method(spec: str) -> tuple[str, int | None]:
    """``adafit-lite``, a checkpoint path, or a classical method with its k as ``jet:450``."""
    name, _, k = spec.partition(":")
    if name in CLASSICAL:
        if not k.isdigit():
            raise ValueError(f"--models: expected a classical method with its k as {name}:K, got {spec!r}")
        return name, int(k)
    if k:
        raise ValueError(f"--models: a k goes with a classical method ({', '.join(sorted(CLASSICAL))}), got {spec!r}")
    return name, None


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m research.studies.error_tail", description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["adafit-lite", "jet:450"],
                    help="shipped model names, checkpoint paths, or classical methods as METHOD:K")
    ap.add_argument("--threshold", type=float, default=45.0, help="error threshold in degrees")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies")
    ap.add_argument("--name", default="error_tail")
    args = ap.parse_args(argv)
    if not 0 <= args.threshold < 90:
        raise ValueError(f"--threshold: expected degrees in [0, 90), got {args.threshold}")
    methods = [parse_method(m) for m in args.models]
    t0 = time.perf_counter()
    bench = Benchmark()
    shapes = bench.names("test")
    rows = {method_label(m, k): [] for m, k in methods}
    bar = tqdm(total=len(shapes) * len(TABLE_COLUMNS), unit="cloud")
    for col in TABLE_COLUMNS:
        errs = {label: [] for label in rows}
        for shape in shapes:
            s = bench.load(shape, col)  # once per cloud, for every method
            for method, k in methods:
                errs[method_label(method, k)].append(angle_errors(cached_normals(bench, s, method, k), s.normals[s.test_idx]))
            bar.update(1)
        for label, e in errs.items():
            rows[label].append(error_tail(np.concatenate(e), args.threshold))
    bar.close()
    t = f"{args.threshold:g}°"
    md = [f"# Share of the squared angle error above {t} (test split)", "",
          f"Command: `{command_line('python -m research.studies.error_tail', argv)}`  ",
          f"Machine: {machine_line()}  ",
          f"{time.perf_counter() - t0:.0f} s (cached normals reused). Each cell pools the 5,000 test points of all "
          f"{len(shapes)} test shapes: the share of points with an unoriented error above {t}, then their share of "
          "the summed squared error, which is what the RMS averages.", "",
          *markdown_table(["Method", *TABLE_COLUMNS],
                          [[label] + [f"{c.point_share:.2%} / {c.squared_share:.0%}" for c in cells] for label, cells in rows.items()])]
    path = args.out / f"{args.name}.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(md) + "\n")
    print("\n".join(md[-len(rows) - 2:]))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
