"""Exact 512-NN search backends side by side: ``python benchmarks/knn_backends.py [--queries 20000] [--chunk 4096]``.

scipy's cKDTree (what ``adafit.geometry.knn`` uses), Open3D's ``core.nns.NearestNeighborSearch`` and, when
installed, pykdtree, on a 100,000-point unit sphere; prints each one's seconds and whether its neighbours equal
cKDTree's. With ``--chunk`` the queries are searched that many at a time, as inference does
(``adafit.inference.KNN_CHUNK``), and ``--zorder`` searches them along the Z-order curve as inference does.
Timing only; nothing is written.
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
    ap.add_argument("--chunk", type=int, default=0, help="queries per search call (0: all in one call)")
    ap.add_argument("--zorder", action="store_true", help="queries in Z-order (adafit.geometry.ordering)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    rng = np.random.default_rng(0)
    p = rng.normal(size=(args.points, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    q = p[: args.queries]
    if args.zorder:
        from adafit.geometry.ordering import spatial_order

        q = q[spatial_order(q)]
    step = args.chunk if args.chunk > 0 else len(q)
    chunks = [q[c:c + step] for c in range(0, len(q), step)]
    print(f"{len(q)} queries of {args.k} neighbours in {len(chunks)} call(s){', Z-order' if args.zorder else ''}, "
          f"{args.threads} threads")

    # Each backend's results are dropped chunk by chunk, as in inference (keeping them all would time the page
    # faults of 400 MB of fresh memory); its neighbours are compared with cKDTree's on the first and last chunk.
    tree = cKDTree(p)
    ref = [tree.query(c, k=args.k, workers=args.threads)[1] for c in (chunks[0], chunks[-1])]

    def run(name, build, search):
        t = time.perf_counter()
        index = build()
        for c in chunks:
            search(index, c)
        dt = time.perf_counter() - t
        same = all(np.array_equal(search(index, c), r) for c, r in zip((chunks[0], chunks[-1]), ref))
        print(f"{name}: {dt:.2f} s, same neighbours: {same}")

    run("cKDTree", lambda: cKDTree(p), lambda tr, c: tr.query(c, k=args.k, workers=args.threads)[1])

    import open3d as o3d

    def o3d_index():
        nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(p))
        nns.knn_index()
        return nns

    run("open3d NearestNeighborSearch", o3d_index, lambda nns, c: nns.knn_search(o3d.core.Tensor(c), args.k)[0].numpy())

    try:
        from pykdtree.kdtree import KDTree
    except ImportError:
        print("pykdtree: not installed (pip install pykdtree)")
        return 0
    run("pykdtree", lambda: KDTree(p), lambda kd, c: kd.query(c, k=args.k)[1])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
