"""Normals on the synthetic survey block against its exact normals, within 1 m of creases and away from them.

    python benchmarks/survey_creases.py [--points 250000] [--noise 0.03 0.10] [--out results/survey_creases.md]

A block of :mod:`adafit.data.synthetic_survey` per noise level (vertical range noise in metres), its points
shuffled (the estimators must not lean on the generator's grid order). Each method runs through
:func:`adafit.normals.estimate_normals` with its defaults (``smooth="auto"`` included), one after another in
this process. The error is the unoriented angle to the exact normal of the top surface at the point's own (x, y)
(:meth:`SurveyBlock.normals`); "creases" are the points within 1 m (horizontal) of a building's outline, a gable's
ridge or a car's outline (:meth:`SurveyBlock.crease_distance`), "crowns" the points on trees, "elsewhere" the rest.
Mean and RMS angle error (degrees) per group, and the wall time of the whole call.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from adafit.normals import CLASSICAL

#: Horizontal distance (m) to a crease within which a point counts as "at a crease".
CREASE_BAND = 1.0

#: (row label, method, estimate_normals keyword arguments).
METHODS = (("PCA (k=auto)", "pca", {}),
           ("adafit-lite, network everywhere (gate=never)", "adafit-lite", {"gate": "never"}),
           ("adafit-lite, gated (the default, gate=3)", "adafit-lite", {}),
           ("adafit-lite, gated, bfloat16 layers", "adafit-lite", {"precision": "bfloat16"}))


def run(n_points: int, noise: float, seed: int, methods=METHODS) -> dict:
    from adafit.data.synthetic_survey import make_points
    from adafit.normals import estimate_normals
    from evaluation.metrics import angle_errors

    pts, blk = make_points(n_points, seed=seed, noise=noise)
    pts = pts[np.random.default_rng(seed).permutation(len(pts))]
    local = pts - np.asarray(blk.origin)
    truth = blk.normals(local[:, 0], local[:, 1])
    _, cls = blk.height(local[:, 0], local[:, 1])
    crease = blk.crease_distance(local[:, 0], local[:, 1]) <= CREASE_BAND
    groups = {"creases": crease, "crowns": ~crease & (cls == 5), "elsewhere": ~crease & (cls != 5)}
    out = {"points": len(pts), "noise": noise, "seed": seed, "groups": {g: int(m.sum()) for g, m in groups.items()},
           "rows": []}
    centred = local - local.mean(0)  # UTM-sized coordinates lose float precision in the patches
    for label, method, kw in methods:
        t0 = time.perf_counter()
        nrm = estimate_normals(centred, method, **kw)
        dt = time.perf_counter() - t0
        err = angle_errors(nrm, truth)
        row = {"label": label, "seconds": dt}
        for g, m in groups.items():
            row[g] = {"mean": float(err[m].mean()), "rms": float(np.sqrt((err[m] ** 2).mean()))}
        out["rows"].append(row)
        print(f"noise {noise:g}: {label}: {dt:.1f} s, creases {row['creases']['mean']:.2f}, "
              f"elsewhere {row['elsewhere']['mean']:.2f}", flush=True)
    return out


def tiled_rows(folders: list[Path]) -> list[str]:
    """Markdown rows of the tiled runs of ``benchmarks/survey_scale.py`` in ``folders`` (each the ``--out`` of one
    run; its ``<points>/figures.json``): the tile normals (the sum over tiles of the normals stage), every tile
    stage, the wall time, and truth -> mesh RMSE over the top surface and within 1 m of creases."""
    rows = ["| tile normals | normals stage, s (sum over tiles) | tile stages, s | wall, s | truth -> mesh RMSE, m | "
            "within 1 m of creases, m |", "|---|---|---|---|---|---|"]
    for folder in folders:
        f = _tiled_figures(folder)
        t, cfg = f["tiled"], f["tile_config"]
        label = cfg["normals"] + (f" (gate={cfg['gate']}, {cfg.get('precision', 'float32')})"
                                  if cfg["normals"] not in CLASSICAL else "")
        sums = t["tile_stage_seconds_sum"]
        rows.append(f"| {label} | {sums['normals']:.1f} | {sums['tile_total']:.1f} | {t['wall_seconds']:.1f} | "
                    f"{t['truth']['rmse']:.4f} | {t['truth']['creases_rmse']:.4f} |")
    return rows


def _tiled_figures(folder: Path) -> dict:
    """The one ``<points>/figures.json`` of a ``benchmarks/survey_scale.py --out folder`` run."""
    found = sorted(folder.glob("*/figures.json"))
    if len(found) != 1:
        raise ValueError(f"--tiled {folder}: expected one <points>/figures.json, found {len(found)}")
    return json.loads(found[0].read_text())


def report(runs: list[dict], command: str, machine: str, tiled: list[Path] = ()) -> str:
    lines = ["# Normals at the survey block's creases, against its exact normals", "",
             f"Command: `{command}`  ", f"Machine: {machine}", "",
             __doc__.split("\n\n", 2)[2].strip().replace("\n", " "), ""]
    for r in runs:
        g = r["groups"]
        lines += [f"## {r['noise'] * 100:g} cm noise ({r['points']:,} points, seed {r['seed']}: {g['creases']:,} at "
                  f"creases, {g['crowns']:,} on crowns, {g['elsewhere']:,} elsewhere)", "",
                  "| method | creases, mean (RMS) | crowns | elsewhere | seconds |", "|---|---|---|---|---|"]
        for row in r["rows"]:
            cells = [f"{row[k]['mean']:.2f} ({row[k]['rms']:.2f})" for k in ("creases", "crowns", "elsewhere")]
            lines.append(f"| {row['label']} | " + " | ".join(cells) + f" | {row['seconds']:.1f} |")
        lines.append("")
    if tiled:
        figs = [_tiled_figures(d) for d in tiled]
        lines += [f"## In tiles: the mesh of a {figs[0]['points']:,}-point block", "",
                  "Each row: `" + "`, `".join(f["command"] for f in figs) + "`, one after another on this machine "
                  "(2 workers).", ""]
        lines += tiled_rows(list(tiled)) + [""]
    return "\n".join(lines)


def main() -> int:
    from evaluation.normals import machine_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=250_000)
    ap.add_argument("--noise", type=float, nargs="+", default=[0.03, 0.10])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, default=None, help="a results file (Markdown; JSON beside it)")
    ap.add_argument("--tiled", type=Path, nargs="*", default=[],
                    help="--out folders of benchmarks/survey_scale.py runs to add to the report (their figures.json)")
    args = ap.parse_args()
    runs = [run(args.points, noise, args.seed) for noise in args.noise]
    if args.out is not None:
        cmd = "python benchmarks/survey_creases.py " + " ".join(sys.argv[1:])
        args.out.write_text(report(runs, cmd.strip(), machine_line(), args.tiled) + "\n")
        args.out.with_suffix(".json").write_text(json.dumps(runs, indent=1) + "\n")
    else:
        print(json.dumps(runs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
