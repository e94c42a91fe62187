"""How wide AdaFit's patch should reach on noisy clouds: ``python -m research.studies.adafit_support [--split train]``.

The model's input patch has a fixed number of points (``scales[0]``, 512 for ``adafit-lite``). A patch can reach
further with the same number of points when its neighbours are drawn from a random fraction of the cloud: a support of s points
is the query and its nearest points among a random ``scales[0] / s`` of the cloud (``support`` of
:func:`adafit.inference.estimate_normals_adafit`). That is what the ``adafit`` rule of
:data:`adafit.auto_k.AUTO_K_RULE` is read from.
For every cloud of the split (``--variants``) and each support of the grid, the RMS angle error (°) at the 5,000
scored points, beside the cloud's noise figures at 16 and 256 neighbours (``estimate_noise(points, k).relative``);
for each pair of neighbouring supports, the threshold on the 256-neighbour figure below which the smaller does
best, over the clouds whose 16-neighbour figure exceeds ``--gate`` (those ``k="auto"`` widens). Writes
``research/reports/adafit_support_{split}.{md,json}`` (or ``--out``).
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
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.noise import estimate_noise
from adafit.inference import estimate_normals_adafit
from adafit.model.checkpoint import load_model
from adafit.model.registry import resolve_checkpoint
from evaluation.metrics import angle_errors, rms
from evaluation.normals import machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line, write_study
from research.studies.two_step import threshold_row


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.adafit_support", description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="train")
    ap.add_argument("--model", default="adafit-lite")
    ap.add_argument("--supports", nargs="+", type=int, default=[512, 1024, 2048, 4096])
    ap.add_argument("--variants", nargs="+", default=["low", "med", "high"], choices=TABLE_COLUMNS)
    ap.add_argument("--gate", type=float, default=0.29, help="16-neighbour figure above which supports widen")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    patch = load_model(resolve_checkpoint(args.model), device="cpu")[1].model.scales[0]
    if min(args.supports) < patch:
        raise ValueError(f"--supports: expected sizes of at least the model's patch ({patch}), got {args.supports}")
    out = args.out or PROJECT_ROOT / "docs" / "studies" / f"adafit_support_{args.split}.md"
    bench = Benchmark()
    t0 = time.perf_counter()
    rows = []
    for shape in bench.names(args.split):
        for v in args.variants:
            s = bench.load(shape, v)
            tree = cKDTree(s.points)
            row = {"shape": shape, "variant": v, "fine": estimate_noise(s.points, k=16, tree=tree).relative,
                   "relative": estimate_noise(s.points, k=256, tree=tree).relative, args.model: {}}
            for sup in args.supports:
                n = estimate_normals_adafit(s.points, args.model, query=s.test_idx, support=sup)
                row[args.model][str(sup)] = rms(angle_errors(n, s.normals[s.test_idx]))
            rows.append(row)
            errs = " ".join(f"{x:.2f}" for x in row[args.model].values())
            print(f"{shape}/{v}: figures {row['fine']:.3f} {row['relative']:.3f}, errors {errs} "
                  f"({(time.perf_counter() - t0) / 60:.1f} min)", file=sys.stderr, flush=True)
    m = args.model
    md = [f"# How wide AdaFit's patch should reach ({args.split} split)", "",
          f"Command: `{command_line('python -m research.studies.adafit_support', argv)}` "
          f"({(time.perf_counter() - t0) / 60:.1f} min). Machine: {machine_line()}.", "",
          f"Model `{m}`, patch of {patch} points; a support of s points draws them from a random {patch}/s of the "
          "cloud. Mean RMS angle error (°) per variant, with the range of the noise figures at 16 and 256 "
          "neighbours; **bold** the best support.", ""]
    table = []
    for v in args.variants:
        sel = [r for r in rows if r["variant"] == v]
        means = [np.mean([r[m][str(sup)] for r in sel]) for sup in args.supports]
        best = int(np.argmin(means))
        table.append([v, f"{min(r['fine'] for r in sel):.3f}-{max(r['fine'] for r in sel):.3f}",
                      f"{min(r['relative'] for r in sel):.3f}-{max(r['relative'] for r in sel):.3f}"]
                     + [f"**{x:.2f}**" if i == best else f"{x:.2f}" for i, x in enumerate(means)])
    md += markdown_table(["variant", "figure at 16", "figure at 256"] + [f"support {s}" for s in args.supports], table)
    md += ["", "Best support of each cloud against its figures:", ""]
    pts = sorted((r["relative"], r["fine"], args.supports[int(np.argmin([r[m][str(s)] for s in args.supports]))],
                  r["shape"], r["variant"]) for r in rows)
    md += markdown_table(["figure at 256", "figure at 16", "best support", "cloud"],
                         [[f"{a:.3f}", f"{b:.3f}", str(c), f"{d}/{e}"] for a, b, c, d, e in pts])
    wide = [r for r in rows if r["fine"] > args.gate]
    md += ["", f"Two-step rules on the 256-neighbour figure, over the {len(wide)} clouds whose 16-neighbour figure "
           f"exceeds {args.gate:g}: the mean error when those whose figure is at most T get the smaller support and "
           "the others the larger; the best T, and the range of T within 0.05° of it:", ""]
    if wide:
        md += markdown_table(["smaller", "larger", "best T", "mean there", "T within 0.05°", "all smaller"],
                             [threshold_row(wide, m, a, b) for a, b in itertools.pairwise(args.supports)])
    md += [""]
    write_study(out, md, rows)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
