"""The gate's z on the survey block's creases: PCA and the gated model at z = 1, 2, 3 and 6, at 3 and 10 cm noise.

    python research/studies/gate_z_creases.py

The block, its truth and the groups are ``benchmarks/survey_creases.py``'s (its ``run``); one line per method.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

METHODS = (("PCA", "pca", {}),) + tuple((f"gated, z={z:g}", "adafit-lite", {"gate": float(z)}) for z in (3, 6, 2, 1))


def main() -> int:
    import survey_creases

    for noise in (0.03, 0.10):
        survey_creases.run(250_000, noise, 7, methods=METHODS)  # prints a line per method
    return 0


if __name__ == "__main__":
    sys.exit(main())
