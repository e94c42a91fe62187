"""Point-cloud denoising: ``python -m pipelines.denoise [--shape netsuke] [--noise med]``.

Each method denoises the same noisy cloud: the normal-guided update of Lu et al. 2020 driven by
AdaFit or PCA normals (normals re-estimated each round), and, where the ``cgal`` package is
present, CGAL's jet smoothing and bilateral smoothing. Reports the point-to-surface distance
before and after (mean and RMSE, units of the GT diagonal) and the Chamfer distance to the clean
cloud; writes each denoised cloud, a JSON + Markdown report and a PNG.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from adafit.baselines import cgal_available
from adafit.cli import cli_main
from adafit.data.io import atomic_path, save_figure, write_cloud
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.denoise import cgal_bilateral_smooth, cgal_jet_smooth
from evaluation.surface import point_to_mesh
from pipelines.cache import StageCache, fingerprint
from pipelines.config import NormalsConfig, PipelineConfig
from pipelines.source import Source, noise_width, noisy_points, resolve_shape
from pipelines.stages import check_cloud, stage_denoise, stage_normals


def surface_distance(points: np.ndarray, src: Source) -> np.ndarray:
    """Distance of each point to the true surface (exact with a mesh, else to the nearest reference point), / diagonal."""
    if src.mesh is not None:
        v, f = src.mesh
        return point_to_mesh(points, v, f) / float(np.linalg.norm(v.max(0) - v.min(0)))
    return cKDTree(src.reference).query(points, workers=-1)[0] / src.diagonal


def chamfer(a: np.ndarray, b: np.ndarray, diag: float) -> float:
    """Mean nearest-neighbour distance a->b plus b->a, halved, / diagonal."""
    return float((cKDTree(b).query(a, workers=-1)[0].mean() + cKDTree(a).query(b, workers=-1)[0].mean()) / 2 / diag)


def denoise_with(method: str, noisy: np.ndarray, cfg: PipelineConfig, cache: StageCache, progress=None) -> np.ndarray:
    """Denoised points by one method: ``lu:<normals>`` (e.g. ``lu:adafit-lite``), ``cgal-jet-smooth``, ``cgal-bilateral``."""
    if method.startswith("lu:"):
        ncfg = NormalsConfig(method=method[3:], k=cfg.normals.k)
        n = stage_normals(cache, noisy, ncfg, progress=progress)
        return stage_denoise(cache, noisy, n, ncfg, cfg.denoise, progress=progress)[0]
    if method == "cgal-jet-smooth":
        key = fingerprint(noisy, method, 30)
        return cache.get("cgal-smooth", key, lambda: {"p": cgal_jet_smooth(noisy, k=30)})["p"]
    if method == "cgal-bilateral":
        n = stage_normals(cache, noisy, NormalsConfig(method="pca", k=cfg.normals.k))
        key = fingerprint(noisy, n, method, cfg.denoise.k)
        return cache.get("cgal-smooth", key, lambda: {"p": cgal_bilateral_smooth(noisy, n, k=cfg.denoise.k)})["p"]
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
    methods = args.methods or default_methods(normals)
    cache = StageCache(enabled=not args.no_cache)
    src = resolve_shape(args.shape, n_points=args.points)
    width = noise_width(args.noise if args.noise is not None else "med")
    noisy = check_cloud(noisy_points(src.points, width, args.seed))
    diag = src.diagonal
    before = surface_distance(noisy, src)
    rows = {"noisy input": {"mean": float(before.mean()), "rmse": float(np.sqrt((before**2).mean())),
                            "chamfer": chamfer(noisy, src.points, diag), "seconds": 0.0}}
    run = args.out or PROJECT_ROOT / "outputs" / "denoise" / f"{src.name}-{args.noise or 'med'}"
    clouds = {}
    for m in methods:
        t0 = time.perf_counter()
        with tqdm(total=len(noisy) * (1 + cfg.denoise.rounds), desc=f"{m:>16}", unit="pt", unit_scale=True,
                  disable=args.quiet, leave=False, mininterval=1.0) as bar:
            out = denoise_with(m, noisy, cfg, cache, progress=bar.update)
        d = surface_distance(out, src)
        rows[m] = {"mean": float(d.mean()), "rmse": float(np.sqrt((d**2).mean())), "chamfer": chamfer(out, src.points, diag),
                   "seconds": round(time.perf_counter() - t0, 1)}
        clouds[m] = (out, d)
    targets = {m: run / f"denoised_{m.replace(':', '_')}.ply" for m in clouds}
    inp = Path(args.shape).resolve() if Path(args.shape).is_file() else None
    if inp is not None and inp in [t.resolve() for t in [*targets.values(), run / "report.json", run / "report.md"]]:
        raise ValueError(f"--out: the outputs would overwrite the input {inp}; choose another directory")
    run.mkdir(parents=True, exist_ok=True)  # only once every method has finished: nothing half-written
    for m, (out, _) in clouds.items():
        write_cloud(targets[m], out)
    report = {"shape": src.name, "kind": src.kind, "noise_width": width, "seed": args.seed, "denoise": vars(cfg.denoise),
              "distance_mode": "exact point-to-mesh" if src.mesh is not None else "nearest reference point",
              "results": rows, "output_dir": str(run)}
    with atomic_path(run / "report.json") as tmp:
        tmp.write_text(json.dumps(report, indent=1))
    md = [f"# Denoising {src.name} ({src.kind}), noise width {width}", "",
          f"Distances / GT diagonal; point-to-surface: {report['distance_mode']}. Lu et al. update: "
          f"{cfg.denoise.rounds} rounds x {cfg.denoise.iterations} iterations, K = {cfg.denoise.k}.", "",
          "| method | mean | RMSE | Chamfer to clean | seconds |", "|---|---|---|---|---|"]
    md += [f"| {m} | {r['mean']:.5f} | {r['rmse']:.5f} | {r['chamfer']:.5f} | {r['seconds']} |" for m, r in rows.items()]
    md += ["", "![denoising](denoise.png)", ""]
    with atomic_path(run / "report.md") as tmp:
        tmp.write_text("\n".join(md))
    plot_denoise(noisy, before, clouds, run / "denoise.png", title=f"{src.name}: distance to the surface")
    return report


def plot_denoise(noisy, before, clouds: dict, path: Path, *, title: str) -> None:
    """Side view of the noisy and denoised clouds coloured by distance to the surface."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("noisy input", noisy, before)] + [(m, p, d) for m, (p, d) in clouds.items()]
    vmax = float(np.quantile(before, 0.95))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.3 * len(panels), 3.6), dpi=90)
    sel = np.random.default_rng(0).choice(len(noisy), min(30000, len(noisy)), replace=False)
    for ax, (name, p, d) in zip(np.atleast_1d(axes), panels):
        sc = ax.scatter(p[sel, 0], p[sel, 1], c=d[sel], s=0.3, cmap="magma", vmin=0, vmax=vmax)
        ax.set_title(f"{name}\nmean {d.mean():.4f}", fontsize=8)
        ax.set_aspect("equal")
        ax.axis("off")
    fig.colorbar(sc, ax=axes, shrink=0.7, label="distance / diagonal")
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.denoise", description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="netsuke")
    ap.add_argument("--noise", default=None, help="low, med (default), high or a width")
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
        print(f"{report['shape']}: point-to-surface distance ({report['distance_mode']}), / diagonal")
        for m, r in report["results"].items():
            print(f"  {m:>18}: mean {r['mean']:.5f}  RMSE {r['rmse']:.5f}  Chamfer {r['chamfer']:.5f}  ({r['seconds']} s)")
        print(f"wrote {report['output_dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
