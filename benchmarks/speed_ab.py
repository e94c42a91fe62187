"""The shipped model's 100k normals, this checkout against a git revision, in alternating fresh processes.

``python benchmarks/speed_ab.py --base REV [--runs 5]``: checks REV out into a temporary worktree, then times
``estimate_normals`` on the 100,000 points of cow (clean) in a fresh process per run, A (this checkout) and B
(REV) in turn, so that a drift of the machine's speed hits both alike. Prints each side's runs and median and the
median of the pair-by-pair ratios A/B. Timing only; nothing is written. Not a test: timings vary.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
import torch
torch.set_num_threads(int(sys.argv[2]))
from adafit.data.benchmark import Benchmark
from adafit.normals import estimate_normals
pts = Benchmark().load("cow", "none").points
t = time.perf_counter()
estimate_normals(pts, "adafit-lite")
print(time.perf_counter() - t)
"""


def main() -> int:
    sys.path.insert(0, str(ROOT))
    from adafit.data.root import cache_root, data_root

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="git revision to compare against")
    ap.add_argument("--runs", type=int, default=5, help="timed runs of each side")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    if args.runs < 1:
        ap.error(f"--runs: expected at least 1, got {args.runs}")
    # both sides read the same data and the same generated benchmark clouds
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "ADAFIT_DATA_ROOT": str(data_root()),
           "ADAFIT_CACHE": str(cache_root())}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base), args.base],
                       check=True, capture_output=True)
        try:
            times: dict[str, list[float]] = {"A": [], "B": []}
            for i in range(args.runs):
                for side, tree in (("A", ROOT), ("B", base)):
                    res = subprocess.run([sys.executable, "-c", CHILD, str(tree), str(args.threads)], env=env,
                                         cwd=tmp, capture_output=True, text=True, check=False)
                    if res.returncode != 0:
                        print(res.stderr, file=sys.stderr)
                        return 1
                    times[side].append(float(res.stdout.strip().splitlines()[-1]))
                    print(f"run {i + 1} {side}: {times[side][-1]:.1f} s", flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    ratios = [a / b for a, b in zip(times["A"], times["B"])]
    print(f"A (this checkout): median {statistics.median(times['A']):.1f} s; B ({args.base}): median "
          f"{statistics.median(times['B']):.1f} s; A/B median {statistics.median(ratios):.3f} "
          f"({min(ratios):.3f}-{max(ratios):.3f}), {args.runs} pairs, {args.threads} threads")
    return 0


if __name__ == "__main__":
    sys.exit(main())
