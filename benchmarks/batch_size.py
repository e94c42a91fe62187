"""AdaFit inference time against the batch size (patches per forward pass), on 20,000 normals of a sphere.

    python benchmarks/batch_size.py [--threads 1]

Not a test: timings vary with what else runs. The outputs do not depend on the batch size
(``tests/test_adafit.py::test_batch_size_changes_speed_only``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    import torch

    from adafit.inference import estimate_normals_adafit
    from tests.conftest import fibonacci_sphere

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--sizes", nargs="+", type=int, default=[64, 128, 256, 1024])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    pts, _ = fibonacci_sphere(20000, rng=np.random.default_rng(0))
    estimate_normals_adafit(pts[:3000], "adafit-lite")  # load the model
    for rep in range(2):
        for bs in args.sizes:
            t = time.perf_counter()
            estimate_normals_adafit(pts, "adafit-lite", batch_size=bs)
            print(f"batch {bs}: {time.perf_counter() - t:.2f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
