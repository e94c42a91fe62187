"""Viewpoint orientation on virtual scans with exact truth: does turning a normal that faces away from its sensor
onto the horizon (``adafit.geometry.orientation.clamp_to_visible``) help or hurt against the truth?

``python -m research.studies.visibility_clamp [--split val] [--views single few]``

Each mesh of the split is scanned (``adafit.data.virtual_scan``: a 320 x 240 pinhole camera per view, depth noise
0.1% of the range), its normals estimated with the pipelines' default model, oriented toward each point's sensor
(``orient_normals(method="viewpoint")``), then three ways of ending: the propagated signs as they are (the method
before the turn), the same with the facing-away normals turned onto the horizon (the method now), and each
normal's sign set by its own line of sight alone (a per-point flip). Against the hit face's normal (turned to the side the sensor saw): mean angle error,
the share wrong by more than 90 degrees, and the share facing the sensor, for all points and for those the sensor
saw at grazing incidence (true cosine < 0.1). Writes ``research/reports/visibility_clamp_<split>.md``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from adafit.cli import cli_main
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT, data_root
from adafit.data.virtual_scan import FEW_VIEWS, SINGLE_VIEW, viewpoints, virtual_scan
from adafit.geometry.orientation import clamp_to_visible, orient_normals
from adafit.normals import estimate_normals
from evaluation.normals import machine_line
from evaluation.report import command_line

VIEWS = {"single": SINGLE_VIEW, "few": FEW_VIEWS}


def figures(n, truth, sight, grazing):
    c = np.clip((n * truth).sum(1), -1, 1)
    err = np.degrees(np.arccos(c))
    facing = (n * sight).sum(1) >= 0
    return {"err": float(err.mean()), "wrong": float((err > 90).mean()), "facing": float(facing.mean()),
            "err_grazing": float(err[grazing].mean()) if grazing.any() else float("nan"),
            "wrong_grazing": float((err[grazing] > 90).mean()) if grazing.any() else float("nan")}


@cli_main
def main(argv: list[str] | None = None) -> int:
    import trimesh

    ap = argparse.ArgumentParser(prog="python -m research.studies.visibility_clamp", description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="val", choices=["train", "val", "test", "extra_train"])
    ap.add_argument("--views", nargs="+", default=["single", "few"], choices=list(VIEWS))
    ap.add_argument("--max-meshes", type=int, default=6)
    args = ap.parse_args(argv)
    meshes = sorted(p for p in (data_root() / "meshes" / args.split).iterdir()
                    if p.suffix.lower() in (".obj", ".off", ".stl", ".ply"))[:args.max_meshes]
    rows = []
    totals = {k: [] for k in ("as_is", "clamped", "flip")}
    t0 = time.time()
    for path in meshes:
        m = trimesh.load(path, force="mesh", process=True)
        for view in args.views:
            scan = virtual_scan(m.vertices, m.faces, viewpoints(m.vertices, VIEWS[view]), depth_noise=0.001, seed=0)
            p = scan.points
            sight = scan.sensors - p
            sight /= np.linalg.norm(sight, axis=1, keepdims=True)
            raw_front = float(((scan.normals * sight).sum(1) > 0).mean())
            truth = scan.normals * np.where((scan.normals * sight).sum(1) < 0, -1.0, 1.0)[:, None]
            grazing = (truth * sight).sum(1) < 0.1
            est = estimate_normals(p)
            clamped = orient_normals(p, est, method="viewpoint", viewpoint=scan.sensors).normals
            # the propagated signs alone: the turn moves a normal by less than 90 degrees, so its sign is kept
            as_is = est * np.where((est * clamped).sum(1) < 0, -1.0, 1.0)[:, None]
            assert np.allclose(clamp_to_visible(p, as_is, scan.sensors), clamped)
            ways = {"as_is": as_is, "clamped": clamped,
                    "flip": est * np.where((est * sight).sum(1) < 0, -1.0, 1.0)[:, None]}
            row = {"mesh": path.stem, "view": view, "points": len(p), "raw_front": raw_front,
                   "grazing": float(grazing.mean())}
            for k, n in ways.items():
                row[k] = figures(n, truth, sight, grazing)
                totals[k].append((len(p), row[k]))
            rows.append(row)
            print(f"{path.stem} {view}: {len(p)} points, " + ", ".join(
                f"{k} {row[k]['err']:.2f} deg / wrong {100 * row[k]['wrong']:.2f}% / facing {100 * row[k]['facing']:.2f}%"
                for k in ways), file=sys.stderr, flush=True)
    lines = [f"# Viewpoint orientation: clamping facing-away normals to the horizon ({args.split})", "",
             f"    {command_line('python -m research.studies.visibility_clamp', argv)}", "", machine_line(), "",
             __doc__.split("\n\n")[2].replace("\n", " "), "",
             "| mesh | view | points | grazing | way | angle error | wrong > 90 deg | facing the sensor | "
             "error at grazing | wrong at grazing |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for k in ("as_is", "clamped", "flip"):
            f = r[k]
            lines.append(f"| {r['mesh']} | {r['view']} | {r['points']:,} | {100 * r['grazing']:.2f}% | {k} | {f['err']:.3f} | "
                         f"{100 * f['wrong']:.3f}% | {100 * f['facing']:.3f}% | {f['err_grazing']:.2f} | "
                         f"{100 * f['wrong_grazing']:.2f}% |")
    lines += ["", "Point-weighted over every scan:", "", "| way | angle error | wrong > 90 deg | facing the sensor | "
              "error at grazing |", "|---|---|---|---|---|"]
    for k, vals in totals.items():
        w = np.array([n for n, _ in vals], dtype=float)
        avg = {q: float(np.nansum([f[q] * n for n, f in vals]) / w.sum()) for q in ("err", "wrong", "facing", "err_grazing")}
        lines.append(f"| {k} | {avg['err']:.3f} | {100 * avg['wrong']:.3f}% | {100 * avg['facing']:.3f}% | "
                     f"{avg['err_grazing']:.2f} |")
    lines += ["", f"{time.time() - t0:.0f} s."]
    out = PROJECT_ROOT / "research" / "reports" / f"visibility_clamp_{args.split}.md"
    with atomic_path(out) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
