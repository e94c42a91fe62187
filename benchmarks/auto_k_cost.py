"""What ``k="auto"`` costs: all normals of a 100,000-point benchmark cloud (bunny) by PCA and the jet, clean and
at high noise, where the rule widens k, ``python benchmarks/auto_k_cost.py [--variants none high]``.

Not a test: timings vary. Run it alone on the machine.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    from adafit.data.benchmark import Benchmark
    from adafit.normals import auto_k, estimate_normals
    from evaluation.normals import machine_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="bunny")
    ap.add_argument("--variants", nargs="+", default=["none", "high"])
    ap.add_argument("--methods", nargs="+", default=["pca", "jet"])
    args = ap.parse_args()
    print(machine_line())
    for v in args.variants:
        pts = Benchmark().load(args.shape, v).points
        for m in args.methods:
            t0 = time.perf_counter()
            estimate_normals(pts, m)
            print(f"{args.shape}/{v} ({len(pts)} points), {m}: k = {auto_k(pts, m)}, {time.perf_counter() - t0:.1f} s",
                  flush=True)
    print(f"peak memory of the process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
