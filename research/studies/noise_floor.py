"""How low the noisy columns can go: ``python -m research.studies.noise_floor [--splits test val]``.

For every noisy benchmark cloud, the least RMS angle error any estimator can expect at its scored points, given
the exact surface (:mod:`research.floor`): the benchmark's label is the normal of the sample a point was moved
from, and under uniform noise every piece of surface inside the point's noise box is as likely a source. Beside
it, the error of the normal of the nearest surface sample (an estimator that knows the surface and snaps to it).
The clean and density-varied columns have a floor of 0. Both are set against the committed normals table
(``results/adafit.json``): the shipped model's row and the best classical average, and what the issue's target of
0.70x that average leaves once the floor is paid. Writes ``research/reports/noise_floor.{md,json}`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.constants import TABLE_COLUMNS
from adafit.data.benchmark import Benchmark, longest_side
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.labels import nearest_reference_normals
from adafit.geometry.surface_distance import sample_surface
from evaluation.metrics import angle_errors, rms
from evaluation.normals import machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line, write_study
from research.floor import posterior_normals, rms_angle_bound

NOISE = ("low", "med", "high")
CLASSICAL_PREFIXES = ("pca", "jet", "cgal-jet", "open3d")


def level_samples(samples: int, noise: dict, variant: str) -> int:
    """Surface samples for one noise level: ``samples`` at the lowest, fewer where the box is wider (16x the
    lowest level's expected count per box, at most ``samples``), since a box's count grows with its area."""
    return min(samples, int(samples * 16 * (min(noise.values()) / noise[variant]) ** 2))


def cloud_floor(bench: Benchmark, shape: str, variant: str, surface: tuple[np.ndarray, np.ndarray],
                half_width: float, workers: int) -> dict:
    """The floor and the nearest-surface error (°) at one noisy cloud's scored points, and the posterior's resolution.

    half_width : the noise box's half-width per coordinate, w L / 2 (:func:`adafit.data.benchmark.uniform_noise`)
    """
    s = bench.load(shape, variant)
    q, labels = s.points[s.test_idx], s.normals[s.test_idx]
    post = posterior_normals(q, *surface, half_width, workers=workers)
    nearest = nearest_reference_normals(q, *surface, workers=workers)
    return {"floor": rms_angle_bound(post.expected_sin2), "nearest_surface": rms(angle_errors(nearest, labels)),
            "median_samples": int(np.median(post.counts)), "empty_boxes": int((post.counts == 0).sum())}


def table_rows(results: dict, split: str) -> tuple[str, dict, str, dict]:
    """The shipped model's smoothed row and the best classical row (by average) of the committed normals table."""
    methods = results[split]["table"]["methods"]
    ours = "adafit-lite, smoothed"
    classical = {n: m for n, m in methods.items() if n.startswith(CLASSICAL_PREFIXES)}
    if ours not in methods or not classical:
        raise ValueError(f"--table: expected the rows {ours!r} and at least one classical row in the {split} table, "
                         f"got {sorted(methods)}")
    best = min(classical, key=lambda n: classical[n]["average"])
    return ours, methods[ours]["columns"], best, classical[best]["columns"]


def noisy_row(label: str, values: dict) -> list[str]:
    """A table row: the noisy columns, their sum, and that sum over all six columns."""
    total = sum(values[v] for v in NOISE)
    return [label] + [f"{values[v]:.2f}" for v in NOISE] + [f"{total:.2f}", f"{total / len(TABLE_COLUMNS):.2f}"]


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m research.studies.noise_floor", description=__doc__.splitlines()[0])
    ap.add_argument("--splits", nargs="+", default=["test", "val"], choices=["train", "test", "val", "extra_train"])
    ap.add_argument("--samples", type=int, default=2_000_000,
                    help="area samples of each true surface at low noise (fewer at wider noise, level_samples)")
    ap.add_argument("--table", type=Path, default=PROJECT_ROOT / "results" / "adafit.json",
                    help="the committed normals table to set the floor against")
    ap.add_argument("--target", type=float, default=0.70, help="the issue's target, a fraction of the best classical")
    ap.add_argument("--target-split", default="test", help="the split the target is set on (issue 14: test)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies" / "noise_floor.md")
    args = ap.parse_args(argv)
    if args.samples < 10_000:
        raise ValueError(f"--samples: expected at least 10000 surface samples, got {args.samples}")
    if not 0 < args.target <= 1:
        raise ValueError(f"--target: expected a fraction in (0, 1], got {args.target}")
    if args.target_split not in args.splits:
        raise ValueError(f"--target-split: expected one of --splits {args.splits}, got {args.target_split!r}")
    committed = json.loads(args.table.read_text())
    missing = [s for s in args.splits if s not in committed]
    if missing:
        raise ValueError(f"--table: expected the splits {args.splits} in {args.table}, got {sorted(committed)}")
    bench = Benchmark()
    t0 = time.perf_counter()
    data: dict = {}
    bar = tqdm(total=sum(len(bench.names(s)) for s in args.splits), unit="shape")
    for split in args.splits:
        per_shape = {}
        for shape in bench.names(split):
            mesh = bench.mesh(shape)
            rng = np.random.default_rng(zlib.crc32(shape.encode()))  # the same samples on every run
            pts, nrm, _ = sample_surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), args.samples, rng)
            longest = longest_side(bench.load(shape, "none").points)  # the noise's scale, from the clean cloud
            per_shape[shape] = {}
            for v in NOISE:  # the samples are i.i.d., so a prefix of them is an area sample too
                n = level_samples(args.samples, bench.config.noise, v)
                half_width = bench.config.noise[v] * longest / 2
                per_shape[shape][v] = cloud_floor(bench, shape, v, (pts[:n], nrm[:n]), half_width, args.workers)
            bar.update(1)
        data[split] = per_shape
    bar.close()
    minutes = (time.perf_counter() - t0) / 60

    md = ["# How low the noisy columns can go", "",
          f"Command: `{command_line('python -m research.studies.noise_floor', argv)}` ({minutes:.1f} min). "
          f"Machine: {machine_line()}.", "",
          "The benchmark's label is the normal of the sample a noisy point was moved from. Under its uniform noise "
          "(a box of half-width w L / 2 per coordinate) every piece of surface inside the point's box is as likely a "
          "source, so even an estimator given the exact surface must guess among the normals there. **floor**: the "
          "least RMS angle error (°) any estimator can expect at the scored points (research/floor.py; the "
          f"surface as {args.samples:,} area samples at low noise, "
          + " and ".join(f"{level_samples(args.samples, bench.config.noise, v):,}" for v in NOISE[1:])
          + " at medium and high noise, which errs low on average). **nearest surface**: the error of the normal "
          "of the nearest surface sample. The clean, stripes and gradient columns have a floor of 0. Mean over the "
          "split's shapes, as in the tables.", ""]
    summary = {}
    for split in args.splits:
        ps = data[split]
        floor = {v: float(np.mean([ps[s][v]["floor"] for s in ps])) for v in NOISE}
        near = {v: float(np.mean([ps[s][v]["nearest_surface"] for s in ps])) for v in NOISE}
        name, ours, best, theirs = table_rows(committed, split)
        avg_best = float(np.mean([theirs[c] for c in TABLE_COLUMNS]))
        target = args.target * avg_best
        floor_avg = sum(floor.values()) / len(TABLE_COLUMNS)
        ours_total = sum(ours[c] for c in TABLE_COLUMNS)
        reducible = ours_total - sum(floor.values())
        needed = ours_total - target * len(TABLE_COLUMNS)
        summary[split] = {"floor": floor, "nearest_surface": near, "floor_average": floor_avg, "best_classical": best,
                          "target": target if split == args.target_split else None,
                          "share_of_reducible_to_close": needed / reducible if split == args.target_split else None}
        md += [f"## {split} split ({len(ps)} shapes)", ""]
        cols = list(NOISE) + ["noisy columns' sum", "table average if the other columns were 0"]
        md += markdown_table(["row"] + cols, [noisy_row("floor", floor), noisy_row("nearest surface", near),
                                              noisy_row(f"{name} (results/adafit.md)", ours),
                                              noisy_row(f"{best}, the best classical (results/adafit.md)", theirs)])
        md += [""]
        if split == args.target_split:
            md += [f"- The target, {args.target:.2f}x the best classical average ({avg_best:.2f}°), is {target:.2f}°. "
                   f"The floor alone averages {floor_avg:.2f}° over the six columns.",
                   f"- `{name}` totals {ours_total:.2f}° over the six columns, {reducible:.2f}° above the floor's "
                   f"total. The target needs {needed:.2f}° of it removed: {100 * needed / reducible:.0f}% of all the "
                   "error that even an estimator given the exact surface could remove.", ""]
        else:
            md += [f"- `{name}` is {ours_total - sum(floor.values()):.2f}° above the floor over the six columns, "
                   f"{sum(ours[v] - floor[v] for v in NOISE):.2f}° of it in the noisy ones.", ""]
        md += ["Per shape (floor / nearest surface / median surface samples per box; boxes with none):", ""]
        md += markdown_table(["shape"] + list(NOISE),
                             [[s] + [f"{ps[s][v]['floor']:.2f} / {ps[s][v]['nearest_surface']:.2f} / "
                                     f"{ps[s][v]['median_samples']}" + (f"; {ps[s][v]['empty_boxes']}"
                                                                         if ps[s][v]["empty_boxes"] else "")
                                     for v in NOISE] for s in ps])
        md += [""]
    write_study(args.out, md, {"per_shape": data, "summary": summary, "samples": args.samples})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
