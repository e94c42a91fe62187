"""Large clouds through ``pipelines.reconstruct``: time per stage and peak memory at 1M and 5M points.

    python benchmarks/large_scans.py [--sizes 1000000 5000000] [--full-normals 1000000]

Each cloud is sampled from a benchmark test mesh (``fertility`` by default, scaled to a 20 m
diagonal and moved to UTM-like coordinates, with Gaussian noise of 0.02% of the diagonal), written
as a float64 PLY and reconstructed by the command line in a fresh process (``--no-cache``), so the
peak resident memory is that process's. The mesh is then scored against the true surface
(symmetric RMSE / diagonal) to compare the default (normals of the cloud thinned to
``clean.max_points``) with normals of every point (``--full-normals`` sizes, ``clean.max_points=0``).
Writes ``results/large_scans.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from adafit.data.benchmark import Benchmark
from adafit.data.io import write_lines, write_ply
from adafit.geometry.surface_distance import mesh_distance, sample_surface

#: Runs the pipeline's CLI and prints the process's own peak resident memory last on stderr.
PEAK_WRAPPER = ("import resource, runpy, sys\ntry:\n    runpy.run_module('pipelines.reconstruct', run_name='__main__', "
                "alter_sys=True)\nfinally:\n    print('peak_rss_kib', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "
                "file=sys.stderr)")
OFFSET = np.array([513_000.0, 5_402_000.0, 250.0])
DIAGONAL = 20.0


def make_cloud(shape: str, n: int, path: Path, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Write an ``n``-point sample of a benchmark mesh (scaled, moved, noisy) as PLY; return the true mesh."""
    mesh = Benchmark().mesh(shape)
    v = np.asarray(mesh.vertices) * DIAGONAL + OFFSET
    f = np.asarray(mesh.faces)
    rng = np.random.default_rng(seed)
    pts, _, _ = sample_surface(v, f, n, rng)
    pts += rng.normal(scale=2e-4 * DIAGONAL, size=pts.shape)
    write_ply(path, pts)
    return v, f


def run(path: Path, out: Path, extra: list[str]) -> dict:
    """One pipeline run in a child process: its report, wall time and peak RSS (GB)."""
    args = ["--shape", str(path), "--out", str(out), "--no-cache", "--quiet", *extra]
    cmd = [sys.executable, "-c", PEAK_WRAPPER, *args]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"pipelines.reconstruct {' '.join(args)} failed: {proc.stderr.strip()[-500:]}")
    peak_kib = int(proc.stderr.strip().splitlines()[-1].split()[-1])  # ru_maxrss is in KiB on Linux
    rep = json.loads((out / "report.json").read_text())
    rep["wall_process"] = round(wall, 1)
    rep["peak_rss_gb"] = round(peak_kib / 1024**2, 2)
    return rep


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", type=int, default=[1_000_000, 5_000_000])
    ap.add_argument("--full-normals", nargs="*", type=int, default=[1_000_000],
                    help="sizes also run with normals of every point (clean.max_points=0)")
    ap.add_argument("--shape", default="fertility")
    ap.add_argument("--work", type=Path, default=ROOT / ".cache" / "large_scans")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "large_scans.md")
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in args.sizes:
        path = args.work / f"{args.shape}_{n}.ply"
        v, f = make_cloud(args.shape, n, path)
        variants = [("thinned (default)", [])] + ([("every point", ["--set", "clean.max_points=0"])]
                                                   if n in args.full_normals else [])
        for label, extra in variants:
            print(f"{n} points, {label} ...", file=sys.stderr, flush=True)
            rep = run(path, args.work / f"run_{n}_{'full' if extra else 'default'}", extra)
            import trimesh

            m = trimesh.load(args.work / f"run_{n}_{'full' if extra else 'default'}" / "mesh.ply", process=False)
            d = mesh_distance(np.asarray(m.vertices) - OFFSET, m.faces, v - OFFSET, f, n_samples=200_000)
            rows.append({"points": n, "variant": label, "kept": rep["points"], "stage_seconds": rep["stage_seconds"],
                         "wall": rep["wall_process"], "peak_rss_gb": rep["peak_rss_gb"], "rmse": d.rmse,
                         "invented_area": rep["support"]["invented_area"], "data_coverage": rep["support"]["data_coverage"]})
            print(f"  {rep['wall_process']:.0f} s, {rep['peak_rss_gb']:.2f} GB, RMSE {d.rmse:.5f}", file=sys.stderr, flush=True)
    stages = list(rows[0]["stage_seconds"])
    md = ["# Large clouds", "",
          f"Command: `python benchmarks/large_scans.py` on {platform.node()} ({os.cpu_count()} cores, Python "
          f"{platform.python_version()}); other jobs on the machine at the time are named in the README entry that cites it.",
          "", __doc__.split("\n\n")[2].strip(), "",
          "| points | normals from | points kept | " + " | ".join(stages) + " | total (process) | peak memory | RMSE / diag | "
          "invented area | data coverage |",
          "|" + "---|" * (len(stages) + 8)]
    for r in rows:
        md.append(f"| {r['points']:,} | {r['variant']} | {r['kept']:,} | " +
                  " | ".join(f"{r['stage_seconds'].get(s, 0):.0f} s" for s in stages) +
                  f" | {r['wall']:.0f} s | {r['peak_rss_gb']:.2f} GB | {r['rmse']:.5f} | {100 * r['invented_area']:.2f}% | "
                  f"{100 * r['data_coverage']:.2f}% |")
    print(f"wrote {write_lines(args.out, md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
