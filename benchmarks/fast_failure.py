"""How fast the command lines answer ``--help`` and refuse a bad input: ``python benchmarks/fast_failure.py``.

Each command runs in a fresh interpreter (``subprocess``, wall time from start to exit), ``--runs`` times (default 5);
the table gives the median, the range and the exit status. The CLIs check the ``--shape`` path and suffix before
importing torch, scipy, Open3D, trimesh or matplotlib, and ``import adafit`` loads its exports lazily, so each of
these should end in well under a second. A measurement, not a test: the times depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

COMMANDS = [
    ("reconstruct, unknown suffix", ["-m", "pipelines.reconstruct", "--shape", "x.wrongsuffix"]),
    ("reconstruct, missing file", ["-m", "pipelines.reconstruct", "--shape", "missing/scan.laz"]),
    ("reconstruct --help", ["-m", "pipelines.reconstruct", "--help"]),
    ("denoise, unknown suffix", ["-m", "pipelines.denoise", "--shape", "x.wrongsuffix"]),
    ("denoise, missing file", ["-m", "pipelines.denoise", "--shape", "missing/scan.e57"]),
    ("denoise --help", ["-m", "pipelines.denoise", "--help"]),
    ("estimate, missing file", ["-m", "adafit.estimate", "missing.laz"]),
    ("estimate --help", ["-m", "adafit.estimate", "--help"]),
    ("python -c 'import adafit'", ["-c", "import adafit"]),
    ("python -c 'pass' (the interpreter alone)", ["-c", "pass"]),
]


def time_command(args: list[str], runs: int) -> tuple[list[float], int]:
    times, rc = [], 0
    for _ in range(runs):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, check=False)
        times.append(time.perf_counter() - t0)
        rc = proc.returncode
    return times, rc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/fast_failure.py", description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args(argv)
    print(f"{args.runs} runs each, fresh interpreter, {sys.executable}")
    print("| command | median s | min-max s | exit |")
    print("|---|---|---|---|")
    for name, cmd in COMMANDS:
        times, rc = time_command(cmd, args.runs)
        print(f"| {name} | {statistics.median(times):.2f} | {min(times):.2f}-{max(times):.2f} | {rc} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
