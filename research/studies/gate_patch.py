"""The network's patch at the gate's points: the shipped weights on smaller patches, on clean clouds and mild noise.

    python research/studies/gate_patch.py      # figures cached in outputs/gate/patch_<split>.npz; report to stdout

The gate (``adafit.gate``) sends a point of a clean cloud to the network where its PCA neighbourhood is thick. The same
layers run on a patch of K of the nearest points, the cascade scaled by K / 512 (``ModelConfig.cascade``). Two sweeps,
at every one of the benchmark's 5,000 test points per cloud, PCA's normals where the gate does not fire:

1. the clean columns (none, stripes, gradient) at K = 512, 256, 192 and 128;
2. the clean cloud and the same with Gaussian noise of 0.02, 0.04, 0.07 and 0.1% of its diagonal added (the truth
   unchanged), at K = 512 and 256, beside each cloud's typical thickness (``GateFigures.typical``): which clouds
   the half patch should be kept for (``adafit.constants.GATE_PATCH_TYPICAL``). Clouds whose noise fills PCA's
   neighbourhoods (``network_everywhere``) are left out: there the network keeps its whole patch.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

PATCHES = (512, 256, 192, 128)
CLEAN = ("none", "stripes", "gradient")
LEVELS = (0.0, 0.0002, 0.0004, 0.0007, 0.001)
THRESHOLDS = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.07, float("inf"))


def gated_rms(points, test_idx, truth, patches) -> tuple[dict, float, bool]:
    """({K: RMS error of the gated normals with the network on K-point patches}, typical, noisy). On a cloud the gate
    sends whole to the network (noisy) every point is on K-point patches."""
    from scipy.spatial import cKDTree

    from adafit.constants import GATE_Z
    from adafit.gate import gate_figures, gate_fires, network_everywhere
    from adafit.inference import network_normals
    from evaluation.metrics import angle_errors

    tree = cKDTree(points)
    fig = gate_figures(points, test_idx, tree=tree)
    hard = gate_fires(fig, GATE_Z)  # every point of a noisy cloud
    out = {"pca": float(np.sqrt((angle_errors(fig.normals, truth) ** 2).mean()))}
    for k in patches:
        nrm = fig.normals.copy()
        if hard.any():
            nrm[hard] = network_normals(points, test_idx[hard], "adafit-lite", tree=tree, patch=k)
        out[k] = float(np.sqrt((angle_errors(nrm, truth) ** 2).mean()))
    return out, fig.typical, network_everywhere(fig.k)


def collect(split: str) -> dict:
    from adafit.data.benchmark import Benchmark

    bench = Benchmark()
    clean, mild = [], []
    for shape in bench.names(split):
        for v in CLEAN:
            s = bench.load(shape, v)
            rms, _, _ = gated_rms(s.points, s.test_idx, s.normals[s.test_idx], PATCHES)
            clean.append((shape, v, [rms[k] for k in PATCHES]))
            print(split, shape, v, rms, file=sys.stderr, flush=True)
        s = bench.load(shape, "none")
        diag = float(np.linalg.norm(s.points.max(0) - s.points.min(0)))
        for level in LEVELS:
            pts = s.points + np.random.default_rng(0).normal(0, level * diag, s.points.shape)
            rms, typical, noisy = gated_rms(pts, s.test_idx, s.normals[s.test_idx], (512, 256))  # noisy: not kept
            if not noisy:
                mild.append((shape, level, typical, rms["pca"], rms[512], rms[256]))
            print(split, shape, level, typical, rms, file=sys.stderr, flush=True)
    return {"clean_shape": np.array([c[0] for c in clean]), "clean_variant": np.array([c[1] for c in clean]),
            "clean_rms": np.array([c[2] for c in clean]), "mild_shape": np.array([m[0] for m in mild]),
            "mild": np.array([m[1:] for m in mild], dtype=float)}


def report(split: str, d: dict) -> list[str]:
    lines = [f"## {split}", "", "Clean columns, mean over the clouds of each one's RMS error (degrees):", "",
             "| patch K | " + " | ".join(CLEAN) + " | mean |", "|---|" + "---|" * (len(CLEAN) + 1)]
    for i, k in enumerate(PATCHES):
        cols = [d["clean_rms"][d["clean_variant"] == v, i].mean() for v in CLEAN]
        lines.append(f"| {k}{' (the model)' if k == 512 else ''} | " + " | ".join(f"{c:.2f}" for c in cols)
                     + f" | {np.mean(cols):.2f} |")
    m = d["mild"]
    level, typical, r512, r256 = m[:, 0], m[:, 1], m[:, 3], m[:, 4]
    lines += ["", f"Mild noise: {len(m)} gated clouds (each shape clean and with noise of "
              + ", ".join(f"{x * 100:g}%" for x in LEVELS[1:]) + " of its diagonal where PCA's k stays 16). "
              "The half patch (256) where the cloud's typical thickness is at most t, the whole one elsewhere; "
              "mean RMS error (degrees):", "", "| t | clean clouds | with noise | all |", "|---|---|---|---|"]
    for t in THRESHOLDS:
        pick = np.where(typical <= t, r256, r512)
        lines.append(f"| {t:g} | {pick[level == 0].mean():.3f} | {pick[level > 0].mean():.3f} | {pick.mean():.3f} |")
    lines += ["", "| typical thickness | clouds | 256 better on | mean 512 -> 256 |", "|---|---|---|---|"]
    for lo, hi in ((0, 0.02), (0.02, 0.04), (0.04, 0.06), (0.06, 0.1)):
        sel = (typical > lo) & (typical <= hi) if lo else typical <= hi
        if sel.any():
            lines.append(f"| {lo:g}-{hi:g} | {int(sel.sum())} | {int((r256[sel] < r512[sel]).sum())} | "
                         f"{r512[sel].mean():.2f} -> {r256[sel].mean():.2f} |")
    return lines + [""]


def main() -> int:
    lines = ["# The network's patch at the gate's points", "", "Command: `python research/studies/gate_patch.py`", ""]
    for split in ("train", "val"):
        path = ROOT / "outputs" / "gate" / f"patch_{split}.npz"
        if path.is_file():
            d = dict(np.load(path))
        else:
            d = collect(split)
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, **d)
        lines += report(split, d)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
