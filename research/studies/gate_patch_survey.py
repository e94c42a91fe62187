"""The gate's patch share on the survey block (not chosen on): creases, crowns and elsewhere at 3 and 10 cm noise.

    python research/studies/gate_patch_survey.py

``benchmarks/survey_creases.py``'s block and groups (250,000 points, seed 7, shuffled), the gated default with
``adafit.constants.GATE_PATCH_TYPICAL`` lifted so that every share applies, PCA beside it. Mean (RMS) angle error;
first, the block's typical thickness, which decides whether the product applies the smaller patch at all.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

SHARES = (1.0, 0.5, 0.375, 0.25)


def main() -> int:
    import numpy as np
    import survey_creases

    from adafit import gate
    from adafit.data.synthetic_survey import make_points

    print("| noise | PCA's k | typical thickness (the gate's) |\n|---|---|---|")
    for noise in (0.03, 0.10):
        pts, _ = make_points(250_000, seed=7, noise=noise)  # the benchmark's block; order and offset do not matter
        fig = gate.gate_figures(pts - pts.mean(0), np.arange(0, len(pts), 100))
        print(f"| {noise:g} | {fig.k} | {fig.typical:.3f} |", flush=True)
    print("\n| share | noise | creases | crowns | elsewhere |\n|---|---|---|---|---|")
    gate.GATE_PATCH_TYPICAL = float("inf")
    for share in SHARES:
        gate.GATE_PATCH_SHARE = share
        for noise in (0.03, 0.10):
            methods = (("gated", "adafit-lite", {}),) + ((("PCA", "pca", {}),) if share == 1.0 else ())
            for row in survey_creases.run(250_000, noise, 7, methods=methods)["rows"]:
                cells = " | ".join(f"{row[g]['mean']:.2f} ({row[g]['rms']:.2f})" for g in ("creases", "crowns", "elsewhere"))
                print(f"| {share:g}{' (PCA)' if row['label'] == 'PCA' else ''} | {noise:g} | {cells} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
