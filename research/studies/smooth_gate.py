"""Where ``smooth="auto"`` filters: the noise figure at ``SMOOTH_NOISE_K`` neighbours per benchmark variant and
on the real scans, ``python -m research.studies.smooth_gate [--splits train val test]``.

For every cloud of each split, ``estimate_noise(points, k=SMOOTH_NOISE_K).relative`` (the median thickness of
256-neighbourhoods over their radius) and the same at 16 neighbours, summarised per variant as their ranges over
the split's shapes and the number of clouds :func:`adafit.normals.smoothing_applies` filters (both figures above
their bounds, :data:`adafit.constants.SMOOTH_NOISE_GATE` and ``SMOOTH_MIN_FINE_FIGURE``); then the same for the
real scans under ``<data root>/real`` after the pipelines' cleaning. Writes ``research/reports/smooth_gate.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from adafit.cli import cli_main
from adafit.constants import SMOOTH_MIN_FINE_FIGURE, SMOOTH_NOISE_GATE, SMOOTH_NOISE_K, TABLE_COLUMNS
from adafit.data.benchmark import Benchmark
from adafit.data.io import read_cloud, write_lines
from adafit.data.root import PROJECT_ROOT, data_root
from adafit.geometry.cleaning import clean_cloud
from adafit.normals import smoothing_figures, smoothing_gate
from evaluation.normals import machine_line
from evaluation.report import report_header


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.smooth_gate", description=__doc__.splitlines()[0])
    ap.add_argument("--splits", nargs="+", default=["train", "val", "test"])
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies" / "smooth_gate.md")
    args = ap.parse_args(argv)
    bench = Benchmark()
    t0 = time.perf_counter()
    md = report_header("Where smooth=\"auto\" filters", "python -m research.studies.smooth_gate", argv, __doc__)
    md += ["", f"Gate: figure > {SMOOTH_NOISE_GATE:g} at k = {SMOOTH_NOISE_K} and > {SMOOTH_MIN_FINE_FIGURE:g} at k = 16.", "",
           f"| split | variant | figure at {SMOOTH_NOISE_K}: lowest | highest | figure at 16: lowest | highest | "
           "filtered by the first test | filtered |", "|---|---|---|---|---|---|---|---|"]
    for split in args.splits:
        shapes = bench.names(split)
        for v in TABLE_COLUMNS:
            figs = [smoothing_figures(bench.load(s, v).points) for s in shapes]
            wide, fine = [f[0] for f in figs], [f[1] for f in figs]
            md.append(f"| {split} | {v} | {min(wide):.3f} | {max(wide):.3f} | {min(fine):.3f} | {max(fine):.3f} | "
                      f"{sum(w > SMOOTH_NOISE_GATE for w in wide)} of {len(figs)} | "
                      f"{sum(smoothing_gate(*f) for f in figs)} of {len(figs)} |")
            print(f"{split} {v} done", file=sys.stderr, flush=True)
    md += ["", f"| real scan | points after cleaning | figure at {SMOOTH_NOISE_K} | figure at 16 | filtered |",
           "|---|---|---|---|---|"]
    for path in sorted((data_root() / "real").glob("*.pcd")):
        pts = clean_cloud(read_cloud(path)[0]).points
        f = smoothing_figures(pts)
        md.append(f"| {path.name} | {len(pts):,} | {f[0]:.3f} | {f[1]:.3f} | {'yes' if smoothing_gate(*f) else 'no'} |")
    md.insert(3, f"Machine: {machine_line()}; {(time.perf_counter() - t0) / 60:.1f} min.")
    md.insert(4, "")
    print(f"wrote {write_lines(args.out, md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
