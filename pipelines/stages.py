"""The pipeline stages: functions with typed inputs and outputs, cached by their inputs."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from adafit.geometry.cleaning import CleanedCloud, clean_cloud
from adafit.geometry.denoise import feature_safe_update, normal_guided_update
from adafit.geometry.noise import NoiseEstimate, estimate_noise
from adafit.geometry.orientation import ORIENTATION_VERSION, orient_normals
from adafit.geometry.poisson import PoissonMesh, poisson_reconstruct
from adafit.geometry.support import Support, mesh_support, trim_unsupported
from adafit.geometry.surface_distance import (
    SurfaceDistance,
    mesh_distance,
    point_to_mesh,
    points_distance,
    reference_surface_distance,
)
from adafit.geometry.validate import as_normals, as_points
from adafit.normals import CLASSICAL, estimate_normals, k_setting
from pipelines.cache import StageCache, fingerprint
from pipelines.config import CleanConfig, DenoiseConfig, EvalConfig, NormalsConfig, OrientConfig, PoissonConfig
from pipelines.source import Source

Progress = Callable[[int], None] | None


def _model_id(method: str) -> str:
    """The method name, or for a trained model the hash of its checkpoint file."""
    from adafit.model.registry import checkpoint_digest

    if method in CLASSICAL or method == "gt":
        return method
    return checkpoint_digest(method)[:16]


def local_origin(points: np.ndarray) -> np.ndarray:
    """The origin of the frame the pipelines compute in: the bounding-box centre of the finite rows (3,)
    float64 (coordinates far from the origin, e.g. UTM metres, would lose their precision in float32)."""
    p = np.asarray(points, dtype=np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        raise ValueError(f"input cloud: expected finite coordinates, got none in {len(points)} rows")
    return 0.5 * (p.min(0) + p.max(0))


def stage_clean(cache: StageCache, points: np.ndarray, cfg: CleanConfig) -> CleanedCloud:
    """The cleaning stage (:func:`adafit.geometry.cleaning.clean_cloud`); off: only checked."""
    if not cfg.enabled:
        pts = check_cloud(points)
        from adafit.geometry.support import point_spacing

        return CleanedCloud(pts, np.arange(len(pts)), {}, point_spacing(pts), 0.0)
    key = fingerprint(points, "clean-v1", cfg.merge_tolerance, cfg.outlier_ratio, cfg.outlier_global_ratio, cfg.outlier_k,
                      cfg.max_points)

    def run():
        c = clean_cloud(points, merge_tolerance=cfg.merge_tolerance, outlier_ratio=cfg.outlier_ratio,
                        outlier_global_ratio=cfg.outlier_global_ratio, outlier_k=cfg.outlier_k, max_points=cfg.max_points)
        return {"index": c.index, "removed": np.array([c.removed[k] for k in sorted(c.removed)]),
                "steps": np.array(sorted(c.removed)), "spacing": np.array(c.spacing), "voxel": np.array(c.voxel)}

    out = cache.get("clean", key, run)
    removed = {str(k): int(v) for k, v in zip(out["steps"], out["removed"])}
    idx = out["index"]
    return CleanedCloud(np.asarray(points, dtype=np.float64)[idx], idx, removed, float(out["spacing"]), float(out["voxel"]))


#: ``normals.smooth`` of the pipeline configs, as :func:`adafit.normals.estimate_normals` takes it.
SMOOTH_OPTIONS = {"never": None, "auto": "auto", "always": "always"}


def stage_normals(cache: StageCache, points: np.ndarray, cfg: NormalsConfig, *, gt: np.ndarray | None = None,
                  progress: Progress = None) -> np.ndarray:
    """Unoriented normals (n, 3) of ``points`` by ``cfg.method`` (``gt``: the given GT normals)."""
    if cfg.method == "gt":
        if gt is None:
            raise ValueError("--normals gt: this shape has no ground-truth normals")
        return as_normals(gt, len(points), name="GT normals")
    if cfg.smooth not in SMOOTH_OPTIONS:
        raise ValueError(f"normals.smooth: expected one of {tuple(SMOOTH_OPTIONS)}, got {cfg.smooth!r}")
    smooth = SMOOTH_OPTIONS[cfg.smooth]
    if cfg.method in CLASSICAL:
        k, setting = cfg.k, []
    else:
        k = _adafit_k(cfg.adafit_k)
        setting = [k_setting(cfg.method, k)]
    # unsmoothed classical normals keep the key they had before these options existed
    key = fingerprint(points, cfg.method, cfg.k, _model_id(cfg.method), *setting, *([cfg.smooth] if smooth else []))
    return cache.get("normals", key, lambda: {"n": estimate_normals(points, cfg.method, k=k, progress=progress,
                                                                   smooth=smooth)})["n"]


def _adafit_k(text: str) -> int | str:
    """``normals.adafit_k`` as :func:`adafit.normals.estimate_normals` takes it: ``auto`` or an integer."""
    text = str(text)
    if text.isdigit():
        return int(text)
    if text != "auto":
        raise ValueError(f"normals.adafit_k: expected 'auto' or an integer, got {text!r}")
    return text


class NoiseDecision(NamedTuple):
    """noisy : the noise test's verdict; denoise : whether to denoise (``cfg.mode`` applied); estimate : the test's numbers."""

    noisy: bool
    denoise: bool
    estimate: NoiseEstimate


def noise_decision(points: np.ndarray, cfg: DenoiseConfig) -> NoiseDecision:
    """Is the cloud noisy, and is it to be denoised under ``cfg.mode`` (always / never / auto)?"""
    if cfg.mode not in ("auto", "always", "never"):
        raise ValueError(f"denoise.mode: expected auto, always or never, got {cfg.mode!r}")
    est = estimate_noise(points)
    noisy = est.thickness_per_diagonal > cfg.auto_threshold
    return NoiseDecision(bool(noisy), bool(noisy if cfg.mode == "auto" else cfg.mode == "always"), est)


def stage_denoise(cache: StageCache, points: np.ndarray, normals: np.ndarray, ncfg: NormalsConfig, cfg: DenoiseConfig,
                  *, progress: Progress = None) -> tuple[np.ndarray, np.ndarray]:
    """``cfg.rounds`` rounds of the normal-guided update (feature-safe with ``cfg.k_wide``); returns the
    moved points and their last normals."""
    if cfg.k_wide and cfg.k_wide <= cfg.k:
        raise ValueError(f"denoise.k_wide: expected 0 or more than denoise.k ({cfg.k}), got {cfg.k_wide}")
    scale = estimate_noise(points).thickness if cfg.k_wide else 0.0
    p, n = points, normals
    for r in range(cfg.rounds):
        if cfg.k_wide:
            key = fingerprint(p, n, cfg.k, cfg.iterations, cfg.k_wide, scale, cfg.max_disagreement)
            p = cache.get("denoise", key, lambda p=p, n=n: {"p": feature_safe_update(
                p, n, k=cfg.k, k_wide=cfg.k_wide, iterations=cfg.iterations, scale=scale,
                max_disagreement=cfg.max_disagreement)})["p"]
        else:
            key = fingerprint(p, n, cfg.k, cfg.iterations)
            p = cache.get("denoise", key, lambda p=p, n=n: {"p": normal_guided_update(p, n, k=cfg.k, iterations=cfg.iterations)})["p"]
        if ncfg.method != "gt":
            n = stage_normals(cache, p, ncfg, progress=progress)
    return p, n


def orientation_method(cfg: OrientConfig, viewpoint: np.ndarray | None) -> str:
    """The orientation the stage uses: ``viewpoint`` where a sensor position is known and wanted, else ``cfg.method``."""
    return "viewpoint" if viewpoint is not None and cfg.use_viewpoint and cfg.method != "gt" else cfg.method


def stage_orient(cache: StageCache, points: np.ndarray, normals: np.ndarray, cfg: OrientConfig, *,
                 gt: np.ndarray | None = None, viewpoint: np.ndarray | None = None) -> np.ndarray:
    """Consistently oriented normals (``gt``: flipped to agree with the GT normals of the same points;
    toward ``viewpoint`` (3,) where it is given and ``cfg.use_viewpoint``)."""
    if cfg.method == "gt":
        if gt is None:
            raise ValueError("--orient gt: this shape has no ground-truth normals")
        return orient_normals(points, normals, method="reference", reference=gt).normals
    if orientation_method(cfg, viewpoint) == "viewpoint":
        key = fingerprint(points, normals, ORIENTATION_VERSION, "viewpoint", np.asarray(viewpoint, dtype=np.float64), cfg.k)
        return cache.get("orient", key, lambda: {"n": orient_normals(
            points, normals, method="viewpoint", viewpoint=viewpoint, k=cfg.k).normals})["n"]
    key = fingerprint(points, normals, ORIENTATION_VERSION, cfg.method, cfg.k, list(cfg.voxel_factors),
                      list(cfg.voxel_weights), cfg.min_vote_consistency, cfg.min_grid_agreement,
                      list(cfg.probe_steps))
    return cache.get("orient", key, lambda: {"n": orient_normals(
        points, normals, method=cfg.method, k=cfg.k, voxel_factors=tuple(cfg.voxel_factors),
        voxel_weights=tuple(cfg.voxel_weights), min_vote_consistency=cfg.min_vote_consistency,
        min_grid_agreement=cfg.min_grid_agreement, probe_steps=tuple(cfg.probe_steps)).normals})["n"]


class TrimmedMesh(NamedTuple):
    """The Poisson stage's result: ``mesh`` after both trims, and the share of the density-trimmed
    mesh's area the support trim removed."""

    mesh: PoissonMesh
    support_trimmed_area: float


def stage_poisson(cache: StageCache, points: np.ndarray, normals: np.ndarray, cfg: PoissonConfig, *,
                  noisy: bool = False, data: np.ndarray | None = None, spacing: float | None = None) -> TrimmedMesh:
    """Screened Poisson, trimmed by ``cfg.noisy_trim_quantile`` on noisy clouds, else by ``cfg.trim_quantile``,
    then by support: vertices farther than ``cfg.support_trim`` spacings from ``data`` (default ``points``)."""
    trim = cfg.noisy_trim_quantile if noisy else cfg.trim_quantile
    data = points if data is None else data
    key = fingerprint(points, normals, "poisson-v2", cfg.depth, cfg.scale, cfg.point_weight, trim)

    def run():
        m = poisson_reconstruct(points, normals, depth=cfg.depth, scale=cfg.scale, point_weight=cfg.point_weight,
                                trim_quantile=trim)
        return {"v": m.vertices, "f": m.faces, "d": m.densities}

    out = cache.get("poisson", key, run)
    if cfg.support_trim <= 0:
        return TrimmedMesh(PoissonMesh(out["v"], out["f"], out["d"]), 0.0)
    t = trim_unsupported(out["v"], out["f"], data, factor=cfg.support_trim, spacing=spacing)
    if len(t.faces) == 0:
        raise ValueError("poisson reconstruction: no face of the mesh lies within "
                         f"{cfg.support_trim} spacings of the data (poisson.support_trim); inconsistent normals?")
    return TrimmedMesh(PoissonMesh(t.vertices, t.faces, out["d"][t.kept_vertices]), t.removed_area_share)


def stage_support(mesh: PoissonMesh, data: np.ndarray, spacing: float, samples: int) -> Support:
    """The no-ground-truth figures of the mesh against the data it was made from (:func:`mesh_support`)."""
    return mesh_support(mesh.vertices, mesh.faces, data, spacing=spacing, samples=samples)


def stage_evaluate(mesh: PoissonMesh, source: Source, cfg: EvalConfig) -> tuple[SurfaceDistance | None, np.ndarray | None]:
    """Surface distances to the truth and the per-vertex distance (for the picture), / GT diagonal;
    (None, None) for a source without truth."""
    if not source.has_truth:
        return None, None
    if source.mesh is not None:
        gv, gf = source.mesh
        dist = mesh_distance(mesh.vertices, mesh.faces, gv, gf, n_samples=cfg.samples, coverage_tol=cfg.coverage_tol)
        per_vertex = point_to_mesh(mesh.vertices, gv, gf)
        diag = float(np.linalg.norm(gv.max(0) - gv.min(0)))
    else:
        ref_normals = source.normals if source.normals is not None and len(source.normals) == len(source.reference) else None
        dist = points_distance(mesh.vertices, mesh.faces, source.reference, n_samples=cfg.samples, coverage_tol=cfg.coverage_tol,
                               reference_normals=ref_normals)
        per_vertex = reference_surface_distance(mesh.vertices, source.reference, normals=ref_normals)
        diag = source.diagonal
    return dist, per_vertex / diag


def orientation_agreement(normals: np.ndarray, gt: np.ndarray | None) -> float | None:
    """Share of points whose normal has a positive dot product with the GT normal (None without GT)."""
    return None if gt is None else float(((normals * gt).sum(1) > 0).mean())


def check_cloud(points: np.ndarray, name: str = "input cloud") -> np.ndarray:
    return as_points(points, name=name, min_points=16)
