"""Surface reconstruction from a raw cloud: ``python -m pipelines.reconstruct --shape netsuke [--noise med]``.

load -> (noise) -> normals -> (denoise) -> orient -> screened Poisson -> trim -> mesh -> evaluate -> report.
Outputs (mesh, oriented cloud, report JSON + Markdown, PNG coloured by distance) go to
``outputs/reconstruct/<run>/``, in the input's own coordinates.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import numpy as np

from adafit.cli import cli_main, make_parser
from adafit.data.io import staged_dir, write_ply
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.cleaning import CleanedCloud
from adafit.geometry.poisson import PoissonMesh
from adafit.geometry.support import Support
from adafit.geometry.surface_distance import SurfaceDistance
from pipelines.cache import StageCache, fingerprint
from pipelines.config import PipelineConfig
from pipelines.render import render_mesh
from pipelines.source import Source, noise_width, noisy_points, resolve_shape
from pipelines.stages import (
    NoiseDecision,
    local_origin,
    noise_decision,
    orientation_agreement,
    orientation_method,
    stage_clean,
    stage_denoise,
    stage_evaluate,
    stage_normals,
    stage_orient,
    stage_poisson,
    stage_support,
)


def add_common_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--shape", default="netsuke", help="benchmark mesh, PCPNet name (netsuke, liberty) or a file path")
    ap.add_argument("--noise", default=None, help="low, med, high or a width (fraction of the longest bbox side)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the noise")
    ap.add_argument("--points", type=int, default=100_000, help="points sampled from a mesh given by path")
    ap.add_argument("--samples", type=int, default=None, help="surface samples of the distance evaluation")
    ap.add_argument("--config", type=Path, default=PROJECT_ROOT / "configs" / "pipelines.yaml")
    ap.add_argument("--normals", default=None, help="adafit-lite, adafit, pca, jet, open3d, cgal-jet, gt")
    ap.add_argument("--k", type=int, default=None, help="k of the classical normal estimators")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--no-cache", action="store_true", help="recompute every stage")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides, e.g. denoise.k=30")


def apply_overrides(cfg: PipelineConfig, args) -> PipelineConfig:
    cfg = cfg.override(list(getattr(args, "set", None) or []))
    if args.normals is not None:
        cfg.normals.method = args.normals
    if args.k is not None:
        cfg.normals.k = args.k
    for name in ("denoise", "orient", "depth", "trim", "rounds"):
        val = getattr(args, name, None)
        if val is None:
            continue
        if name == "denoise":
            cfg.denoise.mode = "always" if val else "never"
        elif name == "orient":
            cfg.orient.method = val
        elif name == "depth":
            cfg.poisson.depth = val
        elif name == "trim":
            cfg.poisson.trim_quantile = cfg.poisson.noisy_trim_quantile = val
        elif name == "rounds":
            cfg.denoise.rounds = val
    if getattr(args, "samples", None) is not None:
        cfg.eval.samples = args.samples
    if not 1 <= cfg.poisson.depth <= 14:
        raise ValueError(f"--depth: expected a Poisson depth in [1, 14], got {cfg.poisson.depth}")
    for q in (cfg.poisson.trim_quantile, cfg.poisson.noisy_trim_quantile):
        if not 0 <= q < 1:
            raise ValueError(f"--trim: expected a quantile in [0, 1), got {q}")
    if cfg.orient.method not in ("exterior", "mst", "gt"):
        raise ValueError(f"--orient: expected exterior, mst or gt, got {cfg.orient.method!r}")
    return cfg


class Stages:
    """Timing and progress display of the stages (the CLI's part)."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.times: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str, total: int | None = None):
        from tqdm import tqdm

        t0 = time.perf_counter()
        bar = tqdm(total=total, desc=f"{name:>10}", unit="pt", unit_scale=True, disable=self.quiet or total is None,
                   leave=False, mininterval=1.0)
        try:
            yield bar.update
        finally:
            bar.close()
            self.times[name] = round(time.perf_counter() - t0, 2)
            if not self.quiet:
                print(f"{name:>10}: {self.times[name]:.1f} s", file=sys.stderr)


class Reconstruction(NamedTuple):
    """What :func:`reconstruct` produces for one cloud, in the input's own coordinates.

    points : (n, 3) the cloud Poisson saw (cleaned; denoised when ``noise.denoise``)
    normals : (n, 3) its oriented unit normals
    colors : (n, 3) uint8 colours of those points, or None
    mesh : the trimmed Poisson mesh; mesh_colors : (v, 3) uint8 per vertex (nearest point's), or None
    distance : surface distances to the truth, / GT diagonal (None without truth)
    per_vertex : (v,) each mesh vertex's distance to the truth, / GT diagonal (None without truth)
    noise : the noise test's verdict, whether the denoising stage ran, and the test's numbers
    orientation_agreement : share of points whose normal agrees with GT (None without GT)
    clean : the cleaning stage's result (points in the local frame)
    support : invented area and data coverage of the mesh against the cleaned cloud
    support_trimmed_area : share of the Poisson mesh's area the support trim removed
    orientation : the orientation used (``viewpoint``, ``exterior``, ``mst``, ``gt``)
    origin : (3,) the local frame's origin (the pipeline computes in coordinates minus this)
    """

    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray | None
    mesh: PoissonMesh
    mesh_colors: np.ndarray | None
    distance: SurfaceDistance | None
    per_vertex: np.ndarray | None
    noise: NoiseDecision
    orientation_agreement: float | None
    clean: CleanedCloud
    support: Support
    support_trimmed_area: float
    orientation: str
    origin: np.ndarray


def reconstruct(src: Source, points: np.ndarray, cfg: PipelineConfig, cache: StageCache, st: Stages) -> Reconstruction:
    """The chain on ``points`` (the source's rows, possibly noisy; NaN rows and duplicates allowed):
    clean -> normals -> (denoise) -> orient -> Poisson -> trim -> support -> evaluate.

    Computed in a frame centred on the cloud (float64), returned in the input's coordinates.
    """
    origin = local_origin(points)
    local_src = src.translated(-origin)
    with st.stage("clean"):
        clean = stage_clean(cache, np.asarray(points, dtype=np.float64) - origin, cfg.clean)
    data = clean.points
    gt = None if src.normals is None else src.normals[clean.index]
    colors = None if src.colors is None else src.colors[clean.index]
    with st.stage("normals", len(data)) as prog:
        normals = stage_normals(cache, data, cfg.normals, gt=gt, progress=prog)
    decision = noise_decision(data, cfg.denoise)
    pts = data
    if decision.denoise:
        with st.stage("denoise", len(data) * cfg.denoise.rounds) as prog:
            pts, normals = stage_denoise(cache, data, normals, cfg.normals, cfg.denoise, progress=prog)
    viewpoint = local_src.viewpoint
    if viewpoint is not None and viewpoint.ndim == 2:  # one sensor position per input row
        viewpoint = viewpoint[clean.index]
    method = orientation_method(cfg.orient, viewpoint)
    with st.stage("orient"):
        oriented = stage_orient(cache, pts, normals, cfg.orient, gt=gt, viewpoint=viewpoint)
    with st.stage("poisson"):
        trimmed = stage_poisson(cache, pts, oriented, cfg.poisson, noisy=decision.noisy, data=data, spacing=clean.spacing)
    mesh = trimmed.mesh
    with st.stage("support"):
        support = stage_support(mesh, data, clean.spacing, cfg.eval.samples)
    with st.stage("evaluate"):
        dist, per_vertex = stage_evaluate(mesh, local_src, cfg.eval)
    mesh_colors = None
    if colors is not None:
        from scipy.spatial import cKDTree

        mesh_colors = colors[cKDTree(data).query(mesh.vertices, workers=-1)[1]]
    world = PoissonMesh(mesh.vertices + origin, mesh.faces, mesh.densities)
    return Reconstruction(pts + origin, oriented, colors, world, mesh_colors, dist, per_vertex, decision,
                          orientation_agreement(oriented, gt), clean, support, trimmed.support_trimmed_area, method, origin)


def run_name(shape: str, args, cfg: PipelineConfig, preset: PipelineConfig, *, denoised: bool) -> str:
    """The default output directory's name: shape, noise, normals, denoising, orientation, and a hash of
    the settings when they differ from the preset in anything else (so that variants do not overwrite)."""
    named = preset.override([f"normals.method={cfg.normals.method}", f"orient.method={cfg.orient.method}",
                             f"denoise.mode={cfg.denoise.mode}"])
    name = f"{shape}-{args.noise or 'clean'}-{cfg.normals.method}{'-denoised' if denoised else ''}-{cfg.orient.method}"
    if args.seed:
        name += f"-seed{args.seed}"
    if cfg.to_dict() != named.to_dict():
        name += f"-cfg{fingerprint(cfg.to_dict())[:6]}"
    return name


def run_reconstruct(args) -> dict:
    preset = PipelineConfig.from_yaml(args.config)
    cfg = apply_overrides(preset, args)  # a copy: the preset stays as read
    cache = StageCache(enabled=not args.no_cache)
    st = Stages(args.quiet)
    t_start = time.perf_counter()
    with st.stage("load"):
        width = noise_width(args.noise)
        src = resolve_shape(args.shape, n_points=args.points, truth_from_file=width > 0)
        if getattr(args, "viewpoint", None) is not None:
            src = src.with_viewpoint(args.viewpoint)
        points = noisy_points(src.points, width, args.seed)
    rec = reconstruct(src, points, cfg, cache, st)
    run = args.out or PROJECT_ROOT / "outputs" / "reconstruct" / run_name(src.name, args, cfg, preset, denoised=rec.noise.denoise)
    return write_outputs(run, rec, src.name, args, st,
                         lambda: build_report(src, points, width, args.seed, cfg, rec, st, cache, t_start, run))


def build_report(src: Source, points: np.ndarray, width: float, seed: int, cfg: PipelineConfig, rec: Reconstruction,
                 st: Stages, cache: StageCache, t_start: float, run: Path) -> dict:
    """The JSON report of one reconstruction."""
    dist = rec.distance
    vp = None if src.viewpoint is None else ("per point" if src.viewpoint.ndim == 2 else [float(v) for v in src.viewpoint])
    return {
        "shape": src.name, "kind": src.kind, "input_rows": len(points), "points": len(rec.points),
        "noise_width": width, "seed": seed, "config": cfg.to_dict(),
        "cleaning": {"removed": rec.clean.removed, "kept": len(rec.clean.index), "spacing": rec.clean.spacing,
                     "thinning_voxel": rec.clean.voxel},
        "frame_origin": [float(v) for v in rec.origin],
        "noise_estimate": {**rec.noise.estimate._asdict(), "thickness_per_diagonal": rec.noise.estimate.thickness_per_diagonal,
                           "noisy": rec.noise.noisy}, "denoised": rec.noise.denoise,
        "orientation": {"method": rec.orientation, "viewpoint": vp if rec.orientation == "viewpoint" else None,
                        "viewpoint_from": src.viewpoint_from if rec.orientation == "viewpoint" else None},
        "orientation_agreement_with_gt": rec.orientation_agreement,
        "support": {"invented_area": rec.support.invented_area, "data_coverage": rec.support.data_coverage,
                    "spacing": rec.support.spacing, "support_trimmed_area": rec.support_trimmed_area},
        "distance": None if dist is None else {
            "mode": dist.mode, "rmse": dist.rmse, "hausdorff": dist.hausdorff, "coverage": dist.coverage,
            "gt_to_rec": dist.gt_to_rec._asdict(), "rec_to_gt": dist.rec_to_gt._asdict()},
        "mesh": {"vertices": len(rec.mesh.vertices), "faces": len(rec.mesh.faces), "colored": rec.mesh_colors is not None},
        "stage_seconds": st.times, "cached_stages": sorted(set(cache.hits)),
        "wall_seconds": round(time.perf_counter() - t_start, 2), "output_dir": str(run),
    }


def report_markdown(report: dict) -> list[str]:
    """The Markdown report of :func:`build_report`'s dict."""
    c, sup, o = report["cleaning"], report["support"], report["orientation"]
    removed = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in c["removed"].items() if v) or "nothing"
    vp = f" toward the viewpoint {o['viewpoint']} ({o['viewpoint_from']})" if o["method"] == "viewpoint" else ""
    md = [f"# Reconstruction of {report['shape']} ({report['kind']})", "",
          f"{report['input_rows']} input rows; cleaning removed {removed}; {report['points']} points reconstructed "
          f"(spacing {c['spacing']:.4g}). Noise width {report['noise_width']} of the longest side (seed {report['seed']}); "
          f"normals {report['config']['normals']['method']}; denoise {'on' if report['denoised'] else 'off'} "
          f"({report['config']['denoise']['mode']}; thickness {report['noise_estimate']['thickness_per_diagonal']:.5f} of the "
          f"diagonal); orientation {o['method']}{vp}; Poisson depth {report['config']['poisson']['depth']}.", "",
          f"Support (no ground truth needed): invented area **{100 * sup['invented_area']:.2f}%** of the mesh (farther than "
          f"5 spacings from every point), data coverage **{100 * sup['data_coverage']:.2f}%** of the points (within 3 spacings "
          f"of the mesh); the support trim removed {100 * sup['support_trimmed_area']:.2f}% of the Poisson mesh's area.", ""]
    d = report["distance"]
    if d is not None:
        md += [f"Distances in units of the GT bounding-box diagonal ({d['mode']}).", "",
               "| direction | RMSE | mean | p95 | max |", "|---|---|---|---|---|"]
        for key, name in (("gt_to_rec", "truth -> reconstruction"), ("rec_to_gt", "reconstruction -> truth")):
            s = d[key]
            md.append(f"| {name} | {s['rmse']:.5f} | {s['mean']:.5f} | {s['p95']:.5f} | {s['max']:.5f} |")
        agree = report["orientation_agreement_with_gt"]
        md += ["", f"Symmetric RMSE **{d['rmse']:.5f}**, Hausdorff {d['hausdorff']:.4f}, coverage {d['coverage']:.3f}; "
               f"orientation agrees with GT on {'n/a' if agree is None else f'{100 * agree:.2f}%'} of points.", ""]
    times = ", ".join(f"{k} {v:.1f} s" for k, v in report["stage_seconds"].items())
    md += [f"{report['mesh']['faces']} faces; {report['wall_seconds']:.1f} s in all ({times}).", "",
           "![reconstruction](render.png)", ""]
    return md


def write_outputs(run: Path, rec: Reconstruction, name: str, args, st: Stages, make_report: Callable[[], dict]) -> dict:
    """Mesh, oriented cloud, picture (stage ``write``), then the report ``make_report()`` returns, in the
    input's coordinates; written beside ``run`` first and moved in only once every file is complete."""
    names = ("mesh.ply", "points_with_normals.ply", "report.json", "report.md", "render.png")
    inp = Path(args.shape).resolve() if Path(args.shape).exists() else None
    if inp is not None and inp in [(run / n).resolve() for n in names]:
        raise ValueError(f"--out: the outputs would overwrite the input {inp}; choose another directory")
    with staged_dir(run) as tmp:
        with st.stage("write"):
            write_ply(tmp / names[0], rec.mesh.vertices, faces=rec.mesh.faces, colors=rec.mesh_colors)
            write_ply(tmp / names[1], rec.points, normals=rec.normals, colors=rec.colors)
            if rec.per_vertex is not None:
                values, label = rec.per_vertex, "distance to the truth / diagonal"
                title = f"{name}: distance to the truth (RMSE {rec.distance.rmse:.4f} of the diagonal)"
                vmax = None
            else:
                values, label = rec.support.mesh_to_data, "distance to the nearest scanned point (spacings)"
                title = (f"{name}: mesh to scan (invented area {100 * rec.support.invented_area:.2f}%, "
                         f"coverage {100 * rec.support.data_coverage:.1f}%)")
                vmax = 5.0
            render_mesh(rec.mesh.vertices, rec.mesh.faces, values, tmp / names[4], title=title, label=label, vmax=vmax)
        report = make_report()
        (tmp / names[2]).write_text(json.dumps(report, indent=1))
        (tmp / names[3]).write_text("\n".join(report_markdown(report)))
    return report


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = make_parser("python -m pipelines.reconstruct", __doc__, script="adafit-reconstruct", examples=[
        "python -m pipelines.reconstruct --shape netsuke --noise med      # a benchmark shape, scored against its truth",
        "python -m pipelines.reconstruct --shape scan.pcd --out out/scan  # your scan: mesh.ply, report.md, pictures",
        "python -m pipelines.reconstruct --shape room.ply --viewpoint 0 0 1.5 --set poisson.depth=10",
    ])
    add_common_args(ap)
    ap.add_argument("--denoise", dest="denoise", action="store_true", default=None, help="denoise before reconstructing")
    ap.add_argument("--no-denoise", dest="denoise", action="store_false")
    ap.add_argument("--rounds", type=int, default=None, help="denoising rounds")
    ap.add_argument("--orient", default=None, help="exterior, mst or gt")
    ap.add_argument("--depth", type=int, default=None, help="Poisson octree depth (1-14)")
    ap.add_argument("--trim", type=float, default=None, help="density quantile of trimmed vertices")
    ap.add_argument("--viewpoint", nargs="+", default=None, metavar="X",
                    help="sensor position x y z (input coordinates): normals are turned toward it")
    args = ap.parse_args(argv)
    report = run_reconstruct(args)
    d = report["distance"]
    sup = report["support"]
    line = (f"{report['shape']}: invented area {100 * sup['invented_area']:.2f}%, data coverage "
            f"{100 * sup['data_coverage']:.2f}%")
    if d is not None:
        agree = report["orientation_agreement_with_gt"]
        line += (f"; RMSE {d['rmse']:.5f} (truth->mesh {d['gt_to_rec']['rmse']:.5f}, mesh->truth "
                 f"{d['rec_to_gt']['rmse']:.5f}) of the diagonal, coverage {d['coverage']:.3f}, orientation agreement "
                 f"{'n/a' if agree is None else f'{100 * agree:.2f}%'}")
    print(f"{line}; wrote {report['output_dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
