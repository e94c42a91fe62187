"""The pipeline stages: functions with typed inputs and outputs, cached by their inputs."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NamedTuple

import numpy as np

from adafit.geometry.cleaning import CleanedCloud, clean_cloud
from adafit.geometry.denoise import SurfaceTest, group_neighbours, guarded_update, neighbourhood_shape, surface_test
from adafit.geometry.noise import NoiseEstimate, estimate_noise
from adafit.geometry.orientation import ORIENTATION_VERSION, orient_normals
from adafit.geometry.poisson import PoissonMesh, lattice_cube, poisson_reconstruct
from adafit.geometry.support import Support, mesh_support, trim_unsupported
from adafit.geometry.surface_distance import (
    SurfaceDistance,
    mesh_distance,
    point_to_mesh,
    points_distance,
    reference_surface_distance,
)
from adafit.geometry.validate import as_normals, as_points
from adafit.normals import CLASSICAL, NormalsConfig, estimate_normals, gate_setting, k_setting, precision_setting
from adafit.normals import min_points as normals_min_points
from pipelines.cache import StageCache, fingerprint
from pipelines.config import CleanConfig, DenoiseConfig, EvalConfig, InputConfig, OrientConfig, PipelineConfig, PoissonConfig
from pipelines.source import Source

Progress = Callable[[int], None] | None


class ProgressEvent(NamedTuple):
    """What a job tells its ``progress`` callback: a stage's work done so far (``done`` of ``total`` points, total
    None when not counted), and when the stage has ended, its ``seconds`` (None while it runs)."""

    stage: str
    done: int
    total: int | None
    seconds: float | None = None


class StageTimer:
    """Times a job's stages and reports them to an optional ``progress(ProgressEvent)`` callback; prints nothing."""

    def __init__(self, progress: Callable[[ProgressEvent], None] | None = None):
        self.progress = progress
        self.times: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str, total: int | None = None) -> Iterator[Callable[[int], None]]:
        """``with timer.stage("normals", n) as update: ... update(k)`` (k more points done)."""
        t0 = time.perf_counter()
        done = 0

        def update(n: int) -> None:
            nonlocal done
            done += int(n)
            if self.progress is not None:
                self.progress(ProgressEvent(name, done, total))

        if self.progress is not None:
            self.progress(ProgressEvent(name, 0, total))
        yield update
        self.times[name] = round(time.perf_counter() - t0, 2)
        if self.progress is not None:
            self.progress(ProgressEvent(name, done, total, self.times[name]))


def _model_id(method: str) -> str:
    """The method name, or for a trained model the hash of its checkpoint file."""
    from adafit.model.registry import checkpoint_digest

    if method in CLASSICAL or method == "reference":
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


class JobStart(NamedTuple):
    """What both jobs' ``run`` begin with (:func:`start_job`): the settings, the cache, the stage timer, the source
    (class-filtered), its points with any synthetic noise, the noise width, the class counts and the start time."""

    cfg: PipelineConfig
    cache: StageCache
    timer: StageTimer
    src: Source
    points: np.ndarray
    width: float
    classes: dict | None
    t_start: float


def start_job(source, *, viewpoint, noise, seed: int, n_points: int, config: PipelineConfig | None, progress,
              cache: bool | StageCache, settings: dict) -> JobStart:
    """The ``load`` stage of both jobs: settings (``config`` with ``settings``' section overrides), the cache, and the
    source resolved (:func:`pipelines.source.as_source`), given its ``viewpoint``, class-filtered and with ``noise``."""
    from pipelines.source import as_source, noise_width, noisy_points

    t_start = time.perf_counter()
    cfg = config or PipelineConfig()
    cfg = cfg.updated(**settings) if settings else cfg
    cache = cache if isinstance(cache, StageCache) else StageCache(enabled=bool(cache))
    timer = StageTimer(progress)
    with timer.stage("load"):
        width = noise_width(noise)
        src = as_source(source, n_points=n_points, truth_from_file=width > 0)
        if viewpoint is not None:
            src = src.with_viewpoint(viewpoint)
        src, classes = stage_classes(src, cfg.input)
        if cfg.denoise.classes is not None:
            check_denoise_classes(point_classes(src, np.arange(len(src.points))), cfg.denoise)
        points = noisy_points(src.points, width, seed)
    return JobStart(cfg, cache, timer, src, points, width, classes, t_start)


def stage_classes(src: Source, cfg: InputConfig) -> tuple[Source, dict | None]:
    """The class filter, before cleaning: a LAS/LAZ source restricted to the classes ``cfg.classes`` (None: every
    class but low and high noise, 7 and 18), and the counts ``{"kept": {code: n}, "dropped": {code: n}}`` (None for
    an input without classes). ``src.rows`` then maps the kept points to the file's rows."""
    from adafit.data.survey import class_filter

    cls = None if src.survey is None else src.survey.dims.get("classification")
    if cls is None:
        if cfg.classes is not None:
            raise ValueError(f"setting input.classes: expected a classified input (LAS/LAZ) to select classes "
                             f"{','.join(map(str, cfg.classes))} from, got a {src.kind} without classes")
        return src, None
    cls = cls if src.rows is None else cls[src.rows]
    try:
        mask, counts = class_filter(cls, cfg.classes)
    except ValueError as exc:
        present = {int(c): int(n) for c, n in zip(*np.unique(cls, return_counts=True))}
        what = "the default (every class but noise 7, 18)" if cfg.classes is None else ",".join(map(str, cfg.classes))
        raise ValueError(f"setting input.classes: expected classes that leave points of {src.name}, got {what}; "
                         f"the file has classes {present}") from exc
    return (src if mask.all() else src.subset(mask)), counts


def is_airborne(points: np.ndarray, src: Source, ratio: float) -> bool:
    """Whether ``orient.method: auto`` takes ``up``: a LAS/LAZ/COPC input whose longer horizontal side (of
    ``points``, the cleaned cloud) exceeds ``ratio`` times its vertical extent."""
    if src.survey is None or src.survey.format not in ("las", "laz", "copc") or len(points) == 0:
        return False
    ext = points.max(0) - points.min(0)
    return bool(max(ext[0], ext[1]) > ratio * ext[2])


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


def stage_normals(cache: StageCache, points: np.ndarray, cfg: NormalsConfig, *, reference: np.ndarray | None = None,
                  progress: Progress = None) -> np.ndarray:
    """Unoriented normals (n, 3) of ``points`` by ``cfg.method`` (``reference``: the truth's normals, given)."""
    if cfg.method == "reference":
        if reference is None:
            raise ValueError("setting normals.method: 'reference' needs a shape with true normals, this one has none")
        return as_normals(reference, len(points), name="reference normals")
    key = fingerprint(points, cfg.method, _model_id(cfg.method), k_setting(cfg.method, cfg.k), cfg.smooth,
                      gate_setting(cfg.method, cfg.gate), precision_setting(cfg.method, cfg.precision))
    return cache.get("normals", key, lambda: {"n": estimate_normals(points, cfg.method, k=cfg.k, progress=progress,
                                                                   smooth=cfg.smooth, gate=cfg.gate,
                                                                   precision=cfg.precision)})["n"]


class NoiseDecision(NamedTuple):
    """noisy : the noise test's verdict; denoise : whether to denoise (``cfg.mode`` applied); estimate : the test's numbers."""

    noisy: bool
    denoise: bool
    estimate: NoiseEstimate


def noise_decision(points: np.ndarray, cfg: DenoiseConfig) -> NoiseDecision:
    """Is the cloud noisy, and is it to be denoised under ``cfg.mode`` (always / never / auto)?"""
    est = estimate_noise(points)
    noisy = est.thickness_per_diagonal > cfg.auto_threshold
    return NoiseDecision(bool(noisy), bool(noisy if cfg.mode == "auto" else cfg.mode == "always"), est)


class DenoiseOutcome(NamedTuple):
    """What :func:`stage_denoise` returns: the moved points (n, 3), their normals (n, 3, unoriented; estimated on the
    moved cloud) and the surface test of the input (:class:`adafit.geometry.denoise.SurfaceTest`: who moved, why the
    others stayed, each neighbourhood's noise estimate and bound)."""

    points: np.ndarray
    normals: np.ndarray
    test: SurfaceTest


def denoise_groups(classes: np.ndarray | None, n: int, cfg: DenoiseConfig) -> np.ndarray:
    """The denoising group of each point (its neighbourhoods' class), -1 where its class is not denoised.

    classes : (n,) ASPRS codes or None (no classes: one group). ``cfg.classes`` None: every class but vegetation and
    wires (:data:`adafit.data.survey.VEGETATION_CLASSES`, :data:`adafit.data.survey.WIRE_CLASSES`); codes 0 and 1
    (never classified, unclassified) form one group.
    """
    from adafit.data.survey import VEGETATION_CLASSES, WIRE_CLASSES

    if classes is None:
        return np.zeros(n, dtype=np.int64)
    c = np.asarray(classes).astype(np.int64)
    chosen = np.isin(c, cfg.classes) if cfg.classes is not None else ~np.isin(c, VEGETATION_CLASSES + WIRE_CLASSES)
    return np.where(chosen, np.where(c == 0, 1, c), -1)


def check_denoise_classes(classes: np.ndarray | None, cfg: DenoiseConfig) -> None:
    """``cfg.classes`` against a cloud's classes (n,) or None: a ``ValueError`` naming what the file has when it names
    a class the file lacks, or the input has no classes at all."""
    if cfg.classes is None:
        return
    if classes is None:
        raise ValueError(f"setting denoise.classes: expected a classified input (LAS/LAZ) to denoise classes "
                         f"{','.join(map(str, cfg.classes))} of, got one without classes")
    present = {int(c): int(m) for c, m in zip(*np.unique(classes, return_counts=True))}
    missing = [c for c in cfg.classes if c not in present]
    if missing:
        raise ValueError(f"setting denoise.classes: expected classes the input has, got {','.join(map(str, cfg.classes))}"
                         f" (no points of {','.join(map(str, missing))}); the input has classes {present}")


def range_directions(points: np.ndarray, cfg: DenoiseConfig, *, viewpoint: np.ndarray | None = None,
                     airborne: bool = False) -> np.ndarray | None:
    """(n, 3) unit range directions of ``points``, or None (``cfg.direction`` free, or no sensor known): the ray from
    the ``viewpoint`` ((3,) or (n, 3)) where one is known, else vertical for ``airborne`` data."""
    if cfg.direction == "free":
        return None
    if viewpoint is not None:
        d = np.asarray(points, dtype=np.float64) - np.asarray(viewpoint, dtype=np.float64)
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        return np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), np.array([0.0, 0.0, 1.0]))
    if airborne:
        return np.tile(np.array([0.0, 0.0, 1.0]), (len(points), 1))
    return None


def point_classes(src: Source, index: np.ndarray) -> np.ndarray | None:
    """The ASPRS class (m,) of each of the source's rows ``index`` (after cleaning), or None for an unclassified input."""
    cls = None if src.survey is None else src.survey.dims.get("classification")
    return None if cls is None else np.asarray(cls)[src.input_rows(index)]


class DenoisePlan(NamedTuple):
    """Where and how the denoising may move points: groups (n,) (:func:`denoise_groups`), directions (n, 3) or None
    (:func:`range_directions`)."""

    groups: np.ndarray
    directions: np.ndarray | None


def denoise_plan(points: np.ndarray, classes: np.ndarray | None, cfg: DenoiseConfig, *,
                 viewpoint: np.ndarray | None = None, airborne: bool = False) -> DenoisePlan:
    """:func:`check_denoise_classes`, then the groups and range directions of ``points`` (n, 3)."""
    check_denoise_classes(classes, cfg)
    return DenoisePlan(denoise_groups(classes, len(points), cfg),
                       range_directions(points, cfg, viewpoint=viewpoint, airborne=airborne))


def group_normals(cache: StageCache, points: np.ndarray, groups: np.ndarray, cfg: NormalsConfig, min_points: int, *,
                  progress: Progress = None) -> np.ndarray:
    """Normals (n, 3) of each group of at least ``min_points`` points estimated from its own points (zeros
    elsewhere): a roof's normals never see the crown above it."""
    out = np.zeros((len(points), 3))
    for label in np.unique(groups[groups >= 0]):
        rows = np.flatnonzero(groups == label)
        if len(rows) >= min_points:
            out[rows] = stage_normals(cache, points[rows], cfg, progress=progress)
    return out


def stage_denoise(cache: StageCache, points: np.ndarray, normals: np.ndarray | None, ncfg: NormalsConfig,
                  cfg: DenoiseConfig, *, groups: np.ndarray | None = None, directions: np.ndarray | None = None,
                  levels: dict | None = None, progress: Progress = None) -> DenoiseOutcome:
    """``cfg.rounds`` rounds of the guarded normal-guided update: each point within its own group
    (:func:`denoise_groups`; None: one group), along ``directions`` (:func:`range_directions`) where given, only
    where its neighbourhood is a resolved surface and never farther from the input than ``cfg.max_move`` noise
    estimates (:func:`adafit.geometry.denoise.surface_test`; ``levels``: {group: noise level} given, as a tiled run
    does). ``normals``: the input's normals, used when there is one group (else estimated per group). A group with
    fewer points than ``cfg.k`` (off the range: or than the normals need, :func:`adafit.normals.min_points`, an AdaFit
    patch) is held; in a tile that counts the tile's points of the group. Along a range the update's normals are the planes the
    surface test fitted (over the same neighbours, where a plane explains them): an estimator's normal from a wider
    patch tilts near an edge, and along the range that tilt turns the neighbours' offsets along the surface into a
    lift off it (research/experiments.md, 2026-12-21)."""
    n_pts = len(points)
    groups = np.zeros(n_pts, dtype=np.int64) if groups is None else np.asarray(groups, dtype=np.int64)
    if groups.shape != (n_pts,):
        raise ValueError(f"stage_denoise: expected groups ({n_pts},), got {groups.shape}")
    one_group = bool((groups == 0).all())
    along = directions is not None
    min_points = cfg.k if along or ncfg.method == "reference" else max(cfg.k, normals_min_points(ncfg.method, ncfg.k))

    def estimated(p):  # each group's normals from its own points (the truth's, given, for "reference")
        return np.asarray(normals, dtype=np.float64) if ncfg.method == "reference" else \
            group_normals(cache, p, groups, ncfg, min_points, progress=progress)

    n = None if along else np.asarray(normals, dtype=np.float64) if one_group and normals is not None else estimated(points)
    test = surface_test(points, groups, k=cfg.k, levels=levels, max_noise_ratio=cfg.max_noise_ratio,
                        quantile=cfg.noise_quantile, max_move=cfg.max_move, min_points=min_points, normals=n,
                        directions=directions)
    if along:
        n = test.plane
    p = points
    for r in range(cfg.rounds):
        nbr = test.neighbours if r == 0 else group_neighbours(p, groups, cfg.k)
        key = fingerprint(p, n, nbr, test.limit, directions, cfg.iterations, cfg.range_angle, points)
        p = cache.get("denoise", key, lambda p=p, n=n, nbr=nbr: {"p": guarded_update(
            p, n, nbr, test.limit, iterations=cfg.iterations, directions=directions, range_angle=cfg.range_angle,
            start=points)})["p"]
        if r + 1 < cfg.rounds:
            n = neighbourhood_shape(p, nbr).normal if along else estimated(p)
    out_normals = stage_normals(cache, p, ncfg, progress=progress) if ncfg.method != "reference" else n
    return DenoiseOutcome(p, out_normals, test)


def orientation_method(cfg: OrientConfig, viewpoint: np.ndarray | None, *, airborne: bool = False) -> str:
    """The orientation the stage uses: ``orient.method``, with ``auto`` resolved (``viewpoint`` where a sensor
    position is known, else ``up`` for airborne data (:func:`is_airborne`), else ``exterior``)."""
    if cfg.method == "auto":
        return "viewpoint" if viewpoint is not None else "up" if airborne else "exterior"
    if cfg.method == "viewpoint" and viewpoint is None:
        raise ValueError("setting orient.method: 'viewpoint' needs a sensor position (viewpoint), the input gives none")
    return cfg.method


def stage_orient(cache: StageCache, points: np.ndarray, normals: np.ndarray, cfg: OrientConfig, *,
                 reference: np.ndarray | None = None, viewpoint: np.ndarray | None = None,
                 airborne: bool = False) -> np.ndarray:
    """Consistently oriented normals by :func:`orientation_method` (``reference``: flipped to agree with the
    truth's normals of the same points; ``viewpoint``: (3,) or (n, 3) sensor positions; ``airborne``: ``auto``
    takes ``up``)."""
    method = orientation_method(cfg, viewpoint, airborne=airborne)
    if method == "reference":
        if reference is None:
            raise ValueError("setting orient.method: 'reference' needs a shape with true normals, this one has none")
        return orient_normals(points, normals, method="reference", reference=reference).normals
    if method == "viewpoint":
        key = fingerprint(points, normals, ORIENTATION_VERSION, "viewpoint", np.asarray(viewpoint, dtype=np.float64), cfg.k)
        return cache.get("orient", key, lambda: {"n": orient_normals(
            points, normals, method="viewpoint", viewpoint=viewpoint, k=cfg.k).normals})["n"]
    if method == "up":
        key = fingerprint(points, normals, ORIENTATION_VERSION, "up", cfg.k, cfg.up_min_z)
        return cache.get("orient", key, lambda: {"n": orient_normals(
            points, normals, method="up", k=cfg.k, up_min_z=cfg.up_min_z).normals})["n"]
    key = fingerprint(points, normals, ORIENTATION_VERSION, method, cfg.k, list(cfg.voxel_factors),
                      list(cfg.voxel_weights), cfg.min_vote_consistency, cfg.min_grid_agreement,
                      list(cfg.probe_steps))
    return cache.get("orient", key, lambda: {"n": orient_normals(
        points, normals, method=method, k=cfg.k, voxel_factors=tuple(cfg.voxel_factors),
        voxel_weights=tuple(cfg.voxel_weights), min_vote_consistency=cfg.min_vote_consistency,
        min_grid_agreement=cfg.min_grid_agreement, probe_steps=tuple(cfg.probe_steps)).normals})["n"]


class TrimmedMesh(NamedTuple):
    """The Poisson stage's result: ``mesh`` after both trims, the share of the density-trimmed mesh's area the
    support trim removed, and the octree depth the solve ran at (a lattice cube's own, else ``cfg.depth``)."""

    mesh: PoissonMesh
    support_trimmed_area: float
    depth: int


def stage_poisson(cache: StageCache, points: np.ndarray, normals: np.ndarray, cfg: PoissonConfig, *,
                  noisy: bool = False, data: np.ndarray | None = None, spacing: float | None = None,
                  frame_origin: np.ndarray | None = None) -> TrimmedMesh:
    """Screened Poisson, trimmed by ``cfg.noisy_trim_quantile`` on noisy clouds, else by ``cfg.trim_quantile``,
    then by support: vertices farther than ``cfg.support_trim`` spacings from ``data`` (default ``points``).
    ``frame_origin`` (3,): where the points' frame lies in the input's coordinates (the lattice of
    ``cfg.lattice`` is anchored there, at the input's origin, so that every cloud of a survey shares it)."""
    trim = cfg.noisy_trim_quantile if noisy else cfg.trim_quantile
    data = points if data is None else data
    # the thread count is in the key only when set: a threaded solve's mesh may differ from a one-thread one's
    threads = () if cfg.threads == 0 else (("threads", cfg.threads),)
    shift = np.zeros(3) if frame_origin is None else np.asarray(frame_origin, dtype=np.float64).reshape(3)
    lattice = () if cfg.lattice == 0 else (("lattice", cfg.lattice, *shift.tolist()),)
    key = fingerprint(points, normals, "poisson-v2", cfg.depth, cfg.scale, cfg.point_weight, trim, *threads, *lattice)

    cube = None
    if cfg.lattice > 0 and len(points):
        c = lattice_cube(points.min(0) + shift, points.max(0) + shift, cfg.lattice)
        cube = c._replace(origin=c.origin - shift)
    depth = cube.depth if cube is not None else cfg.depth

    def run():
        m = poisson_reconstruct(points, normals, depth=cfg.depth, scale=cfg.scale, point_weight=cfg.point_weight,
                                trim_quantile=trim, threads=cfg.threads or -1, cube=cube)
        return {"v": m.vertices, "f": m.faces, "d": m.densities}

    out = cache.get("poisson", key, run)
    if cfg.support_trim <= 0:
        return TrimmedMesh(PoissonMesh(out["v"], out["f"], out["d"]), 0.0, depth)
    t = trim_unsupported(out["v"], out["f"], data, factor=cfg.support_trim, spacing=spacing)
    if len(t.faces) == 0:
        raise ValueError("poisson reconstruction: no face of the mesh lies within "
                         f"{cfg.support_trim} spacings of the data (poisson.support_trim); inconsistent normals?")
    return TrimmedMesh(PoissonMesh(t.vertices, t.faces, out["d"][t.kept_vertices]), t.removed_area_share, depth)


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


def orientation_agreement(normals: np.ndarray, reference: np.ndarray | None) -> float | None:
    """Share of points whose normal has a positive dot product with the true normal (None without truth)."""
    return None if reference is None else float(((normals * reference).sum(1) > 0).mean())


def check_cloud(points: np.ndarray, name: str = "input cloud") -> np.ndarray:
    return as_points(points, name=name, min_points=16)
