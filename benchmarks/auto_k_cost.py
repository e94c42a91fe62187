"""What ``k="auto"`` costs: all normals of a 100,000-point benchmark cloud (bunny) by PCA, the jet and AdaFit, clean
and at high noise, where the rule widens k (AdaFit: its patch's support), ``python benchmarks/auto_k_cost.py
[--variants none high] [--methods pca jet adafit-lite]``.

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
    from adafit.auto_k import AUTO_RULE_OF, auto_k
    from adafit.data.benchmark import Benchmark
    from adafit.normals import estimate_normals
    from evaluation.normals import machine_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="bunny")
    ap.add_argument("--variants", nargs="+", default=["none", "high"])
    ap.add_argument("--methods", nargs="+", default=["pca", "jet", "adafit-lite"])
    args = ap.parse_args()
    print(machine_line())
    for v in args.variants:
        pts = Benchmark().load(args.shape, v).points
        for m in args.methods:
            t0 = time.perf_counter()
            estimate_normals(pts, m)
            seconds = time.perf_counter() - t0
            k = auto_k(pts, m if m in AUTO_RULE_OF else "adafit")
            print(f"{args.shape}/{v} ({len(pts)} points), {m}: k = {k}, {seconds:.1f} s", flush=True)
            if m not in AUTO_RULE_OF and k != 512:  # an AdaFit model with a wider patch: beside its plain one
                t0 = time.perf_counter()
                estimate_normals(pts, m, k=512)
                print(f"{args.shape}/{v}, {m}: k = 512 (the plain patch), {time.perf_counter() - t0:.1f} s", flush=True)
    print(f"peak memory of the process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
