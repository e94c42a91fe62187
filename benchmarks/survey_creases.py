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

#: Horizontal distance (m) to a crease within which a point counts as "at a crease".
CREASE_BAND = 1.0

#: (row label, method, estimate_normals keyword arguments).
METHODS = (("PCA (k=auto)", "pca", {}),
           ("adafit-lite, network everywhere", "adafit-lite", {"gate": "never"}),
           ("adafit-lite, gated (the default)", "adafit-lite", {}))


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


def report(runs: list[dict], command: str, machine: str) -> str:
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
    return "\n".join(lines)


def main() -> int:
    from evaluation.normals import machine_line

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=250_000)
    ap.add_argument("--noise", type=float, nargs="+", default=[0.03, 0.10])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, default=None, help="a results file (Markdown; JSON beside it)")
    args = ap.parse_args()
    runs = [run(args.points, noise, args.seed) for noise in args.noise]
    if args.out is not None:
        cmd = "python benchmarks/survey_creases.py " + " ".join(sys.argv[1:])
        args.out.write_text(report(runs, cmd.strip(), machine_line()) + "\n")
        args.out.with_suffix(".json").write_text(json.dumps(runs, indent=1) + "\n")
    else:
        print(json.dumps(runs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
