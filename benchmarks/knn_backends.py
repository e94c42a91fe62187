"""Exact 512-NN search backends side by side: ``python benchmarks/knn_backends.py [--queries 20000]``.

scipy's cKDTree (what ``adafit.geometry.knn`` uses), Open3D's ``core.nns.NearestNeighborSearch`` and, when
installed, pykdtree, on a 100,000-point unit sphere; prints each one's seconds and whether its neighbours equal
cKDTree's. Timing only; nothing is written.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.spatial import cKDTree


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--queries", type=int, default=20_000)
    ap.add_argument("--k", type=int, default=512)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    rng = np.random.default_rng(0)
    p = rng.normal(size=(args.points, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    q = p[: args.queries]

    t = time.perf_counter()
    _, ref = cKDTree(p).query(q, k=args.k, workers=args.threads)
    print(f"cKDTree: {time.perf_counter() - t:.2f} s")

    import open3d as o3d

    t = time.perf_counter()
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(p))
    nns.knn_index()
    idx, _ = nns.knn_search(o3d.core.Tensor(q), args.k)
    print(f"open3d NearestNeighborSearch: {time.perf_counter() - t:.2f} s, same neighbours: {np.array_equal(idx.numpy(), ref)}")

    try:
        from pykdtree.kdtree import KDTree
    except ImportError:
        print("pykdtree: not installed (pip install pykdtree)")
        return 0
    t = time.perf_counter()
    _, idx = KDTree(p).query(q, k=args.k)
    print(f"pykdtree: {time.perf_counter() - t:.2f} s, same neighbours: {np.array_equal(idx, ref)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
