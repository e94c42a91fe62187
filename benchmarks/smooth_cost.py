"""What ``smooth="auto"`` costs on a noisy 100,000-point cloud (benchmark shape cow, medium noise): the noise test
that every cloud pays, and the filter that a noisy one pays, ``python benchmarks/smooth_cost.py [--repeats 3]``.

The filter's input normals are PCA's (k = 64): its cost does not depend on where they came from. Not a test:
timings vary.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    from adafit.data.benchmark import Benchmark
    from adafit.geometry.normal_filter import filter_normals
    from adafit.normals import estimate_normals, smoothing_applies
    from evaluation.normals import machine_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    pts = Benchmark().load("cow", "med").points
    normals = estimate_normals(pts, "pca", k=64)
    print(f"{machine_line()}; cow/med, {len(pts)} points")
    for r in range(args.repeats):
        t0 = time.perf_counter()
        applies = smoothing_applies(pts)
        t1 = time.perf_counter()
        filter_normals(pts, normals)
        t2 = time.perf_counter()
        print(f"run {r + 1}: noise test {t1 - t0:.2f} s (filters: {applies}), filter {t2 - t1:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
