"""Per-point figures for choosing the PCA/network gate, on a split of the mesh benchmark.

    python research/studies/gate_figures.py --split train      # writes outputs/gate/<split>.npz

For every shape and column, at the benchmark's 5,000 test points: the unoriented angle errors of PCA and the jet
(both ``k="auto"``) and of the shipped model at every point (``smooth="never"``, ``gate="never"``), and the
candidate gate figures
- ``thickness``: the RMS distance of the point's PCA neighbourhood to its plane over the neighbourhood's radius,
- ``typical``: the median of that figure over the cloud (``estimate_noise(...).relative`` at the same k),
- ``two_scale``: the angle (degrees) between the PCA normals at k and at 4k.
``research/studies/gate_choice.py`` reads them.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def figures(points: np.ndarray, query: np.ndarray) -> dict:
    """The product's gate figures (:func:`adafit.gate.gate_figures`) and the two-scale angle at ``query``."""
    from scipy.spatial import cKDTree

    from adafit.gate import gate_figures
    from adafit.geometry.frames import pca_frames
    from adafit.geometry.patches import extract_patches

    tree = cKDTree(points)
    fine = gate_figures(points, query, tree=tree)
    wide = pca_frames(extract_patches(points, query, min(4 * fine.k, len(points)), tree=tree).points, check=False)
    cos = np.clip(np.abs((fine.normals * wide.axes[..., 0].numpy()).sum(-1)), 0.0, 1.0)
    return {"k": fine.k, "thickness": fine.thickness, "typical": fine.typical, "two_scale": np.degrees(np.arccos(cos))}


def main() -> int:
    from adafit.data.benchmark import Benchmark
    from evaluation.metrics import angle_errors
    from evaluation.normals import TABLE_COLUMNS, cached_normals

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="train")
    ap.add_argument("--model", default="adafit-lite")
    args = ap.parse_args()
    bench = Benchmark()
    rows = []
    for shape in bench.names(args.split):
        for v in TABLE_COLUMNS:
            t0 = time.perf_counter()
            s = bench.load(shape, v)
            truth = s.normals[s.test_idx]
            f = figures(s.points, s.test_idx)
            rows.append({"shape": shape, "variant": v, **f,
                         "err_pca": angle_errors(cached_normals(bench, s, "pca", None), truth),
                         "err_net": angle_errors(cached_normals(bench, s, args.model, None), truth),
                         "err_jet": angle_errors(cached_normals(bench, s, "jet", None), truth)})
            print(f"{shape:>16} {v:>8} k={f['k']:<5} {time.perf_counter() - t0:6.1f} s", flush=True)
    out = ROOT / "outputs" / "gate" / f"{args.split}.npz"
    out.parent.mkdir(parents=True, exist_ok=True)
    keys = ("thickness", "two_scale", "err_pca", "err_net", "err_jet")
    np.savez(out, shape=[r["shape"] for r in rows], variant=[r["variant"] for r in rows],
             k=[r["k"] for r in rows], typical=[r["typical"] for r in rows],
             **{key: np.stack([r[key] for r in rows]) for key in keys})
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
