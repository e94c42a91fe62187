"""Point-cloud denoising: ``python -m pipelines.denoise [--shape netsuke] [--noise med]``.

A user's file is denoised as it is (synthetic noise only with ``--noise``), after the cleaning stage,
by the normal-guided update of Lu et al. 2020 driven by the configured normals; the output is the
denoised cloud (PLY in the file's coordinates, with oriented normals and the file's colours) and a
report of how far the points moved and the cloud's thickness before and after.

On a benchmark shape (medium noise by default) each method denoises the same noisy cloud: the Lu et
al. update driven by AdaFit or PCA normals (normals re-estimated each round), and, where the
``cgal`` package is present, CGAL's jet smoothing and bilateral smoothing; the report adds the
point-to-surface distance before and after (units of the GT diagonal) and the Chamfer distance to
the clean cloud.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from adafit.baselines import cgal_available
from adafit.cli import cli_main, make_parser
from adafit.data.io import save_figure, staged_dir, write_ply
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.denoise import cgal_bilateral_smooth, cgal_jet_smooth
from adafit.geometry.noise import estimate_noise
from adafit.geometry.surface_distance import point_to_mesh
from pipelines.cache import StageCache, fingerprint
from pipelines.config import NormalsConfig, PipelineConfig
from pipelines.source import Source, noise_width, noisy_points, resolve_shape
from pipelines.stages import local_origin, stage_clean, stage_denoise, stage_normals, stage_orient


def surface_distance(points: np.ndarray, src: Source) -> np.ndarray:
    """Distance of each point to the true surface (exact with a mesh, else to the nearest reference point), / diagonal."""
    if src.mesh is not None:
        v, f = src.mesh
        return point_to_mesh(points, v, f) / float(np.linalg.norm(v.max(0) - v.min(0)))
    return cKDTree(src.reference).query(points, workers=-1)[0] / src.diagonal


def chamfer(a: np.ndarray, b: np.ndarray, diag: float) -> float:
    """Mean nearest-neighbour distance a->b plus b->a, halved, / diagonal."""
    return float((cKDTree(b).query(a, workers=-1)[0].mean() + cKDTree(a).query(b, workers=-1)[0].mean()) / 2 / diag)


def no_truth_figures(before: np.ndarray, after: np.ndarray, spacing: float) -> dict:
    """What a denoising did, without ground truth: how far the points moved and the cloud's thickness
    (:func:`adafit.geometry.noise.estimate_noise`, RMS distance of 16 neighbours to their plane) before
    and after, all in spacings of the input cloud."""
    moved = np.linalg.norm(after - before, axis=1) / spacing
    return {"moved_mean": float(moved.mean()), "moved_p95": float(np.quantile(moved, 0.95)), "moved_max": float(moved.max()),
            "thickness_before": estimate_noise(before).thickness / spacing,
            "thickness_after": estimate_noise(after).thickness / spacing}


def denoise_with(method: str, noisy: np.ndarray, cfg: PipelineConfig, cache: StageCache, progress=None, *,
                 with_normals: bool = False):
    """Denoised points by one method: ``lu:<normals>`` (e.g. ``lu:adafit-lite``), ``cgal-jet-smooth``, ``cgal-bilateral``.

    With ``with_normals``: (points, unoriented normals of the denoised points or None for CGAL's methods).
    """
    if method.startswith("lu:"):
        ncfg = dataclasses.replace(cfg.normals, method=method[3:])  # the config's other normals settings stand
        n = stage_normals(cache, noisy, ncfg, progress=progress)
        p, n = stage_denoise(cache, noisy, n, ncfg, cfg.denoise, progress=progress)
        return (p, n) if with_normals else p
    if method == "cgal-jet-smooth":
        key = fingerprint(noisy, method, 30)
        p = cache.get("cgal-smooth", key, lambda: {"p": cgal_jet_smooth(noisy, k=30)})["p"]
        return (p, None) if with_normals else p
    if method == "cgal-bilateral":
        n = stage_normals(cache, noisy, NormalsConfig(method="pca", k=cfg.normals.k))
        key = fingerprint(noisy, n, method, cfg.denoise.k)
        p = cache.get("cgal-smooth", key, lambda: {"p": cgal_bilateral_smooth(noisy, n, k=cfg.denoise.k)})["p"]
        return (p, None) if with_normals else p
    raise ValueError(f"--methods: expected lu:<normals>, cgal-jet-smooth or cgal-bilateral, got {method!r}")


def default_methods(normals: str) -> list[str]:
    methods = [f"lu:{normals}"] + (["lu:pca"] if normals != "pca" else [])
    return methods + (["cgal-jet-smooth", "cgal-bilateral"] if cgal_available() else [])


def run_denoise(args) -> dict:
    from tqdm import tqdm

    cfg = PipelineConfig.from_yaml(args.config)
    if args.k is not None:
        cfg.normals.k = args.k
    if args.rounds is not None:
        cfg.denoise.rounds = args.rounds
    if args.iterations is not None:
        cfg.denoise.iterations = args.iterations
    if cfg.denoise.rounds < 1 or cfg.denoise.iterations < 1:
        raise ValueError(f"--rounds/--iterations: expected positive counts, got {cfg.denoise.rounds}/{cfg.denoise.iterations}")
    normals = args.normals or cfg.normals.method
    is_file = Path(args.shape).suffix != "" and (Path(args.shape).exists() or "/" in args.shape)
    # a user's file is denoised as it is; the benchmark's shapes get its medium noise unless told otherwise
    noise = args.noise if args.noise is not None else (None if is_file else "med")
    width = noise_width(noise)
    methods = args.methods or ([f"lu:{normals}"] if is_file else default_methods(normals))
    cache = StageCache(enabled=not args.no_cache)
    src = resolve_shape(args.shape, n_points=args.points, truth_from_file=width > 0)
    if getattr(args, "viewpoint", None) is not None:
        src = src.with_viewpoint(args.viewpoint)
    raw = noisy_points(src.points, width, args.seed)
    origin = local_origin(raw)
    local_src = src.translated(-origin)
    clean = stage_clean(cache, raw - origin, cfg.clean)
    noisy = clean.points
    colors = None if src.colors is None else src.colors[clean.index]
    rows: dict = {"noisy input": {"seconds": 0.0}}
    before = None
    if local_src.has_truth:
        before = surface_distance(noisy, local_src)
        rows["noisy input"].update({"mean": float(before.mean()), "rmse": float(np.sqrt((before**2).mean())),
                                    "chamfer": chamfer(noisy, local_src.points[np.isfinite(local_src.points).all(1)],
                                                       local_src.diagonal)})
    rows["noisy input"].update({"thickness": estimate_noise(noisy).thickness / clean.spacing})
    run = args.out or PROJECT_ROOT / "outputs" / "denoise" / f"{src.name}-{noise or 'as-is'}"
    clouds = {}
    for m in methods:
        t0 = time.perf_counter()
        with tqdm(total=len(noisy) * (1 + cfg.denoise.rounds), desc=f"{m:>16}", unit="pt", unit_scale=True,
                  disable=args.quiet, leave=False, mininterval=1.0) as bar:
            out, nrm = denoise_with(m, noisy, cfg, cache, progress=bar.update, with_normals=True)
        if nrm is not None:
            nrm = stage_orient(cache, out, nrm, cfg.orient, viewpoint=local_src.viewpoint)
        row = no_truth_figures(noisy, out, clean.spacing)
        d = None
        if local_src.has_truth:
            d = surface_distance(out, local_src)
            row.update({"mean": float(d.mean()), "rmse": float(np.sqrt((d**2).mean())),
                        "chamfer": chamfer(out, local_src.points[np.isfinite(local_src.points).all(1)], local_src.diagonal)})
        row["seconds"] = round(time.perf_counter() - t0, 1)
        rows[m] = row
        clouds[m] = (out, nrm, d)
    targets = {m: run / (f"denoised_{m.replace(':', '_')}.ply" if len(methods) > 1 else "denoised.ply") for m in clouds}
    inp = Path(args.shape).resolve() if Path(args.shape).is_file() else None
    if inp is not None and inp in [t.resolve() for t in [*targets.values(), run / "report.json", run / "report.md"]]:
        raise ValueError(f"--out: the outputs would overwrite the input {inp}; choose another directory")
    report = {"shape": src.name, "kind": src.kind, "input_rows": len(raw), "noise_width": width, "seed": args.seed,
              "cleaning": {"removed": clean.removed, "kept": len(clean.index), "spacing": clean.spacing},
              "frame_origin": [float(v) for v in origin], "denoise": vars(cfg.denoise),
              "distance_mode": None if not local_src.has_truth else
              ("exact point-to-mesh" if src.mesh is not None else "nearest reference point"),
              "results": rows, "outputs": {m: str(t) for m, t in targets.items()}, "output_dir": str(run)}
    write_denoise_outputs(run, report, clouds, targets, noisy, before, colors, origin, methods, cfg)
    return report


def write_denoise_outputs(run: Path, report: dict, clouds: dict, targets: dict, noisy: np.ndarray, before, colors,
                          origin: np.ndarray, methods: list[str], cfg: PipelineConfig) -> None:
    """Denoised clouds (PLY in the input's coordinates, with normals and colours), report and picture;
    written beside ``run`` first and moved in only once every file is complete."""
    with staged_dir(run) as tmp:
        for m, (out, nrm, _) in clouds.items():
            write_ply(tmp / targets[m].name, out + origin, normals=nrm, colors=colors)
        (tmp / "report.json").write_text(json.dumps(report, indent=1))
        rows = report["results"]
        spacing = report["cleaning"]["spacing"]
        head = (f"# Denoising {report['shape']} ({report['kind']}), "
                f"{'synthetic noise width ' + str(report['noise_width']) if report['noise_width'] else 'as scanned'}")
        removed = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in report["cleaning"]["removed"].items() if v) or "nothing"
        md = [head, "", f"{report['input_rows']} input rows; cleaning removed {removed}; spacing {spacing:.4g}. Lu et al. "
              f"update: {cfg.denoise.rounds} rounds x {cfg.denoise.iterations} iterations, K = {cfg.denoise.k}.", "",
              "Without ground truth: how far the points moved and the thickness (RMS distance of 16 neighbours to their "
              "plane), in spacings.", "", "| method | moved mean | moved p95 | thickness before | thickness after | seconds |",
              "|---|---|---|---|---|---|"]
        for m in methods:
            r = rows[m]
            md.append(f"| {m} | {r['moved_mean']:.3f} | {r['moved_p95']:.3f} | {r['thickness_before']:.3f} | "
                      f"{r['thickness_after']:.3f} | {r['seconds']} |")
        if report["distance_mode"] is not None:
            md += ["", f"Against the truth (/ GT diagonal; point-to-surface: {report['distance_mode']}):", "",
                   "| method | mean | RMSE | Chamfer to clean |", "|---|---|---|---|"]
            md += [f"| {m} | {r['mean']:.5f} | {r['rmse']:.5f} | {r['chamfer']:.5f} |" for m, r in rows.items()]
        md += ["", "![denoising](denoise.png)", ""]
        (tmp / "report.md").write_text("\n".join(md))
        if before is not None:
            panels = {m: (out, d) for m, (out, _, d) in clouds.items()}
            plot_denoise(noisy, before, panels, tmp / "denoise.png", title=f"{report['shape']}: distance to the surface",
                         label="distance / diagonal")
        else:
            moved = {m: (out, np.linalg.norm(out - noisy, axis=1) / spacing) for m, (out, _, _) in clouds.items()}
            plot_denoise(noisy, np.zeros(len(noisy)), moved, tmp / "denoise.png", label="moved (spacings)",
                         title=f"{report['shape']}: how far each point moved", vmax=float(max(
                             np.quantile(v, 0.95) for _, v in moved.values()) or 1.0))


def plot_denoise(noisy, before, clouds: dict, path: Path, *, title: str, label: str = "distance / diagonal",
                 vmax: float | None = None) -> None:
    """Side view of the noisy and denoised clouds coloured by a per-point value (distance to the surface)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = make_parser("python -m pipelines.denoise", __doc__, script="adafit-denoise", examples=[
        "python -m pipelines.denoise                                   # netsuke with the benchmark's medium noise",
        "python -m pipelines.denoise --shape scan.ply --out out/scan   # your file as it is: denoised.ply, report.md",
        "python -m pipelines.denoise --shape fandisk --noise high --methods lu:adafit-lite lu:pca",
    ])
    ap.add_argument("--shape", default="netsuke")
    ap.add_argument("--noise", default=None,
                    help="synthetic noise: low, med, high or a width (default: med for benchmark shapes, none for a file)")
    ap.add_argument("--viewpoint", nargs="+", default=None, metavar="X",
                    help="sensor position x y z (input coordinates), to orient the output normals")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--points", type=int, default=100_000, help="points sampled from a mesh given by path")
    ap.add_argument("--config", type=Path, default=PROJECT_ROOT / "configs" / "pipelines.yaml")
    ap.add_argument("--normals", default=None, help="normal estimator driving the update (default from the config)")
    ap.add_argument("--methods", nargs="+", default=None, help="lu:<normals>, cgal-jet-smooth, cgal-bilateral")
    ap.add_argument("--k", type=int, default=None, help="k of the classical normal estimators")
    ap.add_argument("--rounds", type=int, default=None)
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    report = run_denoise(args)
    if not args.quiet:
        if report["distance_mode"] is not None:
            print(f"{report['shape']}: point-to-surface distance ({report['distance_mode']}), / diagonal")
            for m, r in report["results"].items():
                print(f"  {m:>18}: mean {r['mean']:.5f}  RMSE {r['rmse']:.5f}  Chamfer {r['chamfer']:.5f}  ({r['seconds']} s)")
        print(f"{report['shape']}: in spacings of the input cloud")
        for m, r in report["results"].items():
            if m != "noisy input":
                print(f"  {m:>18}: moved mean {r['moved_mean']:.3f} (p95 {r['moved_p95']:.3f}), thickness "
                      f"{r['thickness_before']:.3f} -> {r['thickness_after']:.3f}  ({r['seconds']} s)")
        print(f"wrote {report['output_dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
