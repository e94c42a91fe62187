"""Which normals the denoiser wants: ``python -m research.studies.denoise_normals [--shapes elephant ...]``.

The pipelines denoise a noisy cloud with the normal-guided update of Lu et al. 2020
(:func:`adafit.geometry.denoise.normal_guided_update`) before they reconstruct it. Normals that are closer to the
benchmark's labels (the normal of the sample each noisy point was moved from) have made that chain worse, not better
(research/experiments.md, sessions 17-18). This study holds the cloud fixed and swaps the normals alone: those of
``--model`` with its plain patch (``k=512``) and with ``k="auto"``, and the exact labels (``--sources`` adds a
smoothed exact field and PCA, :data:`SOURCES`). For each it runs the update
over a grid of neighbourhoods K and iteration counts T and scores the result the way the denoise job does: the RMS
point-to-mesh distance over the bounding-box diagonal. It also gives each normal set's RMS angle error over all
points. Writes ``research/reports/denoise_normals.{md,json}`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.denoise import normal_guided_update
from adafit.geometry.orientation import average_unoriented
from adafit.geometry.surface_distance import point_to_mesh
from adafit.normals import estimate_normals
from evaluation.metrics import angle_errors, rms
from evaluation.normals import machine_line
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line, write_study

SOURCES = ("k=512", "k=auto", "labels", "labels averaged", "pca k=128")
"""Normal sets: ``--model`` at k=512 and k="auto"; the exact labels; the labels averaged over each point's 64
nearest points (a smoothed exact field); PCA over 128 neighbours (a plane fitted through the noisy neighbourhood,
the pipelines' reference normals)."""
DEFAULT_SOURCES = SOURCES[:3]
GLOSSARY = {
    "k=512": "`k=512`, `{model}` with its plain 512-point patch (the pipelines' `normals.adafit_k`)",
    "k=auto": "`k=auto`, the same with `k=\"auto\"`",
    "labels": "`labels`, the exact labels (the normal of each point's own sample, what the normals benchmark scores)",
    "labels averaged": "`labels averaged`, the labels averaged over each point's 64 nearest points",
    "pca k=128": "`pca k=128`, PCA over 128 neighbours (the pipelines' reference normals)",
}


def normal_set(name: str, points: np.ndarray, labels: np.ndarray, model: str) -> np.ndarray:
    """(n, 3) normals of the set ``name`` (:data:`SOURCES`) for an (n, 3) cloud with (n, 3) exact ``labels``."""
    if name == "labels":
        return labels
    if name == "labels averaged":
        idx = cKDTree(points).query(points, k=64, workers=-1)[1]  # the first is the point itself
        return average_unoriented([labels[idx[:, j]] for j in range(idx.shape[1])])  # the labels are unoriented
    if name == "pca k=128":
        return estimate_normals(points, "pca", k=128)
    if name in ("k=512", "k=auto"):
        return estimate_normals(points, model, k=512 if name == "k=512" else "auto")
    raise ValueError(f"normal_set: expected one of {SOURCES}, got {name!r}")


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.denoise_normals", description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", nargs="+", default=["elephant", "featuretype", "armadillo", "homer"],
                    help="benchmark shapes (train split by default: the pipelines were tuned there)")
    ap.add_argument("--model", default="adafit-lite-v1", help="normal estimator (the pipelines' default)")
    ap.add_argument("--noise", default="med", choices=["low", "med", "high"])
    ap.add_argument("--ks", nargs="+", type=int, default=[10, 20, 40], help="neighbourhoods K of the update")
    ap.add_argument("--iterations", nargs="+", type=int, default=[5, 15, 30], help="iteration counts T")
    ap.add_argument("--sources", nargs="+", default=list(DEFAULT_SOURCES), choices=SOURCES, help="normal sets")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    sources = args.sources
    out = args.out or PROJECT_ROOT / "docs" / "studies" / "denoise_normals.md"
    bench = Benchmark()
    t0 = time.perf_counter()
    rows = []
    for shape in args.shapes:
        s = bench.load(shape, args.noise, with_mesh=True)
        v, f = np.asarray(s.mesh.vertices), np.asarray(s.mesh.faces)
        diag = float(np.linalg.norm(v.max(0) - v.min(0)))
        normals = {n: normal_set(n, s.points, s.normals, args.model) for n in sources}
        row = {"shape": shape, "angle_rms": {n: rms(angle_errors(x, s.normals)) for n, x in normals.items()},
               "noisy_rms": float(np.sqrt(np.mean((point_to_mesh(s.points, v, f) / diag) ** 2))), "denoised": {}}
        for k in args.ks:
            for t in args.iterations:
                row["denoised"][f"K={k}, T={t}"] = {
                    n: float(np.sqrt(np.mean((point_to_mesh(normal_guided_update(s.points, x, k=k, iterations=t), v, f)
                                              / diag) ** 2))) for n, x in normals.items()}
        rows.append(row)
        print(f"{shape}: done ({(time.perf_counter() - t0) / 60:.1f} min)", file=sys.stderr, flush=True)
    cells = [(r["shape"], c, d) for r in rows for c, d in r["denoised"].items()]
    wins = {n: sum(min(d, key=d.get) == n for _, _, d in cells) for n in sources}
    md = ["# Which normals the denoiser wants", "",
          f"Command: `{command_line('python -m research.studies.denoise_normals', argv)}` "
          f"({(time.perf_counter() - t0) / 60:.1f} min). Machine: {machine_line()}.", "",
          f"Clouds: the benchmark's {args.noise}-noise clouds of {', '.join(args.shapes)} (train split). Normals: "
          + "; ".join(GLOSSARY[n].format(model=args.model) for n in sources) + ". Each drives `normal_guided_update` (Lu et al. 2020) with K neighbours for T iterations; values "
          "are the denoised cloud's RMS point-to-mesh distance / bounding-box diagonal, **bold** the best normals "
          "of each cell.", "",
          f"Best normals over the {len(cells)} cells: " + ", ".join(f"{n} {wins[n]}" for n in sources) + ".", "",
          "RMS angle error (°) of each normal set over all points, and the noisy cloud's distance:", ""]
    md += markdown_table(["shape", "noisy cloud"] + sources,
                         [[r["shape"], f"{r['noisy_rms']:.5f}"] + [f"{r['angle_rms'][n]:.2f}" for n in sources]
                          for r in rows])
    md += ["", "Denoised distance:", ""]
    table = []
    for shape, c, d in cells:
        best = min(d, key=d.get)
        table.append([shape, c] + [f"**{d[n]:.5f}**" if n == best else f"{d[n]:.5f}" for n in sources])
    md += markdown_table(["shape", "update"] + sources, table) + [""]
    write_study(out, md, rows)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
