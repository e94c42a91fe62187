"""Point-cloud denoising: ``python -m pipelines.denoise [--shape netsuke] [--noise med]``.

A user's file is denoised as it is (synthetic noise only with ``--noise``), after the cleaning stage,
by the normal-guided update of Lu et al. 2020 driven by the configured normals, where the noise can explain a
move (:mod:`adafit.geometry.denoise`: each class against its own points, vegetation and wires held, only on
resolved surfaces, along the range where the sensor is known, never beyond 3 noise estimates); the output is the
denoised cloud (PLY in the file's coordinates, with oriented normals and the file's colours) and a
report, per class, of how far the points moved (in the input's units), how many were held and why, and the noise
level measured. A survey file (LAS/LAZ/COPC/E57)
comes back as a survey file instead of the PLY: ``denoised.las`` for a ``.las`` input, ``denoised.laz`` for the others,
with every dimension of each kept row (classification, intensity, GPS time, extra bytes ...), the input's point
format, scale, offset and VLRs (CRS included), and the normals as the extra bytes ``NormalX/Y/Z`` (PDAL's names);
its low/high-noise classes (7, 18) are dropped first unless ``--classes`` says otherwise.

On a benchmark shape (medium noise by default) each method denoises the same noisy cloud: the Lu et
al. update driven by AdaFit or PCA normals (normals re-estimated each round), and, where the
``cgal`` package is present, CGAL's jet smoothing and bilateral smoothing; the report adds the
point-to-surface distance before and after (units of the GT diagonal) and the Chamfer distance to
the clean cloud.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from adafit.geometry.knn import query_tree
from pipelines.reconstruct import survey_markdown, survey_summary
from pipelines.source import Source

if TYPE_CHECKING:  # the heavy modules (scipy, Open3D, torch) are imported when a job runs
    from adafit.geometry.denoise import SurfaceTest
    from pipelines.cache import StageCache
    from pipelines.config import PipelineConfig
    from pipelines.stages import DenoisePlan, ProgressEvent


def surface_distance(points: np.ndarray, src: Source) -> np.ndarray:
    """Distance of each point to the true surface (exact with a mesh, else to the nearest reference point), / diagonal."""
    from scipy.spatial import cKDTree

    from adafit.geometry.surface_distance import point_to_mesh

    if src.mesh is not None:
        v, f = src.mesh
        return point_to_mesh(points, v, f) / float(np.linalg.norm(v.max(0) - v.min(0)))
    return query_tree(cKDTree(src.reference), points)[0] / src.diagonal


def chamfer(a: np.ndarray, b: np.ndarray, diag: float) -> float:
    """Mean nearest-neighbour distance a->b plus b->a, halved, / diagonal."""
    from scipy.spatial import cKDTree

    return float((query_tree(cKDTree(b), a)[0].mean() + query_tree(cKDTree(a), b)[0].mean()) / 2 / diag)


def no_truth_figures(before: np.ndarray, after: np.ndarray, spacing: float) -> dict:
    """What a denoising did, without ground truth: how far the points moved and the cloud's thickness
    (:func:`adafit.geometry.noise.estimate_noise`, RMS distance of 16 neighbours to their plane) before
    and after, all in spacings of the input cloud."""
    from adafit.geometry.noise import estimate_noise

    moved = np.linalg.norm(after - before, axis=1) / spacing
    return {"moved_mean": float(moved.mean()), "moved_p95": float(np.quantile(moved, 0.95)), "moved_max": float(moved.max()),
            "thickness_before": estimate_noise(before).thickness / spacing,
            "thickness_after": estimate_noise(after).thickness / spacing}


def stage_normals(*args, **kwargs):
    """:func:`pipelines.stages.stage_normals`, imported when first called (this module loads without scipy/torch)."""
    from pipelines.stages import stage_normals as stage

    return stage(*args, **kwargs)


def stage_denoise(*args, **kwargs):
    """:func:`pipelines.stages.stage_denoise`, imported when first called."""
    from pipelines.stages import stage_denoise as stage

    return stage(*args, **kwargs)


def denoise_with(method: str, noisy: np.ndarray, cfg: PipelineConfig, cache: StageCache, progress=None, *,
                 plan: DenoisePlan | None = None, levels: dict | None = None):
    """Denoised points by one method: ``lu:<normals>`` (e.g. ``lu:adafit-lite``; the guarded update of
    :func:`pipelines.stages.stage_denoise` with ``plan``'s groups and range directions), ``cgal-jet-smooth``,
    ``cgal-bilateral`` (CGAL's, as they come: comparisons). Returns (points, unoriented normals or None for CGAL's
    methods, the surface test or None)."""
    from adafit.geometry.denoise import cgal_bilateral_smooth, cgal_jet_smooth
    from adafit.normals import NormalsConfig
    from pipelines.cache import fingerprint

    if method.startswith("lu:"):
        ncfg = dataclasses.replace(cfg.normals, method=method[3:])  # the config's other normals settings stand
        groups = None if plan is None else plan.groups
        one_group = groups is None or bool((groups == 0).all())
        along = plan is not None and plan.directions is not None  # the update's normals: the test's planes
        n = stage_normals(cache, noisy, ncfg, progress=progress) if one_group and not along else None
        return stage_denoise(cache, noisy, n, ncfg, cfg.denoise, groups=groups,
                             directions=None if plan is None else plan.directions, levels=levels, progress=progress)
    if method == "cgal-jet-smooth":
        key = fingerprint(noisy, method, 30)
        p = cache.get("cgal-smooth", key, lambda: {"p": cgal_jet_smooth(noisy, k=30)})["p"]
        return p, None, None
    if method == "cgal-bilateral":
        n = stage_normals(cache, noisy, NormalsConfig(method="pca", k=cfg.normals.k, smooth="never"))
        key = fingerprint(noisy, n, method, cfg.denoise.k)
        p = cache.get("cgal-smooth", key, lambda: {"p": cgal_bilateral_smooth(noisy, n, k=cfg.denoise.k)})["p"]
        return p, None, None
    raise ValueError(f"methods: expected lu:<normals>, cgal-jet-smooth or cgal-bilateral, got {method!r}")


def held_notes(test) -> list[str]:
    """The report's note when the surface test left nothing to move (not a failure: the cloud is returned as it came)."""
    from adafit.geometry.denoise import HELD_REASONS

    if test is None or (test.held == 0).any():
        return []
    why = ", ".join(f"{int((test.held == r).sum()):,} {w}" for r, w in HELD_REASONS.items() if (test.held == r).any())
    return [f"nothing was denoised: no point passed the surface test ({why})"]


def class_label(code: int | None) -> str:
    """A class's name in reports: ``"2 ground"`` for an ASPRS code, ``"all"`` for an unclassified cloud."""
    from adafit.data.survey import ASPRS_CLASSES

    names = {v: k for k, v in ASPRS_CLASSES.items()}
    return "all" if code is None else f"{code} {names.get(int(code), 'class')}".replace("_", " ")


def move_figures(before: np.ndarray, after: np.ndarray, classes: np.ndarray | None, test=None) -> dict:
    """Per class (:func:`class_label`; one ``all`` without classes): points, how far they moved in the input's units
    (median, p99, max), how many were held and why (:data:`adafit.geometry.denoise.HELD_REASONS`), and with the
    surface test its noise level and the largest move in noise estimates (never above ``denoise.max_move``)."""
    from adafit.geometry.denoise import HELD_REASONS

    moved = np.linalg.norm(np.asarray(after) - np.asarray(before), axis=1)
    codes = [None] if classes is None else [int(c) for c in np.unique(classes)]
    out = {}
    for code in codes:
        rows = np.ones(len(moved), bool) if code is None else np.asarray(classes) == code
        m = moved[rows]
        row = {"points": int(rows.sum()), "moved_median": float(np.median(m)) if len(m) else 0.0,
               "moved_p99": float(np.quantile(m, 0.99)) if len(m) else 0.0, "moved_max": float(m.max()) if len(m) else 0.0}
        if test is not None:
            held = test.held[rows]
            row["held"] = {why: int((held == r).sum()) for r, why in HELD_REASONS.items() if (held == r).any()}
            live = held == 0
            row["noise_level"] = float(test.level[rows].max()) if rows.any() else 0.0
            row["noise_median"] = float(np.median(test.noise[rows][live])) if live.any() else None
            est = test.noise[rows]
            ratio = np.where(est > 0, m / np.where(est > 0, est, 1.0), np.where(m > 0, np.inf, 0.0))
            row["moved_per_noise_max"] = float(ratio.max()) if len(ratio) else 0.0
        out[class_label(code)] = row
    return out


def default_methods(normals: str) -> list[str]:
    from adafit.baselines import cgal_available

    methods = [f"lu:{normals}"] + (["lu:pca"] if normals != "pca" else [])
    return methods + (["cgal-jet-smooth", "cgal-bilateral"] if cgal_available() else [])


@dataclass(frozen=True)
class DenoiseReport:
    """The figures of one denoising (``report.json`` holds :meth:`to_dict`).

    results : per method (and ``noisy input``): how far points moved and the thickness before and after, in
        spacings of the input cloud; with truth also the mean and RMSE distance to the surface and the Chamfer
        distance to the clean cloud (/ the truth's diagonal); seconds
    cleaning : rows removed per step, points kept, spacing
    classes : a LAS/LAZ input's class filter, ``{"kept": {code: n}, "dropped": {code: n}}``, else None
    survey : a survey input's format, point format, version, invalid rows, dimensions and CRS, else None
    orientation : the orientation method of the output normals
    direction : how the points were allowed to move: ``vertical`` (airborne), ``along the ray to the viewpoint``, ``free``
    """

    shape: str
    kind: str
    input_rows: int
    points: int
    noise_width: float
    seed: int
    methods: list
    config: dict
    cleaning: dict
    frame_origin: list
    distance_mode: str | None
    results: dict
    wall_seconds: float
    classes: dict | None = None
    survey: dict | None = None
    notes: list = field(default_factory=list)
    orientation: str | None = None
    direction: str | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class DenoiseResult:
    """What :func:`run` returns, in the input's own coordinates (float64).

    points : (n, 3) the denoised cloud of the first method; normals : (n, 3) its oriented unit normals, or None
        (CGAL's smoothers give none); colors : (n, 3) uint8 or None; index : (n,) the input row of each point (a
        survey file's row: ``source.survey`` dims ``[index]``)
    clouds : every method's (points, normals or None, per-point distance to the truth or None)
    noisy : (n, 3) the cleaned input the methods started from; before : (n,) its distance to the truth, or None
    report : the figures (:class:`DenoiseReport`)
    test : the first method's surface test (:class:`adafit.geometry.denoise.SurfaceTest`), None for CGAL's
    """

    points: np.ndarray
    normals: np.ndarray | None
    colors: np.ndarray | None
    index: np.ndarray
    clouds: dict
    noisy: np.ndarray
    before: np.ndarray | None
    report: DenoiseReport
    source: Source | None = None
    test: SurfaceTest | None = None


def run(source, *, viewpoint=None, noise=None, seed: int = 0, n_points: int = 100_000, methods: list[str] | None = None,
        config: PipelineConfig | None = None, progress: Callable[[ProgressEvent], None] | None = None,
        cache: bool | StageCache = True, classes: np.ndarray | None = None, airborne: bool | None = None,
        noise_levels: dict | None = None, **settings) -> DenoiseResult:
    """Denoise a cloud: clean -> normals -> the normal-guided update of Lu et al. 2020 -> oriented normals.

    Parameters
    ----------
    source : an (n, 3) array of points as scanned, an Open3D or trimesh cloud, a file path, a benchmark mesh or
        PCPNet name, or a :class:`pipelines.source.Source`
    viewpoint : (3,) sensor position, to orient the output normals
    noise : synthetic noise added first (``low``, ``med``, ``high`` or a width); seed : its seed
    n_points : points sampled from a mesh file
    methods : ``lu:<normals>`` (the update driven by those normals), ``cgal-jet-smooth``, ``cgal-bilateral``;
        default ``lu:<normals.method>``
    config, progress, cache, settings : as :func:`pipelines.reconstruct.run`
    classes : (n,) ASPRS codes of an array ``source``'s points (a survey file's own are read from it)
    airborne : whether the moves run vertically (None: LAS/LAZ wider than high, :func:`pipelines.stages.is_airborne`)
    noise_levels : {group: level} of the surface test, given (a tiled run's, from the whole survey), else measured

    Returns
    -------
    :class:`DenoiseResult`; nothing is written and nothing printed (:func:`write_outputs` writes a run folder).
    """
    from adafit.geometry.noise import estimate_noise
    from pipelines.stages import denoise_plan, is_airborne, orientation_method, stage_orient, start_job

    for m in methods or ():
        if not (m.startswith("lu:") or m in ("cgal-jet-smooth", "cgal-bilateral")):
            raise ValueError(f"methods: expected lu:<normals>, cgal-jet-smooth or cgal-bilateral, got {m!r}")
    job = start_job(source, viewpoint=viewpoint, noise=noise, seed=seed, n_points=n_points, config=config,
                    progress=progress, cache=cache, settings=settings)
    cfg, cache, timer, src, raw, width, class_counts, t_start = job
    if classes is not None and np.shape(classes) != (len(raw),):
        raise ValueError(f"classes: expected one class per input point ({len(raw)},), got {np.shape(classes)}")
    methods = list(methods or [f"lu:{cfg.normals.method}"])
    with timer.stage("clean"):
        origin, local_src, clean, codes = cleaned_input(src, raw, cfg, cache, classes)
    noisy = clean.points
    colors = None if src.colors is None else src.colors[clean.index]
    vp = local_src.viewpoint
    if vp is not None and vp.ndim == 2:
        vp = vp[clean.index]
    airborne = is_airborne(noisy, src, cfg.orient.up_extent_ratio) if airborne is None else airborne
    plan = denoise_plan(noisy, codes, cfg.denoise, viewpoint=vp, airborne=airborne)
    truth_pts = local_src.points[np.isfinite(local_src.points).all(1)] if local_src.has_truth else None
    rows: dict = {"noisy input": {"seconds": 0.0, "thickness": estimate_noise(noisy).thickness / clean.spacing}}
    before = None
    if local_src.has_truth:
        before = surface_distance(noisy, local_src)
        rows["noisy input"].update({"mean": float(before.mean()), "rmse": float(np.sqrt((before**2).mean())),
                                    "chamfer": chamfer(noisy, truth_pts, local_src.diagonal)})
    clouds, tests = {}, {}
    for m in methods:
        t0 = time.perf_counter()
        with timer.stage(m, len(noisy) * (1 + cfg.denoise.rounds)) as prog:
            out, nrm, test = denoise_with(m, noisy, cfg, cache, progress=prog, plan=plan, levels=noise_levels)
            if nrm is not None:
                nrm = stage_orient(cache, out, nrm, cfg.orient, viewpoint=vp, airborne=airborne)
        row = no_truth_figures(noisy, out, clean.spacing)
        row["classes"] = move_figures(noisy, out, codes, test)
        tests[m] = test
        d = None
        if local_src.has_truth:
            d = surface_distance(out, local_src)
            row.update({"mean": float(d.mean()), "rmse": float(np.sqrt((d**2).mean())),
                        "chamfer": chamfer(out, truth_pts, local_src.diagonal)})
        row["seconds"] = round(time.perf_counter() - t0, 1)
        rows[m] = row
        clouds[m] = (out + origin, nrm, d)
    report = DenoiseReport(
        shape=src.name, kind=src.kind, input_rows=len(raw), points=len(noisy), noise_width=width, seed=seed,
        methods=methods, config=cfg.to_dict(),
        cleaning={"removed": clean.removed, "kept": len(clean.index), "spacing": clean.spacing},
        frame_origin=[float(v) for v in origin],
        distance_mode=None if not local_src.has_truth else
        ("exact point-to-mesh" if src.mesh is not None else "nearest reference point"),
        results=rows, wall_seconds=round(time.perf_counter() - t_start, 2), classes=class_counts, survey=survey_summary(src),
        notes=list(src.notes) + held_notes(tests[methods[0]]),
        direction="free" if plan.directions is None else "along the ray to the viewpoint" if vp is not None else "vertical",
        orientation=orientation_method(cfg.orient, vp, airborne=airborne))
    first = clouds[methods[0]]
    return DenoiseResult(first[0], first[1], colors, src.input_rows(clean.index), clouds, noisy + origin, before, report,
                         src, tests[methods[0]])


def cleaned_input(src: Source, raw: np.ndarray, cfg: PipelineConfig, cache: StageCache, classes: np.ndarray | None):
    """The cleaning stage of :func:`run` in a frame centred on the cloud: (origin (3,), the source in that frame, the
    cleaned cloud, each kept point's class or None); ``classes``: an array source's own (n,)."""
    from pipelines.stages import local_origin, point_classes, stage_clean

    origin = local_origin(raw)
    clean = stage_clean(cache, raw - origin, cfg.clean)
    codes = point_classes(src, clean.index) if classes is None else np.asarray(classes)[clean.index]
    return origin, src.translated(-origin), clean, codes


def noise_histograms(source, core: np.ndarray, *, classes: np.ndarray | None = None,
                     config: PipelineConfig | None = None, **settings) -> dict[int, np.ndarray]:
    """Per denoising group, the :func:`adafit.geometry.denoise.noise_histogram` of the surface test's noise estimates
    of the points ``core`` (n,) bool, on the cloud :func:`run` would denoise with the same arguments: a survey's tiles'
    histograms add up to the whole cloud's, and the levels taken from their sum (:func:`noise_levels`) are the ones
    an untiled run measures."""
    from adafit.geometry.denoise import group_neighbours, neighbourhood_shape, noise_histogram
    from pipelines.stages import denoise_groups, start_job

    job = start_job(source, viewpoint=None, noise=None, seed=0, n_points=100_000, config=config, progress=None,
                    cache=False, settings=settings)
    cfg, cache, _, src, raw = job[:5]
    _, _, clean, codes = cleaned_input(src, raw, cfg, cache, classes)
    groups = denoise_groups(codes, len(clean.points), cfg.denoise)
    noise = neighbourhood_shape(clean.points, group_neighbours(clean.points, groups, cfg.denoise.k)).noise
    keep = np.asarray(core, dtype=bool)[clean.index]
    return {int(g): noise_histogram(noise[keep & (groups == g)]) for g in np.unique(groups[groups >= 0])}


def noise_levels(histograms: list[dict[int, np.ndarray]], *, config: PipelineConfig | None = None) -> dict[int, float]:
    """The surface test's noise level of each group from parts' :func:`noise_histograms` (summed): the
    ``denoise.noise_quantile``, for the groups of at least ``denoise.k`` points."""
    from adafit.geometry.denoise import noise_level
    from pipelines.config import PipelineConfig

    d = (config or PipelineConfig()).denoise
    total: dict[int, np.ndarray] = {}
    for part in histograms:
        for g, h in part.items():
            total[int(g)] = total.get(int(g), 0) + np.asarray(h)
    return {g: noise_level(h, d.noise_quantile) for g, h in sorted(total.items()) if h.sum() >= d.k}


def output_suffix(survey_format: str | None) -> str:
    """The denoised cloud's suffix: ``.ply``, or for a survey input ``.las`` (a LAS input) or ``.laz`` (LAZ, COPC,
    and E57, which is not written)."""
    return ".ply" if survey_format is None else ".las" if survey_format == "las" else ".laz"


def output_names(methods: list[str], suffix: str = ".ply") -> dict[str, str]:
    """The file each method's cloud is written to: ``denoised<suffix>`` for one method, else
    ``denoised_<method><suffix>``."""
    return {m: f"denoised_{m.replace(':', '_')}{suffix}" if len(methods) > 1 else f"denoised{suffix}" for m in methods}


def write_outputs(result: DenoiseResult, out: Path | None = None, *, inputs: tuple[Path, ...] = (),
                  report_page: bool = True) -> Path:
    """Denoised clouds (PLY in the input's coordinates, with normals and colours; for a survey input LAS/LAZ with
    every dimension of the kept rows and the normals as ``NormalX/Y/Z``: :func:`output_suffix`), report and picture
    in a run folder (default ``outputs/denoise/<shape>-<noise>``), with ``report_page`` the 3D page ``report.html``
    (:mod:`pipelines.report_page`); written beside it first and moved in only once every file is complete. Returns
    the folder."""
    from adafit.data.io import staged_dir, write_ply
    from adafit.data.root import PROJECT_ROOT
    from adafit.data.survey import write_las

    r = result.report
    noise = f"noise{r.noise_width:g}" if r.noise_width else "as-is"
    run_dir = Path(out) if out is not None else PROJECT_ROOT / "outputs" / "denoise" / f"{r.shape}-{noise}"
    survey = None if result.source is None else result.source.survey
    names = output_names(r.methods, output_suffix(None if survey is None else survey.format))
    for inp in inputs:
        if inp.resolve() in [(run_dir / n).resolve() for n in [*names.values(), "report.json", "report.md", "report.html"]]:
            raise ValueError(f"out: the outputs would overwrite the input {inp}; choose another folder")
    report = r.to_dict()
    report["outputs"] = {m: str(run_dir / n) for m, n in names.items()}
    report["output_dir"] = str(run_dir)
    with staged_dir(run_dir) as tmp:
        for m, (pts, nrm, _) in result.clouds.items():
            if survey is not None:
                write_las(tmp / names[m], survey, pts, result.index, normals=nrm)
            else:
                write_ply(tmp / names[m], pts, normals=nrm, colors=result.colors)
        noisy = result.noisy
        if result.before is not None:
            panels = {m: (p, d) for m, (p, _, d) in result.clouds.items()}
            plot_denoise(noisy, result.before, panels, tmp / "denoise.png", title=f"{r.shape}: distance to the surface",
                         label="distance / diagonal")
        else:
            spacing = r.cleaning["spacing"]
            moved = {m: (p, np.linalg.norm(p - noisy, axis=1) / spacing) for m, (p, _, _) in result.clouds.items()}
            plot_denoise(noisy, np.zeros(len(noisy)), moved, tmp / "denoise.png", label="moved (spacings)",
                         title=f"{r.shape}: how far each point moved", vmax=float(max(
                             np.quantile(v, 0.95) for _, v in moved.values()) or 1.0))
        if report_page:
            from pipelines.report_page import page_for_denoise

            t1 = time.perf_counter()
            page_for_denoise(result, tmp, [*names.values(), "report.json", "report.md", "denoise.png"], require_existing=False)
            report["report_page_seconds"] = round(time.perf_counter() - t1, 2)
        (tmp / "report.json").write_text(json.dumps(report, indent=1))
        (tmp / "report.md").write_text("\n".join(report_markdown(report)))
    return run_dir


def report_markdown(report: dict) -> list[str]:
    """The Markdown report of a :class:`DenoiseReport`'s dict."""
    rows = report["results"]
    spacing = report["cleaning"]["spacing"]
    dn = report["config"]["denoise"]
    head = (f"# Denoising {report['shape']} ({report['kind']}), "
            f"{'synthetic noise width ' + str(report['noise_width']) if report['noise_width'] else 'as scanned'}")
    removed = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in report["cleaning"]["removed"].items() if v) or "nothing"
    orient = f" Output normals oriented {report['orientation']}." if report.get("orientation") else ""
    orient += f" Points move {report['direction']}." if report.get("direction") else ""
    notes = [f"Note: {n}." for n in report.get("notes", []) if n.startswith("nothing was denoised")]
    md = [head, "", f"{report['input_rows']} input rows; cleaning removed {removed}; spacing {spacing:.4g}. Lu et al. "
          f"update: {dn['rounds']} rounds x {dn['iterations']} iterations, K = {dn['k']}.{orient}", "",
          *[ln.replace(" (`mesh.prj`)", " (kept in the output's VLRs)") for ln in survey_markdown(report)],
          *([*notes, ""] if notes else []),
          "How far the points moved, per class, in the input's units; held: points not moved, and why (a point "
          f"moves only where a plane explains its {dn['k']} nearest of its class to within {dn['max_noise_ratio']:g} "
          f"times the class's noise level, the {dn['noise_quantile']:g} quantile of those residuals, and never farther "
          f"than {dn['max_move']:g} times its own).", ""]
    for m in report["methods"]:
        per = rows[m].get("classes", {})
        md += ([f"**{m}**", ""] if len(report["methods"]) > 1 else []) + [
                "| class | points | moved median | moved p99 | moved max | held | noise level | max move / noise |",
                "|---|---|---|---|---|---|---|---|"]
        for label, c in per.items():
            held = ", ".join(f"{v:,} {k}" for k, v in c.get("held", {}).items()) or "none"
            lv = f"{c['noise_level']:.4g}" if c.get("noise_level") else "-"
            ratio = f"{c['moved_per_noise_max']:.2f}" if "moved_per_noise_max" in c else "-"
            md.append(f"| {label} | {c['points']:,} | {c['moved_median']:.4g} | {c['moved_p99']:.4g} | "
                      f"{c['moved_max']:.4g} | {held} | {lv} | {ratio} |")
        md.append("")
    md += ["Secondary, in spacings: mean and p95 move, and the thickness (RMS distance of 16 neighbours to their plane; "
           "flattening lowers it whether or not it removed noise).", "",
           "| method | moved mean | moved p95 | thickness before | thickness after | seconds |", "|---|---|---|---|---|---|"]
    for m in report["methods"]:
        r = rows[m]
        md.append(f"| {m} | {r['moved_mean']:.3f} | {r['moved_p95']:.3f} | {r['thickness_before']:.3f} | "
                  f"{r['thickness_after']:.3f} | {r['seconds']} |")
    if report["distance_mode"] is not None:
        md += ["", f"Against the truth (/ its diagonal; point-to-surface: {report['distance_mode']}):", "",
               "| method | mean | RMSE | Chamfer to clean |", "|---|---|---|---|"]
        md += [f"| {m} | {r['mean']:.5f} | {r['rmse']:.5f} | {r['chamfer']:.5f} |" for m, r in rows.items()]
    return [*md, "", "![denoising](denoise.png)", ""]


def plot_denoise(noisy, before, clouds: dict, path: Path, *, title: str, label: str = "distance / diagonal",
                 vmax: float | None = None) -> None:
    """Side view of the noisy and denoised clouds coloured by a per-point value (distance to the surface)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from adafit.data.io import save_figure

    panels = [("noisy input", noisy, before)] + [(m, p, d) for m, (p, d) in clouds.items()]
    vmax = float(np.quantile(before, 0.95)) if vmax is None else vmax
    fig, axes = plt.subplots(1, len(panels), figsize=(3.3 * len(panels), 3.6), dpi=90)
    sel = np.random.default_rng(0).choice(len(noisy), min(30000, len(noisy)), replace=False)
    for ax, (name, p, d) in zip(np.atleast_1d(axes), panels):
        sc = ax.scatter(p[sel, 0], p[sel, 1], c=d[sel], s=0.3, cmap="magma", vmin=0, vmax=vmax)
        ax.set_title(f"{name}\nmean {d.mean():.4f}", fontsize=8)
        ax.set_aspect("equal")
        ax.axis("off")
    fig.colorbar(sc, ax=axes, shrink=0.7, label=label)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)
