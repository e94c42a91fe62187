"""The committed baseline result: ``python -m evaluation.baselines``.

1. For PCA and jet, choose k in {18, 112, 450} on the train split (lowest six-column average).
2. Report PCA and jet at all three k, and Open3D, CGAL PCA and CGAL jet at the selected k, on
   the test split. Open3D's and CGAL's PCA are the same estimator as ours (covariance
   eigenvector), so they take PCA's k; CGAL's jet takes our jet's k.
3. Check the noise model and the metric on the authentic PCPNet armadillo100k.

Writes ``results/baselines.md`` (+ ``.json``, PGP curves PNG). Normals are cached, so a re-run
only recomputes what changed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from adafit.baselines import cgal_available
from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT
from evaluation.normals import evaluate, machine_line
from evaluation.pcpnet_check import armadillo_normals, noise_model_check
from evaluation.report import plot_pgp

KS = (18, 112, 450)


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m evaluation.baselines", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "results")
    ap.add_argument("--no-cgal", action="store_true", help="leave the CGAL rows out even where it is installed")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    bench = Benchmark()
    bar = tqdm(unit="cloud", desc="baselines")

    def on_job(label, shape, v, dt):
        bar.set_postfix_str(f"{label} {shape}/{v}", refresh=False)
        bar.update(1)

    sel_methods = [(m, k) for m in ("pca", "jet") for k in KS]
    train = evaluate(sel_methods, "train", bench=bench, on_job=on_job)
    chosen = {}
    for m in ("pca", "jet"):
        chosen[m] = min(KS, key=lambda k: train.average(f"{m} (k={k})"))
    test_methods = list(sel_methods) + [("open3d", chosen["pca"])]
    if cgal_available() and not args.no_cgal:
        test_methods += [("cgal-pca", chosen["pca"]), ("cgal-jet", chosen["jet"])]
    test = evaluate(test_methods, "test", bench=bench, on_job=on_job)
    bar.close()
    noise = noise_model_check()
    arm = armadillo_normals([(m, k) for m in ("pca", "jet") for k in KS])
    wall = time.perf_counter() - t_start
    md = [
        "# Classical baselines on the mesh benchmark",
        "",
        "Command: `python -m evaluation.baselines`  ",
        f"Machine: {machine_line()}  ",
        f"Benchmark {bench.config.digest()} (configs/benchmark.yaml; protocol in adafit/data/benchmark.py). "
        f"Wall time of the run that wrote this file: {wall / 60:.1f} min (normals cached by earlier runs are reused).",
        "",
        "Values: RMS unoriented angle error (degrees) over the 5,000 test points of each shape, averaged over the "
        "split's shapes (PCPNet's convention, the layout of AdaFit's Table 1). PGP AUC: area under the share of "
        "test points below each angle threshold, 0-90°, pooled over all columns.",
        "",
        "## k chosen on the train split",
        "",
        train.to_markdown(title="Train split (14 shapes): PCA and jet at k = 18 / 112 / 450"),
        "Chosen: " + ", ".join(f"{m} k={k}" for m, k in chosen.items())
        + ". Open3D and CGAL's PCA compute the same covariance eigenvector as PCA and take its k; CGAL's jet "
        "(degree-2 jet, CGAL's default) takes the jet's k.",
        "",
        "## Test split",
        "",
        test.to_markdown(title="Test split (12 shapes)"),
        "![PGP curves, test split](baselines_test_pgp.png)",
        "",
        "## Sanity checks on the authentic PCPNet armadillo100k",
        "",
        "Noise model: distance of each noisy point to the tangent plane of its nearest clean point (GT normals), "
        "in units of the bounding-box diagonal.",
        "",
        "| noise | median | p90 | p99 |",
        "|---|---|---|---|",
    ]
    md += [f"| {k} | {v['median']:.4f} | {v['p90']:.4f} | {v['p99']:.4f} |" for k, v in noise.items()]
    md += [
        "",
        "Metric: RMS angle error on clean armadillo100k's own 5,000 test points (its `.pidx`) with its GT normals. "
        "The paper reports PCA 12.29 and jet 12.23 averaged over PCPNet's clean *test* shapes "
        "(armadillo is a training shape there, and the paper's k differs), so only the order of magnitude is comparable.",
        "",
        "| method | RMS angle error (°) |",
        "|---|---|",
    ]
    md += [f"| {k} | {v:.2f} |" for k, v in arm.items()]
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / "baselines.md") as tmp:
        tmp.write_text("\n".join(md) + "\n")
    with atomic_path(args.out / "baselines.json") as tmp:
        tmp.write_text(json.dumps({"machine": machine_line(), "benchmark": bench.config.digest(), "chosen_k": chosen,
                                   "train": train.to_json(), "test": test.to_json(), "noise_check": noise,
                                   "armadillo100k": arm, "wall_seconds": wall}, indent=1))
    plot_pgp(test, args.out / "baselines_test_pgp.png")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
