"""Where ``smooth="auto"`` filters: the noise figure at ``SMOOTH_NOISE_K`` neighbours per benchmark variant and
on the real scans, ``python -m evaluation.studies.smooth_gate [--splits train val test]``.

For every cloud of each split, ``estimate_noise(points, k=SMOOTH_NOISE_K).relative`` (the median thickness of
256-neighbourhoods over their radius), summarised per variant as its range over the split's shapes and the
number of clouds above the gate (:data:`adafit.constants.SMOOTH_NOISE_GATE`); then the same for the real scans
under ``<data root>/real`` after the pipelines' cleaning. Writes ``docs/studies/smooth_gate.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from adafit.cli import cli_main
from adafit.constants import SMOOTH_NOISE_GATE, SMOOTH_NOISE_K, TABLE_COLUMNS
from adafit.data.benchmark import Benchmark
from adafit.data.io import read_cloud, write_lines
from adafit.data.root import PROJECT_ROOT, data_root
from adafit.geometry.cleaning import clean_cloud
from adafit.geometry.noise import estimate_noise
from evaluation.normals import machine_line
from evaluation.report import report_header


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.studies.smooth_gate", description=__doc__.splitlines()[0])
    ap.add_argument("--splits", nargs="+", default=["train", "val", "test"])
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies" / "smooth_gate.md")
    args = ap.parse_args(argv)
    bench = Benchmark()
    t0 = time.perf_counter()
    md = report_header("Where smooth=\"auto\" filters", "python -m evaluation.studies.smooth_gate", argv, __doc__)
    md += ["", f"Gate: figure > {SMOOTH_NOISE_GATE:g} at k = {SMOOTH_NOISE_K}.", "",
           "| split | variant | lowest figure | highest figure | clouds filtered |", "|---|---|---|---|---|"]
    for split in args.splits:
        shapes = bench.names(split)
        for v in TABLE_COLUMNS:
            figs = [estimate_noise(bench.load(s, v).points, k=SMOOTH_NOISE_K).relative for s in shapes]
            md.append(f"| {split} | {v} | {min(figs):.3f} | {max(figs):.3f} | "
                      f"{sum(f > SMOOTH_NOISE_GATE for f in figs)} of {len(figs)} |")
            print(f"{split} {v} done", file=sys.stderr, flush=True)
    md += ["", "| real scan | points after cleaning | figure | filtered |", "|---|---|---|---|"]
    for path in sorted((data_root() / "real").glob("*.pcd")):
        pts = clean_cloud(read_cloud(path)[0]).points
        fig = estimate_noise(pts, k=SMOOTH_NOISE_K).relative
        md.append(f"| {path.name} | {len(pts):,} | {fig:.3f} | {'yes' if fig > SMOOTH_NOISE_GATE else 'no'} |")
    md.insert(3, f"Machine: {machine_line()}; {(time.perf_counter() - t0) / 60:.1f} min.")
    md.insert(4, "")
    print(f"wrote {write_lines(args.out, md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
