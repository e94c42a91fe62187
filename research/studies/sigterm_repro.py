"""SIGTERM against ``python -m pipelines.reconstruct`` at many moments, with CPU burners beside it: how often the
command ends other than with exit 143 and the one line ``interrupted`` (tests/test_cli.py's case, repeated).

    python research/studies/sigterm_repro.py [--runs 30] [--burners 2] [--delays 2 3.5 4.5 5 5.5 6.5 9]

Each run reconstructs a 20,000-point Fibonacci sphere with ``--no-cache --quiet`` (OMP_NUM_THREADS=1, faulthandler
on) and is sent SIGTERM after the next of ``--delays`` seconds. Prints one line per run (delay, exit status, the
stderr's tail when it is not 143) and the count of each exit status.
"""

from __future__ import annotations

import argparse
import collections
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--burners", type=int, default=2)
    ap.add_argument("--delays", type=float, nargs="+", default=[2, 3.5, 4.5, 5, 5.5, 6.5, 9])
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        n = 20_000
        i = np.arange(n) + 0.5
        phi, theta = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
        pts = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
        np.savetxt(work / "sphere.xyz", pts, fmt="%.6f")
        env = {**os.environ, "PYTHONPATH": str(ROOT), "ADAFIT_CACHE": str(work / "cache"), "OMP_NUM_THREADS": "1",
               "PYTHONFAULTHANDLER": "1"}
        burn = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.burners)]
        counts: collections.Counter = collections.Counter()
        try:
            for r in range(args.runs):
                out = work / f"r{r}"
                p = subprocess.Popen([sys.executable, "-m", "pipelines.reconstruct", "--shape", str(work / "sphere.xyz"),
                                      "--out", str(out), "--no-cache", "--quiet"], cwd=ROOT, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # noqa: PLW1509
                delay = args.delays[r % len(args.delays)]
                time.sleep(delay)
                p.send_signal(signal.SIGTERM)
                _, err = p.communicate(timeout=120)
                clean = p.returncode == 143 and err == "interrupted\n"
                counts["clean" if clean else f"exit {p.returncode}"] += 1
                print(r, delay, p.returncode, "" if clean else err[-1500:], flush=True)
        finally:
            for b in burn:
                b.kill()
    print(dict(counts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
