"""``k="auto"``: the neighbourhood size of each estimator from the cloud's measured noise."""

from __future__ import annotations

from scipy.spatial import cKDTree

from adafit.geometry.noise import estimate_noise
from adafit.geometry.validate import as_points

#: ``k="auto"``: k from the cloud's noise figures (``estimate_noise(points, k=m).relative``: the median thickness
#: of m-neighbourhoods over their radius; near 0 on clean surfaces, about 0.3 once the noise fills them), as
#: (m, upper bound of the figure at m, k) steps taken in order, the first whose figure is within its bound
#: choosing k; figures are measured only as far as the steps go. The 16-neighbour steps tell clean, low and
#: higher noise apart; the 256-neighbour steps tell medium noise from high, and widen k only where the cloud is dense
#: enough for the noise to fill such a neighbourhood. The ``adafit`` rule is the support of the model's 512-point
#: patch, never less than the patch. Every bound read off the train split (``research/reports/auto_k.md``).
AUTO_K_RULE = {"pca": ((16, 0.1, 16), (16, 0.29, 64), (256, 0.33, 512), (256, float("inf"), 1024)),
               "jet": ((16, 0.1, 64), (16, 0.29, 256), (256, 0.36, 1024), (256, float("inf"), 2048)),
               "adafit": ((16, 0.29, 512), (256, 0.30, 512), (256, 0.36, 1024), (256, float("inf"), 2048))}
#: Which rule of :data:`AUTO_K_RULE` each method resolves ``k="auto"`` by; ``adafit`` (every trained model): the
#: support of its patch (:func:`adafit.inference.estimate_normals_adafit`), never less than the patch itself.
AUTO_RULE_OF = {"pca": "pca", "open3d": "pca", "cgal-pca": "pca", "cgal-vcm": "pca", "jet": "jet", "cgal-jet": "jet",
                "adafit": "adafit"}


def auto_k(points, method: str = "pca", *, tree: cKDTree | None = None) -> int:
    """The neighbourhood size ``k="auto"`` picks for ``method`` (a classical one, or ``adafit`` for the support of
    any trained model) on an (n, 3) cloud (:data:`AUTO_K_RULE`), at most n; ``tree``: a KD-tree already built on
    ``points``."""
    if method not in AUTO_RULE_OF:
        raise ValueError(f"auto_k: expected a classical method or 'adafit' ({', '.join(AUTO_RULE_OF)}), got {method!r}")
    pts = as_points(points, min_points=16)
    tree = cKDTree(pts) if tree is None else tree
    figures: dict[int, float] = {}
    for m, bound, k in AUTO_K_RULE[AUTO_RULE_OF[method]]:
        m = min(m, len(pts))
        if m not in figures:
            figures[m] = estimate_noise(pts, k=m, tree=tree).relative
        if figures[m] <= bound:
            return int(min(k, len(pts)))
    raise AssertionError("AUTO_K_RULE: every rule ends with an unbounded step")
