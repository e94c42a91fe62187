"""How far bfloat16 layers move AdaFit's normals, and what they save, on the speed benchmark's cloud.

    python research/studies/bfloat16_check.py        # prints a Markdown section (research/reports/bfloat16.md)

For cow (clean and at medium noise), at 5,000 spread points: the network at every point (``gate="never"``,
``smooth="never"``) in float32 and in bfloat16, the angle between the two normals (median, 90th and 99th percentile,
largest) and each one's RMS error against the truth; and the network's forward pass alone over 4,096 of those
patches in batches of ``ADAFIT_BATCH`` on one thread, per precision.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def main() -> int:
    import torch

    from adafit.data.benchmark import Benchmark
    from adafit.geometry.patches import extract_patches
    from adafit.inference import ADAFIT_BATCH, _cached_model, estimate_normals_adafit, native_bfloat16
    from adafit.model.fit import adafit_forward
    from adafit.model.registry import resolve_checkpoint
    from evaluation.metrics import angle_errors
    from evaluation.normals import machine_line

    print(f"Machine: {machine_line()}\n")
    print("| cloud | moved: median | p90 | p99 | largest | RMS error, float32 | RMS error, bfloat16 |")
    print("|---|---|---|---|---|---|---|")
    bench = Benchmark()
    for variant in ("none", "med"):
        s = bench.load("cow", variant)
        query = np.linspace(0, len(s.points) - 1, 5000).astype(int)
        got = {p: estimate_normals_adafit(s.points, query=query, precision=p) for p in ("float32", "bfloat16")}
        moved = angle_errors(got["bfloat16"], got["float32"])
        err = {p: float(np.sqrt((angle_errors(n, s.normals[query]) ** 2).mean())) for p, n in got.items()}
        print(f"| cow, {variant} | {np.median(moved):.3f}° | {np.percentile(moved, 90):.3f}° | "
              f"{np.percentile(moved, 99):.3f}° | {moved.max():.2f}° | {err['float32']:.3f}° | {err['bfloat16']:.3f}° |")
    if not native_bfloat16():
        print("\nThis CPU has no bfloat16 dot products: the timing below is of emulated bfloat16.")
    s = bench.load("cow", "none")
    patches = extract_patches(s.points, np.linspace(0, len(s.points) - 1, 4096).astype(int), 512,
                              dtype=torch.float32).points
    path = resolve_checkpoint("adafit-lite")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    seconds = {}
    with torch.inference_mode():
        for p in ("float32", "bfloat16", "float32", "bfloat16"):
            net = _cached_model(str(path), path.stat().st_mtime, "cpu", p)[0]
            adafit_forward(net, patches[:ADAFIT_BATCH], neighbour_normals=False)  # the kernels' first call
            t0 = time.perf_counter()
            for b in range(0, len(patches), ADAFIT_BATCH):
                adafit_forward(net, patches[b:b + ADAFIT_BATCH], neighbour_normals=False)
            seconds.setdefault(p, []).append(time.perf_counter() - t0)
    torch.set_num_threads(threads)
    best = {p: min(v) for p, v in seconds.items()}
    print(f"\nForward pass (frames, network, jet) over {len(patches):,} patches, one thread, the faster of two runs: "
          f"float32 {best['float32']:.2f} s, bfloat16 {best['bfloat16']:.2f} s "
          f"({best['bfloat16'] / best['float32']:.2f}x).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
