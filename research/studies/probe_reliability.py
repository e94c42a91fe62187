"""How often each probe distance of the exterior test decides a point's side rightly:
``python -m research.studies.probe_reliability [--split train] [--noise none] [--steps 1.5 2.5 4.0]``.

For every closed mesh of the split (on open ones the flood fill leaks inside, and the open-surface
check hands them to MST), with its GT normals (so only the exterior test is measured, not a
normal estimator) and the default voxel grids: the points each probe pair decides (the nearest pair
that tells the two sides apart decides, :func:`adafit.geometry.orientation.exterior_votes`) and
the share of them decided rightly, pooled over the meshes and for the worst mesh. Writes
``research/reports/probe_reliability.md``; the default probe distances (``orient.probe_steps``) come from it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.orientation import EXTERIOR_PROBE_STEPS, EXTERIOR_VOXEL_FACTORS, grid_exterior_votes
from evaluation.normals import machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line


def decided_by_step(points: np.ndarray, normals: np.ndarray, steps: tuple, factors=EXTERIOR_VOXEL_FACTORS):
    """Per grid and probe distance, which points that pair decides and with which vote.

    points, normals : (n, 3). Returns ``decided`` (len(factors), len(steps), n) bool and ``votes``
    (len(factors), len(steps), n): a point is decided by step k where the votes with the first k
    steps are non-zero and those with the first k - 1 are zero (the nearest telling pair decides).
    """
    votes = np.stack([grid_exterior_votes(points, normals, factors, probe_steps=steps[: k + 1]) for k in range(len(steps))], 1)
    before = np.concatenate([np.zeros_like(votes[:, :1]), votes[:, :-1]], 1)
    return (votes != 0) & (before == 0), votes


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m research.studies.probe_reliability", description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="train", choices=["train", "test"])
    ap.add_argument("--noise", default="none", choices=["none", "low", "med", "high"])
    ap.add_argument("--steps", type=float, nargs="+", default=[1.5, 2.5, 4.0], help="probe distances in voxels, increasing")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies")
    ap.add_argument("--name", default="probe_reliability")
    args = ap.parse_args(argv)
    steps = tuple(args.steps)
    t0 = time.perf_counter()
    bench = Benchmark()
    names, opened, counts, right, total = [], [], [], [], []
    for name in tqdm(bench.names(args.split), unit="shape"):
        s = bench.load(name, args.noise, with_mesh=True)
        if not s.mesh.is_watertight:
            opened.append(name)
            continue
        decided, votes = decided_by_step(s.points, s.normals, steps)
        names.append(name)
        counts.append(len(s.points))
        total.append(decided.sum(-1))
        right.append((decided & (votes > 0)).sum(-1))  # GT normals point outward: a right vote is positive
    right, total = np.array(right, dtype=float), np.array(total, dtype=float)
    rows = []
    for g, f in enumerate(EXTERIOR_VOXEL_FACTORS):
        for k, t in enumerate(steps):
            n_dec, n_ok = total[:, g, k], right[:, g, k]
            share = np.where(n_dec > 0, n_ok / np.maximum(n_dec, 1), np.nan)
            worst = int(np.nanargmin(share)) if np.isfinite(share).any() else None
            rows.append([f"{f}", f"{t}", f"{int(n_dec.sum()):,}", f"{100 * n_dec.sum() / sum(counts):.2f}%",
                         f"{100 * n_ok.sum() / max(n_dec.sum(), 1):.1f}%",
                         "-" if worst is None else f"{100 * share[worst]:.1f}% ({names[worst]}, {int(n_dec[worst]):,} points)"])
    minutes = (time.perf_counter() - t0) / 60
    md = ["# Exterior-test probe pairs: how often each decides rightly", "",
          f"Command: `{command_line('python -m research.studies.probe_reliability', argv)}`  ",
          f"Machine: {machine_line()}  ",
          f"One run, {minutes:.1f} min. Split {args.split}, noise {args.noise}, GT normals, the {len(names)} closed meshes "
          f"(left out as open: {', '.join(opened) or 'none'}); voxel "
          f"grids {', '.join(map(str, EXTERIOR_VOXEL_FACTORS))} x mean 8-NN spacing. A point is decided by the nearest "
          f"probe pair (distance in voxels along ±n) whose two probes land in different states (outside, occupied, "
          f"inside); right means the vote says GT's side is outside. The pipelines' default probes: "
          f"{', '.join(map(str, EXTERIOR_PROBE_STEPS))}.", "",
          *markdown_table(["grid", "probe distance", "points decided", "share of all points", "decided rightly",
                           "worst mesh (of those where the pair decides any)"], rows), ""]
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / f"{args.name}.md") as tmp:
        tmp.write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
