"""One interface for every normal estimator: ``estimate_normals(points, method, k=...)``."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from adafit.auto_k import AUTO_K_RULE, AUTO_RULE_OF, auto_k
from adafit.baselines import cgal_available, cgal_normals, jet_patch_normals, open3d_normals, pca_patch_normals
from adafit.constants import GATE_Z, PRECISIONS, SMOOTH_K, SMOOTH_MIN_FINE_FIGURE, SMOOTH_NOISE_GATE, SMOOTH_NOISE_K, SMOOTH_SIGMA
from adafit.geometry.patches import extract_patches
from adafit.geometry.validate import as_indices, as_points, check_no_duplicates
from adafit.model.registry import DEFAULT_MODEL
from adafit.settings import one_of, setting, text

log = logging.getLogger(__name__)

#: ``k`` when not given, per method: ``auto`` (k from the cloud's measured noise, :func:`adafit.auto_k.auto_k`) for
#: PCA, jet, Open3D's PCA and the AdaFit model (the support of its fixed-size patch: the patch itself unless the
#: noise fills 256-neighbourhoods); the CGAL estimators keep fixed k chosen on the train split.
#: How they were chosen: ``research/reports/auto_k.md``.
DEFAULT_K = {"pca": "auto", "jet": "auto", "open3d": "auto", "cgal-jet": 450, "cgal-pca": 450, "cgal-vcm": 112,
             "adafit": "auto"}

#: ``smooth`` when not given: ``auto`` filters the normals of a cloud whose noise fills its 256-neighbourhoods
#: (:func:`smoothing_gate`); clean clouds keep the estimator's own (``research/reports/smooth_gate.md``).
DEFAULT_SMOOTH = "auto"

#: What ``smooth`` takes: the estimator's own normals (``never``), filtered on noisy clouds only, or always.
SMOOTH_CHOICES = ("never", "auto", "always")

CLASSICAL = ("pca", "jet", "open3d", "cgal-jet", "cgal-pca", "cgal-vcm")

#: ``gate`` of the AdaFit models when not given: :data:`adafit.constants.GATE_Z` (:mod:`adafit.gate`). Against the
#: network at every point (``"never"``) it is better on the benchmark's clean columns and level on its noisy ones (test
#: 14.68 against 15.11, val 6.40 against 6.57, smoothed; ``results/adafit_gate.md``) and in the jobs' mesh RMSE
#: (``results/reconstruction_default.md``, within 1%); on the real scans coverage is within 0.04 pp and room_scan2's
#: invented area 0.12% -> 0.14% (``results/real_scans.md``). On a clean cloud it takes about a quarter of the network
#: everywhere's time (``results/speed.md``), on a noisy one the same. The survey tiles keep PCA
#: (``pipelines.config.TileConfig.normals``; ``results/survey_creases.md``).
DEFAULT_GATE: float | str = GATE_Z



def k_setting(method: str, k: int | str | None) -> str:
    """A name for the neighbourhood setting ``k`` of ``method`` in :func:`estimate_normals` that changes when the
    normals it gives do: the default resolved (``k450``, ``kauto-<hash of the rule>``)."""
    import hashlib

    family = method if method in CLASSICAL else "adafit"
    k = DEFAULT_K[family] if k is None else k
    rule = AUTO_RULE_OF[family]
    if k == "auto":
        return f"kauto-{hashlib.sha1(repr(AUTO_K_RULE[rule]).encode()).hexdigest()[:8]}"
    return f"k{k}"


def gate_setting(method: str, gate: float | str | None) -> str:
    """A name for the gate of ``method`` in :func:`estimate_normals` that changes when the normals it gives do: empty
    for the classical methods, else the default resolved, with :data:`adafit.constants.GATE_FLAT` and
    :data:`adafit.constants.GATE_CLEAN_K`, :data:`adafit.constants.GATE_PATCH_SHARE` and
    :data:`adafit.constants.GATE_PATCH_TYPICAL` (``gatez3-0.01-k16-p0.5-0.02``, ``gatenever``)."""
    from adafit.constants import GATE_CLEAN_K, GATE_FLAT, GATE_PATCH_SHARE, GATE_PATCH_TYPICAL

    if method in CLASSICAL:
        return ""
    gate = DEFAULT_GATE if parse_gate(gate) is None else parse_gate(gate)
    return ("gatenever" if gate == "never"
            else f"gatez{gate:g}-{GATE_FLAT:g}-k{GATE_CLEAN_K}-p{GATE_PATCH_SHARE:g}-{GATE_PATCH_TYPICAL:g}")


def precision_setting(method: str, precision: str = "float32", device: str = "auto") -> str:
    """A name for the network's precision of ``method`` in :func:`estimate_normals` on this machine: empty for the
    classical methods, else ``precision`` resolved (``float32``, ``bfloat16``), so that normals computed in one are
    not taken for the other's."""
    if method in CLASSICAL:
        return ""
    from adafit.inference import resolve_device, resolve_precision

    return resolve_precision(precision, resolve_device(device))


Progress = Callable[[int], None]


def available_methods() -> list[str]:
    """Names accepted by :func:`estimate_normals` on this machine (CGAL ones only where it is installed)."""
    from adafit.model.registry import available_models

    names = [m for m in CLASSICAL if not m.startswith("cgal") or cgal_available()]
    return names + available_models()


def parse_k(value) -> int | str | None:
    """A neighbourhood size as settings and flags give it: ``None`` (the method's default, :data:`DEFAULT_K`),
    ``"auto"``, or an integer >= 3 (``"24"`` and ``24.0`` too); ``ValueError`` otherwise."""
    if value is None or value == "auto":
        return value
    if isinstance(value, bool):
        raise ValueError(f"expected an integer >= 3 or 'auto', got {value!r}")
    try:
        k = int(value) if isinstance(value, str) else value
    except ValueError:
        raise ValueError(f"expected an integer >= 3 or 'auto', got {value!r}") from None
    if not isinstance(k, (int, np.integer, float)) or float(k) != int(k) or int(k) < 3:
        raise ValueError(f"expected an integer >= 3 or 'auto', got {value!r}")
    return int(k)


def parse_gate(value) -> float | str | None:
    """A gate as settings and flags give it: ``None`` (the method's default), ``"never"`` (the network at every
    point) or a number ``z`` >= 0 (``"3"`` too; :func:`adafit.gate.gate_fires`); ``ValueError`` otherwise."""
    if value is None or value == "never":
        return value
    try:
        z = float(value) if isinstance(value, (str, int, float, np.floating)) and not isinstance(value, bool) else None
    except ValueError:
        z = None
    if z is None or not z >= 0 or not np.isfinite(z):
        raise ValueError(f"expected a number >= 0, 'never' or null (the model's default), got {value!r}")
    return z


def _check_k(value):
    try:
        return parse_k(value)
    except ValueError:
        raise ValueError("expected an integer >= 3, auto, or null (the method's default)") from None


@dataclass
class NormalsConfig:
    """How normals are estimated (:func:`estimate_normals`): the settings of ``adafit.estimate`` and the jobs' ``normals``."""

    method: str = setting(DEFAULT_MODEL, check=text)
    """The shipped AdaFit model (``adafit-lite``), a classical method (``pca``, ``jet``, ``open3d``, ``cgal-jet``,
    ``cgal-pca``, ``cgal-vcm``), a checkpoint path, or, in the jobs on a shape with truth, ``gt``."""
    k: int | str | None = setting(None, check=_check_k)
    """Neighbourhood size: ``None`` for the method's default (:data:`DEFAULT_K`), ``auto`` (from the cloud's noise),
    or a count; for AdaFit the points its 512-point patch is drawn from (at least 512)."""
    smooth: str = setting(DEFAULT_SMOOTH, check=one_of(*SMOOTH_CHOICES))
    """``never``, ``auto`` (filter the normals over 256 neighbours on a cloud whose noise fills them) or ``always``."""
    gate: float | str | None = setting(None, check=parse_gate)
    """AdaFit models: where the network runs. ``None`` for the default (:data:`DEFAULT_GATE`), ``never`` (the network
    at every point), or a number z (on a clean cloud a point goes to the network where its PCA neighbourhood is
    thicker than the cloud's typical one by more than z fluctuations, PCA's normal elsewhere; on a noisy cloud every
    point does: :mod:`adafit.gate`; chosen on train: :data:`adafit.constants.GATE_Z`). Classical methods: ``None``."""
    precision: str = setting("float32", check=one_of(*PRECISIONS))
    """AdaFit models: the network's layers in ``float32`` (the default), ``bfloat16`` (CPU; faster where the CPU has
    bfloat16 dot products) or ``auto``: bfloat16 where it has them, else float32 (:data:`adafit.constants.PRECISIONS`)."""


def estimate_normals(
    points,
    method: str = DEFAULT_MODEL,
    *,
    k: int | str | None = None,
    query=None,
    order: int = 3,
    batch_size: int | None = None,
    device: str = "auto",
    progress: Progress | None = None,
    refit: int = 0,
    smooth: str = DEFAULT_SMOOTH,
    gate: float | str | None = None,
    precision: str = "float32",
) -> np.ndarray:
    """Unoriented unit normals of a point cloud.

    Parameters
    ----------
    points : (n, 3) float, finite, without duplicates
    method : the shipped AdaFit model (:data:`adafit.model.registry.DEFAULT_MODEL`, the default), a checkpoint path,
        or a classical method: ``pca``, ``jet``, ``open3d``, ``cgal-jet``, ``cgal-pca``, ``cgal-vcm``
    k : neighbourhood size of the classical methods, or ``"auto"`` (from the cloud's measured noise,
        :func:`auto_k`); for AdaFit models the support of their fixed-size patch (``support`` of
        :func:`adafit.inference.estimate_normals_adafit`): at least the patch size, or ``"auto"``
    query : (m,) int indices of the points whose normals are wanted; all points when None
    order : jet order for ``jet``
    batch_size : patches per batch (default: 2048 for the classical methods, ``ADAFIT_BATCH`` for AdaFit)
    device : torch device for AdaFit models (``auto``: CUDA when present)
    progress : called with the number of normals finished since the last call
    refit : robust re-weighted re-fits of the jet (``jet`` and AdaFit models; 0: plain least squares)
    smooth : ``"never"`` (the estimator's own normals), ``"auto"`` (the default): on a noisy cloud
        (:func:`smoothing_applies`) each normal is re-estimated from the estimator's normals of its ``SMOOTH_K``
        nearest points (:func:`adafit.geometry.normal_filter.filter_normals`), or ``"always"``: so on every cloud
    gate : AdaFit models: ``None`` (:data:`DEFAULT_GATE`, z = 3), ``"never"``: the network at every point; a number z:
        on a clean cloud the network only where PCA's neighbourhood is thicker than the cloud's typical one by more
        than z fluctuations (on half its patch where the cloud has no noise to speak of, :func:`adafit.gate.gate_patch`),
        PCA's elsewhere; on a noisy cloud the network everywhere (:mod:`adafit.gate`;
        :data:`adafit.constants.GATE_Z` as chosen on train).
        Classical methods take ``None`` only
    precision : AdaFit models: the network's layers in ``"float32"`` (the default), ``"bfloat16"`` (CPU), or
        ``"auto"``: bfloat16 where the CPU has bfloat16 dot products (:data:`adafit.constants.PRECISIONS`)

    Returns
    -------
    (m, 3) float64 unit normals (m = n without ``query``)
    """
    if not isinstance(method, str):
        raise ValueError(f"estimate_normals: expected a method name, got {type(method).__name__}")
    if smooth not in SMOOTH_CHOICES:
        raise ValueError(f"estimate_normals: expected smooth in {SMOOTH_CHOICES}, got {smooth!r}")
    k = parse_k(k)
    gate = parse_gate(gate)
    if gate is not None and method in CLASSICAL:
        raise ValueError(f"estimate_normals: gate applies to AdaFit models, got gate={gate!r} with method {method!r}")
    if precision not in PRECISIONS:
        raise ValueError(f"estimate_normals: expected precision in {PRECISIONS}, got {precision!r}")
    if query is not None and np.asarray(query).size == 0:  # nothing asked: the cloud is still checked
        pts = as_points(points, min_points=min_points(method, k))
        check_no_duplicates(pts)
        as_indices(query, len(pts))
        return np.empty((0, 3))
    tree = None
    if smooth != "never":
        pts = as_points(points, min_points=16)
        tree = cKDTree(pts)  # the gated path's patches are searched in it too
        figures = smoothing_figures(pts, tree=tree) if len(pts) >= SMOOTH_NOISE_K else None
        if smooth == "always" or (figures is not None and smoothing_gate(*figures)):
            return _smoothed(pts, method, query=query, progress=progress, tree=tree, k=k, order=order,
                             batch_size=batch_size, device=device, refit=refit, gate=gate, precision=precision)
    if not isinstance(refit, (int, np.integer)) or refit < 0:
        raise ValueError(f"estimate_normals: expected refit >= 0, got {refit!r}")
    if method not in CLASSICAL:
        from adafit.inference import ADAFIT_BATCH, estimate_normals_adafit

        network = {"batch_size": batch_size or ADAFIT_BATCH, "device": device, "refit": refit, "precision": precision,
                   "support": DEFAULT_K["adafit"] if k is None else k}
        gate = DEFAULT_GATE if gate is None else gate
        if gate == "never":
            return estimate_normals_adafit(points, method, query=query, progress=progress, **network)
        return _gated(points, method, gate, query=query, progress=progress, tree=tree, **network)
    if refit and method != "jet":
        raise ValueError(f"estimate_normals: refit applies to jet and AdaFit models, got method {method!r}")
    batch_size = batch_size or 2048
    k = DEFAULT_K[method] if k is None else k
    auto = isinstance(k, str) and k == "auto"
    if not auto and (not isinstance(k, (int, np.integer)) or k < 3):
        raise ValueError(f"estimate_normals: expected an integer neighbourhood size k >= 3 or 'auto', got {k!r}")
    pts = as_points(points, min_points=16 if auto else k)
    check_no_duplicates(pts)
    idx = np.arange(len(pts)) if query is None else as_indices(query, len(pts))
    tree = cKDTree(pts)  # one tree for the noise figure of k="auto" and the neighbourhoods
    if auto:
        k = auto_k(pts, method, tree=tree)
    if method in ("pca", "jet"):
        out = _over_patches(pts, idx, int(k), tree, batch_size, progress, method=method, order=order, refit=refit)
    else:
        # Whole-cloud libraries return arbitrary vectors on degenerate neighbourhoods: check ours first.
        _over_patches(pts, idx, int(k), tree, batch_size, None, method="pca", order=order)
        if method == "open3d":
            out = open3d_normals(pts, int(k))[idx]
        else:
            out = cgal_normals(pts, int(k), variant=method.split("-", 1)[1])[idx]
        if progress is not None:
            progress(len(idx))
    _check_result(out, method)
    return out


def min_points(method: str = DEFAULT_MODEL, k: int | str | None = None) -> int:
    """The fewest points :func:`estimate_normals` takes with ``method`` and ``k``: an AdaFit model's patch, else k
    (16 for ``"auto"``)."""
    if method not in CLASSICAL:
        from adafit.inference import model_patch_size

        return model_patch_size(method)
    k = DEFAULT_K[method] if k is None else parse_k(k)
    return 16 if isinstance(k, str) else int(k)


def smoothing_figures(points, *, tree: cKDTree | None = None) -> tuple[float, float]:
    """The two noise figures ``smooth="auto"`` decides on, for an (n, 3) cloud of at least ``SMOOTH_NOISE_K``
    points: ``estimate_noise(points, k=k).relative`` at k = ``SMOOTH_NOISE_K`` and at k = 16."""
    from adafit.geometry.noise import estimate_noise

    pts = as_points(points, min_points=SMOOTH_NOISE_K)
    tree = cKDTree(pts) if tree is None else tree
    return (estimate_noise(pts, k=SMOOTH_NOISE_K, tree=tree).relative, estimate_noise(pts, k=16, tree=tree).relative)


def smoothing_gate(wide: float, fine: float) -> bool:
    """Whether the figures of :func:`smoothing_figures` call for smoothing: the wide one above
    :data:`adafit.constants.SMOOTH_NOISE_GATE` and the 16-neighbour one above ``SMOOTH_MIN_FINE_FIGURE`` (a thin
    clean plate passes the first test, not the second)."""
    return wide > SMOOTH_NOISE_GATE and fine > SMOOTH_MIN_FINE_FIGURE


def smoothing_applies(points, *, tree: cKDTree | None = None) -> bool:
    """Whether ``smooth="auto"`` filters the normals of an (n, 3) cloud (:func:`smoothing_gate`); clouds of fewer
    than ``SMOOTH_NOISE_K`` points are never filtered."""
    pts = as_points(points, min_points=1)
    return len(pts) >= SMOOTH_NOISE_K and smoothing_gate(*smoothing_figures(pts, tree=tree))


def _smoothed(pts: np.ndarray, method: str, *, query, progress, tree: cKDTree, **options) -> np.ndarray:
    """The smoothed path of :func:`estimate_normals` (``smooth="always"``, or ``"auto"`` once the gate passes):
    the method's normals at the query points' ``SMOOTH_K`` nearest points, then filtered at the query points.
    The filter reads only those neighbours, so it runs on the sub-cloud they form, whose neighbourhoods of the
    query points are the same as the whole cloud's. ``tree``: built on ``pts``."""
    from adafit.geometry.knn import knn_points
    from adafit.geometry.normal_filter import filter_normals

    k = min(SMOOTH_K, len(pts))
    if query is None:
        first = estimate_normals(pts, method, progress=progress, smooth="never", **options)  # validates the cloud
        out = filter_normals(pts, first, k=k, sigma_angle=SMOOTH_SIGMA, mode="average", tree=tree)
    else:
        idx = as_indices(query, len(pts))
        needed = np.unique(knn_points(pts, pts[idx], k, tree=tree).idx)
        first = estimate_normals(pts, method, query=needed, smooth="never", **options)  # validates the cloud
        out = filter_normals(pts[needed], first, k=k, sigma_angle=SMOOTH_SIGMA, mode="average",
                             query=np.searchsorted(needed, idx))
        if progress is not None:
            progress(len(idx))
    _check_result(out, f"{method} (smoothed)")
    return out


def _gated(points, model: str, z: float, *, query, progress, tree: cKDTree | None = None, **network) -> np.ndarray:
    """The gated path of :func:`estimate_normals`: PCA's normals (``k="auto"``) where :func:`adafit.gate.gate_fires`
    does not fire, the model's (with ``network``, the options of :func:`adafit.inference.estimate_normals_adafit`)
    where it does, on :func:`adafit.gate.gate_patch` points. ``tree``: a KD-tree already built on ``points``."""
    from adafit.gate import gate_figures, gate_fires, gate_patch, network_everywhere
    from adafit.inference import check_batch_size, check_support, model_patch_size, network_normals

    patch = model_patch_size(model, network["device"], network["precision"])
    check_support(network["support"], patch)  # before the gate: an error must not depend on where it fires
    check_batch_size(network["batch_size"])
    pts = as_points(points, min_points=patch)
    check_no_duplicates(pts)
    idx = np.arange(len(pts)) if query is None else as_indices(query, len(pts))
    tree = cKDTree(pts) if tree is None else tree  # one tree for the gate and the network's patches
    k = auto_k(pts, "pca", tree=tree)
    if network_everywhere(k):  # the gate would send every point: no PCA pass
        return network_normals(pts, idx, model, tree=tree, progress=progress, **network)
    figures = gate_figures(pts, idx, tree=tree, k=k)
    hard = gate_fires(figures, z)
    out = figures.normals
    if progress is not None:
        progress(int((~hard).sum()))
    if hard.any():
        support = network["support"]
        support = auto_k(pts, "adafit", tree=tree) if isinstance(support, str) else support
        small, support = gate_patch(patch, figures.typical, support)
        out[hard] = network_normals(pts, idx[hard], model, tree=tree, progress=progress,
                                    **{**network, "support": support, "patch": small})
    log.debug("gate %.3g: %d of %d points to the network", z, int(hard.sum()), len(idx))
    _check_result(out, f"{model} (gated)")
    return out


def _over_patches(pts, idx, k, tree, batch_size, progress, *, method: str, order: int, refit: int = 0) -> np.ndarray:
    out = np.empty((len(idx), 3))
    for start in range(0, len(idx), batch_size):
        sl = slice(start, start + batch_size)
        patches = extract_patches(pts, idx[sl], k, tree=tree)
        if method == "pca":
            nrm = pca_patch_normals(patches.points)
        else:
            nrm = jet_patch_normals(patches.points, order=order, refit=refit)
        out[sl] = nrm.numpy()
        if progress is not None:
            progress(len(idx[sl]))
    return out


def _check_result(normals: np.ndarray, method: str) -> None:
    norm = np.linalg.norm(normals, axis=1)
    bad = ~np.isfinite(norm) | (np.abs(norm - 1) > 1e-6)
    if bad.any():
        raise ValueError(
            f"estimate_normals: {method} failed on {int(bad.sum())} point(s) (non-finite or zero normal), "
            f"first at query position {int(np.flatnonzero(bad)[0])}; the neighbourhood there is degenerate"
        )
