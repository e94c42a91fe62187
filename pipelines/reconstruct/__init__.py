"""Surface reconstruction from a raw cloud: ``python -m pipelines.reconstruct --shape netsuke [--noise med]``.

load -> (noise) -> normals -> (denoise) -> orient -> screened Poisson -> trim -> mesh -> evaluate -> report.
Outputs (mesh, oriented cloud, report JSON + Markdown, PNG coloured by distance) go to
``outputs/reconstruct/<run>/``, in the input's own coordinates; a survey file's CRS (LAS/LAZ WKT) goes beside the
mesh as ``mesh.prj``. LAS/LAZ inputs lose their low/high-noise classes (7, 18) first unless ``--classes`` says
otherwise, and airborne tiles are oriented ``up``.

A LAS/LAZ survey above ``clean.max_points`` points is not thinned: the command line hands it to the tiled job
(:func:`pipelines.tiled.run_tiled`: every point, in tiles over Dask; ``--tile METRES`` sets the tile size and tiles
any survey file, ``--tile never`` thins instead; :func:`pipelines.cli.goes_tiled`). :func:`run` itself is the
one-grid chain that every tile runs. ``pipelines.denoise`` does the same with the tiled denoising.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from adafit.geometry.knn import query_tree
from pipelines.source import Source

if TYPE_CHECKING:  # the heavy modules (scipy, Open3D, torch) are imported when a job runs
    from adafit.geometry.poisson import PoissonMesh
    from adafit.geometry.support import Support
    from adafit.geometry.surface_distance import SurfaceDistance
    from pipelines.cache import StageCache
    from pipelines.config import PipelineConfig
    from pipelines.stages import ProgressEvent, StageTimer


def crs_summary(wkt: str | None) -> dict | None:
    """A CRS's name (the first quoted name of the WKT) and its WKT, or None without one."""
    if not wkt:
        return None
    m = re.match(r'\s*[A-Z_0-9]+\s*\[\s*"([^"]*)"', wkt)
    return {"name": m.group(1) if m else wkt.splitlines()[0][:120], "wkt": wkt}


def survey_summary(src: Source) -> dict | None:
    """A survey input's format, point format, version, invalid rows (E57) and CRS, or None for other inputs."""
    sv = src.survey
    if sv is None:
        return None
    h = sv.header
    return {"format": sv.format, "point_format": None if h is None else int(h.point_format.id),
            "version": None if h is None else str(h.version), "rows": len(sv), "invalid_rows": int(sv.invalid_rows),
            "dimensions": sorted(sv.dims), "crs": crs_summary(sv.crs_wkt)}


@dataclass(frozen=True)
class ReconstructReport:
    """The figures of one reconstruction (``report.json`` holds :meth:`to_dict`).

    invented_area : share of the mesh's area farther than 5 spacings from every kept input point
    data_coverage : share of the kept input points within 3 spacings of the mesh
    rmse : symmetric surface RMSE against the truth, / its diagonal (None without truth)
    orientation_agreement : share of points whose normal agrees with the truth's (None without true normals)
    cleaning : rows removed per step (``non_finite``, ``duplicates``, ...), points kept, spacing, thinning voxel
    noise : the noise test (thickness per diagonal, ``noisy``) and whether the cloud was denoised
    orientation : the method used and the viewpoint where one was used
    classes : a LAS/LAZ input's class filter, ``{"kept": {code: n}, "dropped": {code: n}}``, else None
    survey : a survey input's format, point format, version, invalid rows, dimensions and CRS (name, WKT), else None
    distance : the full distance figures to the truth (None without truth)
    stage_seconds : time per stage; cached_stages : stages served from the cache
    notes : what the input held that was not used (e.g. a non-finite PCD VIEWPOINT)
    """

    shape: str
    kind: str
    input_rows: int
    points: int
    invented_area: float
    data_coverage: float
    support_trimmed_area: float
    spacing: float
    rmse: float | None
    orientation_agreement: float | None
    noise_width: float
    seed: int
    config: dict
    cleaning: dict
    frame_origin: list
    noise: dict
    denoised: bool
    orientation: dict
    distance: dict | None
    mesh: dict
    classes: dict | None
    survey: dict | None
    stage_seconds: dict
    cached_stages: list
    wall_seconds: float
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ReconstructResult:
    """What :func:`run` returns, in the input's own coordinates (float64).

    mesh : the trimmed Poisson mesh (vertices (v, 3), faces (f, 3), densities (v,))
    mesh_colors : (v, 3) uint8 per vertex (the nearest point's), or None
    points : (n, 3) the cloud Poisson saw (cleaned; denoised when the noise test called for it)
    normals : (n, 3) its oriented unit normals; colors : (n, 3) uint8 or None
    index : (n,) the input row each point came from (a survey file's row: ``source.survey`` dims ``[index]``)
    source : the :class:`pipelines.source.Source` (a survey file's dims, header and CRS in ``source.survey``)
    report : the figures (:class:`ReconstructReport`)
    support : invented area and coverage with each vertex's distance to the data (for pictures)
    per_vertex : (v,) each vertex's distance to the truth, / its diagonal (None without truth)
    """

    mesh: PoissonMesh
    mesh_colors: np.ndarray | None
    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray | None
    index: np.ndarray
    report: ReconstructReport
    support: Support
    per_vertex: np.ndarray | None
    distance: SurfaceDistance | None
    source: Source | None = None


def run(source, *, viewpoint=None, noise=None, seed: int = 0, n_points: int = 100_000,
        config: PipelineConfig | None = None, progress: Callable[[ProgressEvent], None] | None = None,
        cache: bool | StageCache = True, **settings) -> ReconstructResult:
    """Reconstruct a surface: clean -> normals -> (denoise) -> orient -> screened Poisson -> trim -> figures.

    Parameters
    ----------
    source : an (n, 3) array of points as scanned (NaN rows, duplicates and outliers are cleaned), an Open3D or
        trimesh cloud, a file path (any format ``--shape`` takes), a benchmark mesh or PCPNet name, or a
        :class:`pipelines.source.Source`
    viewpoint : (3,) sensor position in the input's coordinates: normals are turned toward it
    noise : synthetic noise added first (``low``, ``med``, ``high`` or a width): the benchmark's protocol
    seed : seed of that noise; n_points : points sampled from a mesh file
    config : the settings (default: :class:`PipelineConfig`'s defaults)
    progress : called with a :class:`pipelines.stages.ProgressEvent` as stages run and end
    cache : reuse stage results cached by their inputs (``.cache/pipeline``), or a :class:`StageCache`
    settings : section overrides, e.g. ``poisson={"depth": 10}``, ``normals={"method": "pca"}``

    Returns
    -------
    :class:`ReconstructResult`; nothing is written and nothing printed (:func:`write_outputs` writes a run folder).
    """
    from pipelines.stages import start_job

    job = start_job(source, viewpoint=viewpoint, noise=noise, seed=seed, n_points=n_points, config=config,
                    progress=progress, cache=cache, settings=settings)
    return _reconstruct(job.src, job.points, job.cfg, job.cache, job.timer, width=job.width, seed=seed,
                        t_start=job.t_start, classes=job.classes)


def _reconstruct(src: Source, points: np.ndarray, cfg: PipelineConfig, cache: StageCache, timer: StageTimer, *,
                 width: float, seed: int, t_start: float, classes: dict | None = None) -> ReconstructResult:
    """The chain on ``points`` (the source's rows, possibly noisy), computed in a float64 frame centred on the
    cloud and returned in the input's coordinates."""
    from adafit.geometry.poisson import PoissonMesh
    from pipelines.stages import (
        denoise_plan,
        is_airborne,
        local_origin,
        noise_decision,
        orientation_agreement,
        orientation_method,
        point_classes,
        stage_clean,
        stage_denoise,
        stage_evaluate,
        stage_normals,
        stage_orient,
        stage_poisson,
        stage_support,
    )

    origin = local_origin(points)
    local_src = src.translated(-origin)
    with timer.stage("clean"):
        clean = stage_clean(cache, np.asarray(points, dtype=np.float64) - origin, cfg.clean)
    data = clean.points
    ref_normals = None if src.normals is None else src.normals[clean.index]
    colors = None if src.colors is None else src.colors[clean.index]
    with timer.stage("normals", len(data)) as prog:
        normals = stage_normals(cache, data, cfg.normals, reference=ref_normals, progress=prog)
    decision = noise_decision(data, cfg.denoise)
    pts = data
    viewpoint = local_src.viewpoint
    if viewpoint is not None and viewpoint.ndim == 2:  # one sensor position per input row
        viewpoint = viewpoint[clean.index]
    airborne = is_airborne(data, src, cfg.orient.up_extent_ratio)
    if decision.denoise:
        plan = denoise_plan(data, point_classes(src, clean.index), cfg.denoise, viewpoint=viewpoint, airborne=airborne)
        with timer.stage("denoise", len(data) * cfg.denoise.rounds) as prog:
            pts, normals, _ = stage_denoise(cache, data, normals, cfg.normals, cfg.denoise, groups=plan.groups,
                                            directions=plan.directions, progress=prog)
    method = orientation_method(cfg.orient, viewpoint, airborne=airborne)
    with timer.stage("orient"):
        oriented = stage_orient(cache, pts, normals, cfg.orient, reference=ref_normals, viewpoint=viewpoint,
                                airborne=airborne)
    with timer.stage("poisson"):
        trimmed = stage_poisson(cache, pts, oriented, cfg.poisson, noisy=decision.noisy, data=data, spacing=clean.spacing,
                                frame_origin=origin)
    mesh = trimmed.mesh
    with timer.stage("support"):
        support = stage_support(mesh, data, clean.spacing, cfg.eval.samples)
    with timer.stage("evaluate"):
        dist, per_vertex = stage_evaluate(mesh, local_src, cfg.eval)
    mesh_colors = None
    if colors is not None:
        from scipy.spatial import cKDTree

        mesh_colors = colors[query_tree(cKDTree(data), mesh.vertices)[1]]
    world = PoissonMesh(mesh.vertices + origin, mesh.faces, mesh.densities)
    agreement = orientation_agreement(oriented, ref_normals)
    vp = None if src.viewpoint is None else ("per point" if src.viewpoint.ndim == 2 else [float(v) for v in src.viewpoint])
    report = ReconstructReport(
        shape=src.name, kind=src.kind, input_rows=len(points), points=len(pts),
        invented_area=support.invented_area, data_coverage=support.data_coverage,
        support_trimmed_area=trimmed.support_trimmed_area, spacing=clean.spacing,
        rmse=None if dist is None else dist.rmse, orientation_agreement=agreement, noise_width=width, seed=seed,
        config=cfg.to_dict(),
        cleaning={"removed": clean.removed, "kept": len(clean.index), "spacing": clean.spacing, "thinning_voxel": clean.voxel},
        frame_origin=[float(v) for v in origin],
        noise={**decision.estimate._asdict(), "thickness_per_diagonal": decision.estimate.thickness_per_diagonal,
               "noisy": decision.noisy},
        denoised=decision.denoise,
        orientation={"method": method, "viewpoint": vp if method == "viewpoint" else None,
                     "viewpoint_from": src.viewpoint_from if method == "viewpoint" else None},
        distance=None if dist is None else {
            "mode": dist.mode, "rmse": dist.rmse, "hausdorff": dist.hausdorff, "coverage": dist.coverage,
            "gt_to_rec": dist.gt_to_rec._asdict(), "rec_to_gt": dist.rec_to_gt._asdict()},
        mesh={"vertices": len(mesh.vertices), "faces": len(mesh.faces), "colored": mesh_colors is not None,
              "poisson_depth": trimmed.depth},
        classes=classes, survey=survey_summary(src), notes=[*src.notes, *thinning_note(clean)],
        stage_seconds=dict(timer.times), cached_stages=sorted(set(cache.hits)),
        wall_seconds=round(time.perf_counter() - t_start, 2))
    return ReconstructResult(world, mesh_colors, pts + origin, oriented, colors, src.input_rows(clean.index), report,
                             support, per_vertex, dist, src)


def thinning_note(clean) -> list[str]:
    """The report's note when cleaning thinned the cloud (``clean.max_points``): how much, and what keeps every point."""
    n = clean.removed.get("thinned", 0)
    if not n:
        return []
    return [f"{n:,} points were voxel-thinned away (voxel {clean.voxel:.4g}, clean.max_points); the invented area and "
            "coverage are measured against the kept points only; python -m pipelines.tiled reconstructs every point"]


def run_name(result: ReconstructResult) -> str:
    """The default output folder's name: shape, noise, normals, denoising, orientation, and a hash of the settings
    when they differ from the defaults in anything else (so that variants do not overwrite each other)."""
    from pipelines.cache import fingerprint
    from pipelines.config import PipelineConfig

    r = result.report
    cfg = r.config
    named = PipelineConfig().updated(normals={"method": cfg["normals"]["method"]}, orient={"method": cfg["orient"]["method"]},
                                     denoise={"mode": cfg["denoise"]["mode"]})
    noise = "clean" if not r.noise_width else f"noise{r.noise_width:g}"
    name = f"{r.shape}-{noise}-{Path(cfg['normals']['method']).stem}{'-denoised' if r.denoised else ''}-{r.orientation['method']}"
    if r.seed:
        name += f"-seed{r.seed}"
    if cfg != named.to_dict():
        name += f"-cfg{fingerprint(cfg)[:6]}"
    return name


def report_markdown(report: dict) -> list[str]:
    """The Markdown report of a :class:`ReconstructReport`'s dict."""
    c, o = report["cleaning"], report["orientation"]
    removed = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in c["removed"].items() if v) or "nothing"
    vp = f" toward the viewpoint {o['viewpoint']} ({o['viewpoint_from']})" if o["method"] == "viewpoint" else ""
    md = [f"# Reconstruction of {report['shape']} ({report['kind']})", "",
          f"{report['input_rows']} input rows; cleaning removed {removed}; {report['points']} points reconstructed "
          f"(spacing {c['spacing']:.4g}). Noise width {report['noise_width']} of the longest side (seed {report['seed']}); "
          f"normals {report['config']['normals']['method']}; denoise {'on' if report['denoised'] else 'off'} "
          f"({report['config']['denoise']['mode']}; thickness {report['noise']['thickness_per_diagonal']:.5f} of the "
          f"diagonal); orientation {o['method']}{vp}; Poisson depth {report['mesh']['poisson_depth']}.", "",
          *survey_markdown(report),
          f"Support (no ground truth needed): invented area **{100 * report['invented_area']:.2f}%** of the mesh (farther "
          f"than 5 spacings from every point), data coverage **{100 * report['data_coverage']:.2f}%** of the points (within "
          f"3 spacings of the mesh); the support trim removed {100 * report['support_trimmed_area']:.2f}% of the Poisson "
          "mesh's area.", ""]
    d = report["distance"]
    if d is not None:
        md += [f"Distances in units of the truth's bounding-box diagonal ({d['mode']}).", "",
               "| direction | RMSE | mean | p95 | max |", "|---|---|---|---|---|"]
        for key, name in (("gt_to_rec", "truth -> reconstruction"), ("rec_to_gt", "reconstruction -> truth")):
            s = d[key]
            md.append(f"| {name} | {s['rmse']:.5f} | {s['mean']:.5f} | {s['p95']:.5f} | {s['max']:.5f} |")
        agree = report["orientation_agreement"]
        md += ["", f"Symmetric RMSE **{d['rmse']:.5f}**, Hausdorff {d['hausdorff']:.4f}, coverage {d['coverage']:.3f}; "
               f"orientation agrees with the truth on {'n/a' if agree is None else f'{100 * agree:.2f}%'} of points.", ""]
    md += [line for n in report.get("notes", []) for line in (f"Note: {n}.", "")]
    times = ", ".join(f"{k} {v:.1f} s" for k, v in report["stage_seconds"].items())
    md += [f"{report['mesh']['faces']} faces; {report['wall_seconds']:.1f} s in all ({times}).", "",
           "![reconstruction](render.png)", ""]
    return md


def survey_markdown(report: dict) -> list[str]:
    """The survey input's lines of a report (format, classes kept and dropped, CRS), or none."""
    sv, cl = report.get("survey"), report.get("classes")
    if sv is None:
        return []
    fmt = sv["format"].upper() + (f" (LAS {sv['version']}, point format {sv['point_format']})" if sv["point_format"] is not None
                                  else "")
    line = f"Survey input: {fmt}, {sv['rows']} rows"
    if sv["invalid_rows"]:
        line += f" ({sv['invalid_rows']} invalid rows dropped on reading)"
    if cl is not None:
        kept = ", ".join(f"{c}: {n}" for c, n in cl["kept"].items()) or "none"
        dropped = ", ".join(f"{c}: {n}" for c, n in cl["dropped"].items()) or "none"
        line += f"; classes kept {kept}; dropped {dropped}"
    crs = sv["crs"]
    line += f"; CRS {crs['name']} (`mesh.prj`)." if crs else "; no CRS in the file."
    return [line, ""]


OUTPUT_NAMES = ("mesh.ply", "points_with_normals.ply", "report.json", "report.md", "render.png", "mesh.prj", "report.html")


def write_outputs(result: ReconstructResult, out: Path | None = None, *, inputs: tuple[Path, ...] = (),
                  report_page: bool = True) -> Path:
    """Write a run folder (``out``, default ``outputs/reconstruct/<run_name>``): mesh, oriented cloud, picture,
    report, and with ``report_page`` the 3D page ``report.html`` (:mod:`pipelines.report_page`), in the input's
    coordinates. Written beside ``out`` first and moved in only once every file is complete. Returns the folder."""
    from adafit.data.io import staged_dir, write_ply
    from adafit.data.root import PROJECT_ROOT
    from pipelines.render import render_mesh

    run_dir = Path(out) if out is not None else PROJECT_ROOT / "outputs" / "reconstruct" / run_name(result)
    for inp in inputs:
        if inp.resolve() in [(run_dir / n).resolve() for n in OUTPUT_NAMES]:
            raise ValueError(f"out: the outputs would overwrite the input {inp}; choose another folder")
    t0 = time.perf_counter()
    r = result.report
    with staged_dir(run_dir) as tmp:
        write_ply(tmp / OUTPUT_NAMES[0], result.mesh.vertices, faces=result.mesh.faces, colors=result.mesh_colors)
        write_ply(tmp / OUTPUT_NAMES[1], result.points, normals=result.normals, colors=result.colors)
        crs = (r.survey or {}).get("crs")
        if crs:  # the CRS of the mesh's coordinates, as GIS tools read it beside a file (ESRI .prj: the WKT)
            (tmp / OUTPUT_NAMES[5]).write_text(crs["wkt"] + "\n")
        if result.per_vertex is not None:
            values, label, vmax = result.per_vertex, "distance to the truth / diagonal", None
            title = f"{r.shape}: distance to the truth (RMSE {r.rmse:.4f} of the diagonal)"
        else:
            values, label, vmax = result.support.mesh_to_data, "distance to the nearest scanned point (spacings)", 5.0
            title = (f"{r.shape}: mesh to scan (invented area {100 * r.invented_area:.2f}%, "
                     f"coverage {100 * r.data_coverage:.1f}%)")
        render_mesh(result.mesh.vertices, result.mesh.faces, values, tmp / OUTPUT_NAMES[4], title=title, label=label,
                    vmax=vmax)
        report = r.to_dict()
        report["stage_seconds"] = {**report["stage_seconds"], "write": round(time.perf_counter() - t0, 2)}
        report["output_dir"] = str(run_dir)
        if report_page:
            from pipelines.report_page import page_for_reconstruction

            t1 = time.perf_counter()
            names = [n for n in OUTPUT_NAMES[:6] if n != "mesh.prj" or crs]
            page_for_reconstruction(result, tmp, names, stage_seconds=report["stage_seconds"], require_existing=False)
            report["stage_seconds"]["report_page"] = round(time.perf_counter() - t1, 2)
        (tmp / OUTPUT_NAMES[2]).write_text(json.dumps(report, indent=1))
        (tmp / OUTPUT_NAMES[3]).write_text("\n".join(report_markdown(report)))
    return run_dir
