"""A third tier for the gate: the jet instead of the network where the gate fires but a 3-jet fits the neighbourhood.

    python research/studies/gate_tiers.py --split train --split val     # figures cached in outputs/gate/tiers_<split>.npz

The gate (``adafit.gate``) sends a point of a clean cloud to the network where its PCA neighbourhood is thick. On a
smooth curved surface that thickness is curvature, which a 3-jet fits, and the network is not needed there. At every
one of the benchmark's 5,000 test points per cloud this records the errors of PCA, the jet (both ``k="auto"``) and the
network at every point (``adafit-lite``, ``gate="never"``, ``smooth="never"``), the gate's figures, and the jet's
relative residual: the RMS height residual of the ``k="auto"`` 3-jet over its neighbourhood's radius. Candidates send a
gated point to the jet where that residual is below ``c`` times the cloud's median residual, to the network elsewhere;
noisy clouds (PCA ``k="auto"`` above ``GATE_CLEAN_K``) keep the network everywhere, as the product does.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

RATIOS = [0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0]


def jet_residual(points: np.ndarray, query: np.ndarray, tree, k: int) -> np.ndarray:
    """(m,) RMS height residual of the ``k``-point 3-jet at ``query`` over the neighbourhood's radius."""
    import torch

    from adafit.geometry.frames import pca_frames, to_height_field_frame
    from adafit.geometry.jet import fit_jet, jet_residuals
    from adafit.geometry.patches import extract_patches

    out = np.empty(len(query))
    for s in range(0, len(query), 2048):
        p = extract_patches(points, query[s:s + 2048], k, tree=tree).points
        local = to_height_field_frame(p, pca_frames(p).axes)
        fit = fit_jet(local, order=3, check=False)
        out[s:s + 2048] = torch.sqrt((jet_residuals(local, fit.coeffs, 3) ** 2).mean(dim=1)).numpy()
    return out


def collect(split: str, model: str) -> dict:
    from scipy.spatial import cKDTree

    from adafit.auto_k import auto_k
    from adafit.data.benchmark import Benchmark
    from adafit.gate import gate_figures
    from evaluation.metrics import angle_errors
    from evaluation.normals import TABLE_COLUMNS, cached_normals

    bench = Benchmark()
    rows = []
    for shape in bench.names(split):
        for v in TABLE_COLUMNS:
            t0 = time.perf_counter()
            s = bench.load(shape, v)
            truth = s.normals[s.test_idx]
            tree = cKDTree(s.points)
            fig = gate_figures(s.points, s.test_idx, tree=tree)
            kj = auto_k(s.points, "jet", tree=tree)
            rows.append({"shape": shape, "variant": v, "k": fig.k, "typical": fig.typical, "thickness": fig.thickness,
                         "jres": jet_residual(s.points, s.test_idx, tree, kj),
                         "err_pca": angle_errors(cached_normals(bench, s, "pca", None), truth),
                         "err_net": angle_errors(cached_normals(bench, s, model, None), truth),
                         "err_jet": angle_errors(cached_normals(bench, s, "jet", None), truth)})
            print(f"{split:>6} {shape:>16} {v:>8} k={fig.k:<5} jet k={kj:<5} {time.perf_counter() - t0:6.1f} s",
                  file=sys.stderr, flush=True)
    keys = ("thickness", "jres", "err_pca", "err_net", "err_jet")
    return {"shape": np.array([r["shape"] for r in rows]), "variant": np.array([r["variant"] for r in rows]),
            "k": np.array([r["k"] for r in rows]), "typical": np.array([r["typical"] for r in rows]),
            **{key: np.stack([r[key] for r in rows]) for key in keys}}


def score(d: dict, choice: np.ndarray) -> tuple[dict, dict]:
    """choice: (clouds, points) 0 PCA, 1 jet, 2 network -> (shares, per-column mean of per-cloud RMS, and 'mean')."""
    err = np.choose(choice, [d["err_pca"], d["err_jet"], d["err_net"]])
    per_cloud = np.sqrt((err ** 2).mean(axis=1))
    cols = {v: float(per_cloud[d["variant"] == v].mean()) for v in dict.fromkeys(d["variant"])}
    cols["mean"] = float(np.mean(list(cols.values())))
    shares = {"jet": float((choice == 1).mean()), "network": float((choice == 2).mean())}
    return shares, cols


def main() -> int:
    from adafit.constants import GATE_CLEAN_K, GATE_FLAT, GATE_Z

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", action="append", default=None)
    ap.add_argument("--model", default="adafit-lite")
    args = ap.parse_args()
    for split in args.split or ["train"]:
        path = ROOT / "outputs" / "gate" / f"tiers_{split}.npz"
        if path.is_file():
            d = dict(np.load(path))
        else:
            d = collect(split, args.model)
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, **d)
        k = d["k"].astype(float)[:, None]
        noisy = np.broadcast_to(k > GATE_CLEAN_K, d["thickness"].shape)
        fired = d["thickness"] > np.maximum(d["typical"][:, None] * (1 + GATE_Z / np.sqrt(k)), GATE_FLAT)
        network = noisy | fired
        median_jres = np.median(d["jres"], axis=1, keepdims=True)
        rows = [("PCA alone", "", np.zeros(fired.shape, int)),
                ("the network alone", "", np.full(fired.shape, 2)),
                ("jet alone", "", np.ones(fired.shape, int)),
                ("the gate today (PCA / network)", "", np.where(network, 2, 0)),
                ("oracle jet / network at the gated points", "",
                 np.where(network & ~noisy, np.where(d["err_jet"] < d["err_net"], 1, 2), np.where(noisy, 2, 0)))]
        for c in RATIOS:
            easy = d["jres"] <= c * median_jres
            rows.append(("gated, jet where its residual <= c x the cloud's median", f"{c:g}",
                         np.where(network, np.where(easy & ~noisy, 1, 2), 0)))
        cols = [c for c in dict.fromkeys(d["variant"])]
        print(f"\n## {split}\n")
        print("| rule | c | to the jet | to the network | mean | " + " | ".join(cols) + " |")
        print("|---|---|---|---|---|" + "---|" * len(cols))
        for name, c, choice in rows:
            shares, per = score(d, choice)
            print(f"| {name} | {c} | {shares['jet']:.1%} | {shares['network']:.1%} | {per['mean']:.2f} | "
                  + " | ".join(f"{per[v]:.2f}" for v in cols) + " |")
        # the gate's z alone (PCA / network), as the product runs it: the share of clean clouds' points it sends
        print(f"\n{split}: the gate's z (noisy clouds on the network)\n")
        print("| z | clean clouds' points to the network | mean | " + " | ".join(cols) + " |")
        print("|---|---|---|" + "---|" * len(cols))
        for z in (3, 4, 5, 6, 8, 10, 12, 16):
            fired = d["thickness"] > np.maximum(d["typical"][:, None] * (1 + z / np.sqrt(k)), GATE_FLAT)
            _, per = score(d, np.where(noisy | fired, 2, 0))
            print(f"| {z} | {fired[~noisy].mean():.1%} | {per['mean']:.3f} | " + " | ".join(f"{per[v]:.2f}" for v in cols) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
