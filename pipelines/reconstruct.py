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
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import numpy as np

from adafit.cli import cli_main
from adafit.data.io import atomic_path, write_cloud
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.poisson import PoissonMesh
from evaluation.surface import SurfaceDistance
from pipelines.cache import StageCache, fingerprint
from pipelines.config import PipelineConfig
from pipelines.render import render_mesh
from pipelines.source import Source, noise_width, noisy_points, resolve_shape
from pipelines.stages import (
    NoiseDecision,
    check_cloud,
    noise_decision,
    orientation_agreement,
    stage_denoise,
    stage_evaluate,
    stage_normals,
    stage_orient,
    stage_poisson,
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
    """What :func:`reconstruct` produces for one cloud.

    points : (n, 3) the cloud Poisson saw (denoised when ``noise.denoise``)
    normals : (n, 3) its oriented unit normals
    mesh : the trimmed Poisson mesh
    distance : surface distances to the truth, / GT diagonal
    per_vertex : (v,) each mesh vertex's distance to the truth, / GT diagonal
    noise : the noise test's verdict, whether the denoising stage ran, and the test's numbers
    orientation_agreement : share of points whose normal agrees with GT (None without GT)
    """

    points: np.ndarray
    normals: np.ndarray
    mesh: PoissonMesh
    distance: SurfaceDistance
    per_vertex: np.ndarray
    noise: NoiseDecision
    orientation_agreement: float | None


def reconstruct(src: Source, points: np.ndarray, cfg: PipelineConfig, cache: StageCache, st: "Stages") -> Reconstruction:
    """The chain on ``points`` (the source's cloud, possibly noisy): normals -> (denoise) -> orient -> Poisson -> evaluate."""
    gt = src.normals
    with st.stage("normals", len(points)) as prog:
        normals = stage_normals(cache, points, cfg.normals, gt=gt, progress=prog)
    decision = noise_decision(points, cfg.denoise)
    if decision.denoise:
        with st.stage("denoise", len(points) * cfg.denoise.rounds) as prog:
            points, normals = stage_denoise(cache, points, normals, cfg.normals, cfg.denoise, progress=prog)
    with st.stage("orient"):
        oriented = stage_orient(cache, points, normals, cfg.orient, gt=gt)
    with st.stage("poisson"):
        mesh = stage_poisson(cache, points, oriented, cfg.poisson, noisy=decision.noisy)
    with st.stage("evaluate"):
        dist, per_vertex = stage_evaluate(mesh, src, cfg.eval)
    return Reconstruction(points, oriented, mesh, dist, per_vertex, decision, orientation_agreement(oriented, gt))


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
        src = resolve_shape(args.shape, n_points=args.points)
        width = noise_width(args.noise)
        points = check_cloud(noisy_points(src.points, width, args.seed))
    rec = reconstruct(src, points, cfg, cache, st)
    dist = rec.distance
    run = args.out or PROJECT_ROOT / "outputs" / "reconstruct" / run_name(src.name, args, cfg, preset, denoised=rec.noise.denoise)
    report = {
        "shape": src.name, "kind": src.kind, "points": int(len(points)), "noise_width": width, "seed": args.seed,
        "config": cfg.to_dict(), "noise_estimate": {**rec.noise.estimate._asdict(), "thickness_per_diagonal": rec.noise.estimate.thickness_per_diagonal,
                                              "noisy": rec.noise.noisy}, "denoised": rec.noise.denoise,
        "orientation_agreement_with_gt": rec.orientation_agreement,
        "distance": {"mode": dist.mode, "rmse": dist.rmse, "hausdorff": dist.hausdorff, "coverage": dist.coverage,
                     "gt_to_rec": dist.gt_to_rec._asdict(), "rec_to_gt": dist.rec_to_gt._asdict()},
        "mesh": {"vertices": int(len(rec.mesh.vertices)), "faces": int(len(rec.mesh.faces))},
        "stage_seconds": st.times, "cached_stages": sorted(set(cache.hits)),
        "wall_seconds": round(time.perf_counter() - t_start, 2), "output_dir": str(run),
    }
    write_outputs(run, src, rec.points, rec.normals, rec.mesh, rec.per_vertex, report, args)
    return report


def write_outputs(run: Path, src, points, normals, mesh, per_vertex, report: dict, args) -> None:
    import trimesh

    inp = Path(args.shape).resolve() if Path(args.shape).exists() else None
    run.mkdir(parents=True, exist_ok=True)
    targets = [run / n for n in ("mesh.ply", "points_with_normals.ply", "report.json", "report.md", "render.png")]
    if inp is not None and inp in [t.resolve() for t in targets]:
        raise ValueError(f"--out: the outputs would overwrite the input {inp}; choose another directory")
    with atomic_path(targets[0]) as tmp:
        trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(tmp, file_type="ply")
    write_cloud(targets[1], points, normals)
    with atomic_path(targets[2]) as tmp:
        tmp.write_text(json.dumps(report, indent=1))
    d = report["distance"]
    md = [f"# Reconstruction of {report['shape']} ({report['kind']})", "",
          f"Noise width {report['noise_width']} of the longest side (seed {report['seed']}); normals "
          f"{report['config']['normals']['method']}; denoise {'on' if report['denoised'] else 'off'} "
          f"({report['config']['denoise']['mode']}; thickness {report['noise_estimate']['thickness_per_diagonal']:.5f} of the diagonal); "
          f"orientation {report['config']['orient']['method']}; Poisson depth {report['config']['poisson']['depth']}.", "",
          f"Distances in units of the GT bounding-box diagonal ({d['mode']}).", "",
          "| direction | RMSE | mean | p95 | max |", "|---|---|---|---|---|"]
    for key, name in (("gt_to_rec", "truth -> reconstruction"), ("rec_to_gt", "reconstruction -> truth")):
        s = d[key]
        md.append(f"| {name} | {s['rmse']:.5f} | {s['mean']:.5f} | {s['p95']:.5f} | {s['max']:.5f} |")
    agree = report["orientation_agreement_with_gt"]
    md += ["", f"Symmetric RMSE **{d['rmse']:.5f}**, Hausdorff {d['hausdorff']:.4f}, coverage {d['coverage']:.3f}; "
           f"orientation agrees with GT on {'n/a' if agree is None else f'{100 * agree:.2f}%'} of points; "
           f"{report['mesh']['faces']} faces; {report['wall_seconds']:.1f} s.", "", "![reconstruction](render.png)", ""]
    with atomic_path(targets[3]) as tmp:
        tmp.write_text("\n".join(md))
    render_mesh(mesh.vertices, mesh.faces, per_vertex, targets[4],
                title=f"{report['shape']}: distance to the truth (RMSE {d['rmse']:.4f} of the diagonal)")


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.reconstruct", description=__doc__.splitlines()[0])
    add_common_args(ap)
    ap.add_argument("--denoise", dest="denoise", action="store_true", default=None, help="denoise before reconstructing")
    ap.add_argument("--no-denoise", dest="denoise", action="store_false")
    ap.add_argument("--rounds", type=int, default=None, help="denoising rounds")
    ap.add_argument("--orient", default=None, help="exterior, mst or gt")
    ap.add_argument("--depth", type=int, default=None, help="Poisson octree depth (1-14)")
    ap.add_argument("--trim", type=float, default=None, help="density quantile of trimmed vertices")
    args = ap.parse_args(argv)
    report = run_reconstruct(args)
    d = report["distance"]
    agree = report["orientation_agreement_with_gt"]
    print(f"{report['shape']}: RMSE {d['rmse']:.5f} (truth->mesh {d['gt_to_rec']['rmse']:.5f}, mesh->truth "
          f"{d['rec_to_gt']['rmse']:.5f}) of the diagonal, coverage {d['coverage']:.3f}, orientation agreement "
          f"{'n/a' if agree is None else f'{100 * agree:.2f}%'}; wrote {report['output_dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
