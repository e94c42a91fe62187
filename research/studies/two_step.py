"""Two-step rules read off a split: below a threshold on a cloud's noise figure one setting, above it another."""

from __future__ import annotations

import itertools

import numpy as np


def threshold_row(rows: list[dict], method: str, small, large) -> list[str]:
    """One row of a two-step table: over every threshold T between the clouds' figures, the mean error of
    ``method`` when clouds whose figure is at most T get the setting ``small`` and the others ``large``.

    rows : one dict per cloud, with its noise figure under ``"relative"`` and under ``method`` a dict of its
        error (°) per setting, keyed by ``str(setting)``

    Returns the table cells: both settings, the best T, the mean error there, the range of T within 0.05° of
    it, and the mean error with ``small`` everywhere.
    """
    figs = sorted({r["relative"] for r in rows})
    cuts = [figs[0] - 1e-3] + [(a + b) / 2 for a, b in itertools.pairwise(figs)] + [figs[-1] + 1e-3]
    means = np.array([np.mean([r[method][str(small if r["relative"] <= t else large)] for r in rows]) for t in cuts])
    best = int(np.argmin(means))
    near = [t for t, x in zip(cuts, means) if x <= means[best] + 0.05]
    return [str(small), str(large), f"{cuts[best]:.3f}", f"{means[best]:.2f}", f"{min(near):.3f}-{max(near):.3f}",
            f"{np.mean([r[method][str(small)] for r in rows]):.2f}"]
