"""Can a wide plane fit take over where the surface is flat? ``python -m research.studies.low_noise_gate``.

At low noise on val, PCA over 256-512 neighbours beats AdaFit on the smooth shapes (inspired_mesh 1.13° at k = 512
against 4.60°), while on the training shapes it is far worse. This study takes, at every scored point of each
split's low-noise clouds, AdaFit's normal (``k="auto"``) or PCA's at ``--wide-k`` and scores: each alone, the
better of the two at every point (an oracle, using the labels), and a label-free gate that takes PCA where its
``--wide-k`` neighbourhood is flat, i.e. its surface variation (smallest covariance eigenvalue over their sum) is
below T, over a grid of T. Normals come from the tables' cache. Writes ``research/reports/low_noise_gate.{md,json}``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.frames import pca_frames
from evaluation.metrics import angle_errors, rms
from evaluation.normals import cached_normals, machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line, write_study


def surface_variation(points: np.ndarray, queries: np.ndarray, k: int) -> np.ndarray:
    """(m,) smallest eigenvalue over the eigenvalues' sum of the covariance of each query's ``k`` nearest points."""
    idx = cKDTree(points).query(queries, k=k, workers=-1)[1]
    ev = pca_frames(torch.from_numpy(points[idx] - queries[:, None]), check=False).eigenvalues.numpy()
    return ev[:, 0] / ev.sum(axis=1).clip(min=np.finfo(float).tiny)


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.low_noise_gate", description=__doc__.splitlines()[0])
    ap.add_argument("--splits", nargs="+", default=["train", "val"], choices=["train", "test", "val", "extra_train"])
    ap.add_argument("--model", default="adafit-lite")
    ap.add_argument("--variant", default="low", choices=["none", "low", "med", "high", "stripes", "gradient"])
    ap.add_argument("--wide-k", type=int, default=512)
    ap.add_argument("--thresholds", nargs="+", type=float, default=[0.004, 0.006, 0.01, 0.015, 0.02, 0.03])
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies" / "low_noise_gate.md")
    args = ap.parse_args(argv)
    if args.wide_k < 3:
        raise ValueError(f"--wide-k: expected at least 3 neighbours, got {args.wide_k}")
    t0 = time.perf_counter()
    bench = Benchmark()
    data = {}
    for split in args.splits:
        shapes = {}
        for name in bench.names(split):
            s = bench.load(name, args.variant)
            labels = s.normals[s.test_idx]
            ours = angle_errors(cached_normals(bench, s, args.model, "auto"), labels)
            wide = angle_errors(cached_normals(bench, s, "pca", args.wide_k), labels)
            var = surface_variation(s.points, s.points[s.test_idx], args.wide_k)
            shapes[name] = {"model": rms(ours), "wide": rms(wide), "oracle": rms(np.minimum(ours, wide)),
                            "median_variation": float(np.median(var)),
                            "gate": {str(t): [rms(np.where(var < t, wide, ours)), float(np.mean(var < t))]
                                     for t in args.thresholds}}
        data[split] = shapes
    minutes = (time.perf_counter() - t0) / 60

    md = ["# Can a wide plane fit take over where the surface is flat?", "",
          f"Command: `{command_line('python -m research.studies.low_noise_gate', argv)}` ({minutes:.1f} min). "
          f"Machine: {machine_line()}.", "",
          f"The {args.variant}-noise clouds of each split; `{args.model}` (`k=\"auto\"`) against PCA at k = {args.wide_k}. "
          "RMS angle error (°), mean over the split's shapes. **oracle**: the better of the two at every point (uses "
          f"the labels). **gate T**: PCA where the surface variation of the {args.wide_k} nearest points is below T "
          "(share of points switched in brackets).", ""]
    head = ["split", args.model, f"pca k={args.wide_k}", "oracle"] + [f"gate {t:g}" for t in args.thresholds]
    rows = []
    for split, shapes in data.items():
        mean = {key: np.mean([v[key] for v in shapes.values()]) for key in ("model", "wide", "oracle")}
        gates = [(np.mean([v["gate"][str(t)][0] for v in shapes.values()]),
                  np.mean([v["gate"][str(t)][1] for v in shapes.values()])) for t in args.thresholds]
        rows.append([f"{split} ({len(shapes)} shapes)", f"{mean['model']:.2f}", f"{mean['wide']:.2f}",
                     f"{mean['oracle']:.2f}"] + [f"{e:.2f} ({100 * f:.0f}%)" for e, f in gates])
    md += markdown_table(head, rows) + ["", "Per shape:", ""]
    md += markdown_table(["split", "shape", args.model, f"pca k={args.wide_k}", "oracle", "median variation"],
                         [[split, name, f"{v['model']:.2f}", f"{v['wide']:.2f}", f"{v['oracle']:.2f}",
                           f"{v['median_variation']:.4f}"] for split, shapes in data.items()
                          for name, v in shapes.items()]) + [""]
    write_study(args.out, md, data)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
