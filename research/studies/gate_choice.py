"""The PCA/network gate's candidates scored on the figures of ``gate_figures.py``.

    python research/studies/gate_choice.py --split train [--split val]

Per candidate rule and threshold: the share of points sent to the network, and the benchmark's figure (RMS angle
error per cloud, averaged over the shapes per column, then over the six columns) of the gated normals: the
network's where the rule fires, PCA's elsewhere. Rows for PCA alone, the network alone and the per-point oracle
(the better of the two at each point) bound them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

RULES = {
    "thickness > typical (1 + z / sqrt(k)), the default's form": ("z", [1.0, 2.0, 3.0, 4.0, 6.0, 8.0]),
    "thickness / typical": ("ratio", [1.1, 1.2, 1.5, 2.0, 3.0, 4.0, 6.0]),
    "thickness": ("abs", [0.02, 0.03, 0.05, 0.08, 0.12]),
    "two scales (deg)": ("two", [2.0, 4.0, 8.0, 12.0, 20.0]),
}


def score(d, mask, fallback: str = "err_pca") -> tuple[float, float, dict]:
    """(share gated, mean over columns of the per-column mean RMS, per-column figures): the network where ``mask``,
    the ``fallback`` method's errors elsewhere."""
    err = np.where(mask, d["err_net"], d[fallback])
    per_cloud = np.sqrt((err ** 2).mean(axis=1))
    cols = {}
    for v in dict.fromkeys(d["variant"]):
        cols[v] = float(per_cloud[d["variant"] == v].mean())
    return float(mask.mean()), float(np.mean(list(cols.values()))), cols


def fires(d, kind: str, t: float) -> np.ndarray:
    """Where a rule sends the points to the network; the relative rules with the floor ``GATE_FLAT`` as the product's."""
    from adafit.constants import GATE_FLAT

    if kind == "z":
        bound = d["typical"][:, None] * (1 + t / np.sqrt(d["k"].astype(float)[:, None]))
        return d["thickness"] > np.maximum(bound, GATE_FLAT)
    if kind == "ratio":
        return d["thickness"] > np.maximum(t * d["typical"][:, None], GATE_FLAT)
    if kind == "abs":
        return d["thickness"] > t
    return d["two_scale"] > t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", action="append", default=None)
    args = ap.parse_args()
    for split in args.split or ["train"]:
        d = dict(np.load(ROOT / "outputs" / "gate" / f"{split}.npz"))
        cols = list(dict.fromkeys(d["variant"]))
        print(f"\n## {split}\n")
        print("| rule | threshold | gated | mean | " + " | ".join(cols) + " |")
        print("|---|---|---|---|" + "---|" * len(cols))
        rows = [("PCA alone", "", np.zeros_like(d["err_pca"], bool)),
                ("network alone", "", np.ones_like(d["err_pca"], bool)),
                ("oracle", "", d["err_net"] < d["err_pca"])]
        rows = [(*r, "err_pca") for r in rows]
        rows += [(name, f"{t:g}", fires(d, kind, t), "err_pca") for name, (kind, ts) in RULES.items() for t in ts]
        # the network at every point of a cloud whose noise fills PCA's fine neighbourhoods (its k="auto" above 16)
        kind, ts = RULES["thickness > typical (1 + z / sqrt(k)), the default's form"]
        noisy = d["k"].astype(float)[:, None] > 16
        rows += [("the default's form; the network everywhere where k > 16", f"{t:g}", fires(d, kind, t) | noisy,
                  "err_pca") for t in ts]
        if "err_jet" in d:  # the jet instead of PCA where the gate does not fire
            kind, ts = RULES["thickness > typical (1 + z / sqrt(k)), the default's form"]
            rows += [("jet alone", "", np.zeros_like(d["err_pca"], bool), "err_jet")]
            rows += [("the default's form, the jet elsewhere", f"{t:g}", fires(d, kind, t), "err_jet") for t in ts]
        for name, t, mask, fallback in rows:
            share, mean, per = score(d, mask, fallback)
            print(f"| {name} | {t} | {share:.1%} | {mean:.2f} | " + " | ".join(f"{per[c]:.2f}" for c in cols) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
