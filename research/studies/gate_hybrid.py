"""The lead of ``research/reports/gate.md`` with the product's smoothing, on the test and val splits.

    python research/studies/gate_hybrid.py      # after the results/adafit_gate.md run (its cached normals)

The rule: on a cloud whose noise fills PCA's fine neighbourhoods (PCA's ``k="auto"`` above 16) the network runs at
every point, on the others the gate (z = ``GATE_Z``) decides. Under that rule a noisy cloud's normals are the
network's everywhere and a clean cloud's the gate's, smoothing included (the smoothing pass re-estimates with the
same rule on the same cloud), so each cloud's normals are read from the cache of ``adafit-lite+smooth`` or
``adafit-lite+gated+smooth``; clouds the cache lacks are computed. The benchmark's figure per column and the
mean, beside the two it draws from and PCA's (``pca+smooth``, ``k="auto"``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

#: PCA's ``k="auto"`` at or below which a cloud counts as clean (the first step of its rule).
CLEAN_K = 16


def main() -> int:
    from adafit.auto_k import auto_k
    from adafit.data.benchmark import Benchmark
    from evaluation.metrics import angle_errors, rms
    from evaluation.normals import TABLE_COLUMNS, cached_normals

    bench = Benchmark()
    methods = {"network everywhere": "adafit-lite+smooth", "gated": "adafit-lite+gated+smooth",
               "pca": "pca+smooth"}
    for split in ("test", "val"):
        per = {name: {c: [] for c in TABLE_COLUMNS} for name in [*methods, "the lead"]}
        clean = {c: 0 for c in TABLE_COLUMNS}
        for shape in bench.names(split):
            for v in TABLE_COLUMNS:
                s = bench.load(shape, v)
                truth = s.normals[s.test_idx]
                figs = {name: rms(angle_errors(cached_normals(bench, s, m, None), truth)) for name, m in methods.items()}
                is_clean = auto_k(s.points, "pca") <= CLEAN_K
                clean[v] += is_clean
                figs["the lead"] = figs["gated" if is_clean else "network everywhere"]
                for name, value in figs.items():
                    per[name][v].append(value)
        n = len(bench.names(split))
        print(f"\n## {split} ({n} shapes; clean clouds per column: "
              + ", ".join(f"{c} {clean[c]}" for c in TABLE_COLUMNS) + ")\n")
        print("| normals, smoothed | " + " | ".join(TABLE_COLUMNS) + " | mean |")
        print("|---|" + "---|" * (len(TABLE_COLUMNS) + 1))
        for name, cols in per.items():
            means = [float(np.mean(cols[c])) for c in TABLE_COLUMNS]
            print(f"| {name} | " + " | ".join(f"{m:.2f}" for m in means) + f" | {np.mean(means):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
