"""How the exterior orientation test was sized, on the benchmark's train split:
``python -m evaluation.orientation [--split train] [--normals pca --k 32]``.

For every mesh of the split, at ``--noise`` (default none): unoriented normals from ``--normals``,
oriented without GT by ``exterior`` with several voxel scales, with and without the open-surface
check, and by ``mst``; scored by the share of points whose orientation agrees with the GT normals.
Also the vote consistency the open-surface check thresholds. Open (not watertight) meshes are
marked: only on closed ones is full agreement a fair demand. Writes ``results/orientation.{md,json}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.orientation import (
    EXTERIOR_PROBE_STEPS,
    EXTERIOR_VOXEL_FACTORS,
    MIN_VOTE_CONSISTENCY,
    knn_graph,
    orient_normals,
    trusted_exterior_votes,
    vote_consistency,
)
from adafit.normals import CLASSICAL, estimate_normals
from evaluation.normals import machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line

#: label -> orient_normals keyword arguments (voxel factors x spacing, their vote weights)
SETTINGS = {
    "exterior 1.5, 3.0 (weights 1, 0.5)": {"method": "exterior", "voxel_factors": (1.5, 3.0), "voxel_weights": (1.0, 0.5),
                          "min_vote_consistency": 0.0, "min_grid_agreement": 0.0},
    "exterior 1.2, 1.5, 3.0 (weights 1, 1, 0.5)": {"method": "exterior", "voxel_factors": (1.2, 1.5, 3.0), "voxel_weights": (1.0, 1.0, 0.5),
                               "min_vote_consistency": 0.0, "min_grid_agreement": 0.0},
    "exterior 1.2, 1.5, 3.0 (weights 1, 1, 1)": {"method": "exterior", "voxel_factors": (1.2, 1.5, 3.0),
                                              "voxel_weights": (1.0, 1.0, 1.0), "min_vote_consistency": 0.0, "min_grid_agreement": 0.0},
    "1.2, 1.5, 3.0 (1, 1, 0.5) + open-surface check, every grid used": {"method": "exterior", "min_grid_agreement": 0.0},
    "1.2, 1.5, 3.0 (1, 1, 0.5) + open-surface check + grid agreement, probes at 1.5, 2.5, 4.0 voxels":
        {"method": "exterior", "probe_steps": (1.5, 2.5, 4.0)},
    "default: 1.2, 1.5, 3.0 (1, 1, 0.5) + open-surface check + grid agreement, probes at 1.5, 2.5 voxels": {"method": "exterior"},
    "mst": {"method": "mst"},
}


def largest_component_consistency(points: np.ndarray, normals: np.ndarray, k: int = 10) -> float:
    """The open-surface check's statistic (:func:`vote_consistency`, default votes) on the cloud's
    largest kNN component (the whole cloud where it is one component)."""
    n = len(points)
    i, j = knn_graph(points, k)
    n_comp, comp = connected_components(sparse.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)), directed=False)
    votes = trusted_exterior_votes(points, normals, comp, n_comp).every
    return float(vote_consistency(normals, votes, i, j, comp, n_comp)[np.argmax(np.bincount(comp))])


def agreement(oriented: np.ndarray, gt: np.ndarray) -> float:
    """Share of the (n, 3) oriented normals whose sign agrees with the (n, 3) GT normals."""
    return float(np.mean((oriented * gt).sum(1) > 0))


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m evaluation.orientation", description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="train", choices=["train", "test"])
    ap.add_argument("--noise", default="none", choices=["none", "low", "med", "high"])
    ap.add_argument("--normals", default="pca", help="unoriented normal source")
    ap.add_argument("--k", type=int, default=32, help="neighbours of a classical normal source")
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), help=f"some of: {', '.join(SETTINGS)}")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "results")
    ap.add_argument("--name", default="orientation")
    args = ap.parse_args(argv)
    unknown = [s for s in args.settings if s not in SETTINGS]
    if unknown:
        raise ValueError(f"--settings: unknown {unknown}; expected some of {list(SETTINGS)}")
    t0 = time.perf_counter()
    bench = Benchmark()
    names = bench.names(args.split)
    rows: dict = {}
    bar = tqdm(total=len(names) * len(args.settings), unit="run", miniters=1)
    for name in names:
        shape = bench.load(name, args.noise, with_mesh=True)
        k = args.k if args.normals in CLASSICAL else None  # AdaFit models: their default support
        n = estimate_normals(shape.points, args.normals, k=k)
        rows[name] = {"closed": bool(shape.mesh.is_watertight), "vote_consistency": largest_component_consistency(shape.points, n)}
        for label in args.settings:
            bar.set_postfix_str(f"{name} {label}")
            rows[name][label] = agreement(orient_normals(shape.points, n, **SETTINGS[label]).normals, shape.normals)
            bar.update(1)
    bar.close()
    minutes = (time.perf_counter() - t0) / 60
    closed = [s for s in names if rows[s]["closed"]]
    body = [[s + ("" if rows[s]["closed"] else " (open)")] + [f"{100 * rows[s][lb]:.2f}" for lb in args.settings]
            + [f"{rows[s]['vote_consistency']:.3f}"] for s in names]
    summary = []
    for lb in args.settings:
        vals = [rows[s][lb] for s in closed]
        summary.append(f"- {lb}: >= 99% on {sum(v >= 0.99 for v in vals)} of {len(closed)} closed meshes, "
                       f"worst {100 * min(vals):.2f}% ({closed[int(np.argmin(vals))]}), mean {100 * np.mean(vals):.2f}%")
    md = ["# Orientation without GT, by voxel size of the exterior test", "",
          f"Command: `{command_line('python -m evaluation.orientation', argv)}`  ",
          f"Machine: {machine_line()}  ",
          f"One run, {minutes:.1f} min. Split: {args.split}, noise {args.noise}; normals {args.normals}"
          f"{'' if args.normals.startswith('adafit') else f' (k = {args.k})'}. The pipelines use the default "
          f"(voxel factors {', '.join(map(str, EXTERIOR_VOXEL_FACTORS))}, `configs/pipelines.yaml` `orient`).", "",
          "Values: % of points whose orientation agrees with GT. Exterior settings: voxel factors x mean 8-NN spacing "
          "(weights of their summed votes); without the open-surface check unless it says so; exterior probes at "
          f"{', '.join(map(str, EXTERIOR_PROBE_STEPS))} voxels unless it says so.", ""]
    opened = [s for s in names if not rows[s]["closed"]]
    vc = lambda group: ", ".join(f"{rows[s]['vote_consistency']:.3f}" for s in group) or "none"
    summary.append(f"- vote consistency (default votes, k = 10; the check sends components under {MIN_VOTE_CONSISTENCY} "
                   f"to MST): closed meshes min {min(rows[s]['vote_consistency'] for s in closed):.3f}; open meshes {vc(opened)}")
    md += markdown_table(["shape"] + args.settings + ["vote consistency"], body) + ["", *summary, ""]
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / f"{args.name}.md") as tmp:
        tmp.write_text("\n".join(md))
    with atomic_path(args.out / f"{args.name}.json") as tmp:
        tmp.write_text(json.dumps({"machine": machine_line(), "split": args.split, "noise": args.noise, "normals": args.normals, "k": args.k,
                                   "settings": {lb: {k: list(v) if isinstance(v, tuple) else v for k, v in SETTINGS[lb].items()}
                                                for lb in args.settings},
                                   "agreement": rows, "minutes": round(minutes, 1)}, indent=1))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
