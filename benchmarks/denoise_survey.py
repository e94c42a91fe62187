"""Survey denoising against the truth: the synthetic block per class, in one grid and in tiles, and the shared lidar.

    nohup python benchmarks/denoise_survey.py --part block > outputs/denoise_survey/block.log 2>&1 &
    python benchmarks/denoise_survey.py --part files
    python benchmarks/denoise_survey.py --part tiled --tiled-points 10000000
    python benchmarks/denoise_survey.py --part reconstruct
    python benchmarks/denoise_survey.py --report            # results/denoise_survey.md from the parts' JSON

Parts (each writes ``outputs/denoise_survey/<part>.json``; ``--report`` joins them into the results file):

- ``block``: blocks of :mod:`adafit.data.synthetic_survey` (``--seeds``, ``--noise`` in metres, ``--points`` each),
  denoised in one grid by :func:`pipelines.denoise.run` with the job's defaults (``lu:adafit-lite``; along the
  vertical the update's normals are its surface test's planes, so another normals method moves no point otherwise),
  and CGAL's ``jet_smooth_point_set`` at k = 16 and 32 (the strongest
  simple alternative, where the ``cgal`` package is installed), all on the same noisy points. Against the truth
  (the vertical error ``z - height(x, y)`` at each point's own position, before and after) per class: RMSE, p99 of
  the absolute error, median move; the vegetation's canopy top (the highest point of each 2 m cell) change.
- ``tiled``: one block of ``--tiled-points`` denoised in tiles over Dask (:func:`pipelines.survey.denoise.run_tiled_denoise`,
  2 workers), the same figures.
- ``files``: the shared lidar files (``<data root>/lidar``) with the job's defaults: per class, the move in the
  file's units (median, p99, max), the points held and why, the largest move in noise estimates, and the change of
  the highest point of each cell (5 ft on autzen_trim, 2 m elsewhere; vegetation only where there is vegetation).
- ``reconstruct``: :func:`pipelines.reconstruct.run` on a block with denoising forced on and off, truth -> mesh.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUT = ROOT / "outputs" / "denoise_survey"
RESULTS = ROOT / "results" / "denoise_survey.md"
CLASS_NAMES = {1: "cars (1)", 2: "ground (2)", 5: "high vegetation (5)", 6: "buildings (6)"}
SURFACES = (1, 2, 6)


def machine() -> str:
    import os

    import torch

    return (f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, torch "
            f"{torch.__version__} ({torch.get_num_threads()} threads)")


def block_points(n: int, seed: int, noise: float):
    """(points (m, 3) world, classes (m,), block) of a synthetic block with ``noise`` m of vertical range noise."""
    from adafit.data.synthetic_survey import SurveyBlock, side_for

    blk = SurveyBlock.make(side_for(n), seed)
    parts = list(blk.sample_strips(noise=noise))
    return np.concatenate([p for p, _ in parts]), np.concatenate([c for _, c in parts]), blk


def cell_tops(points: np.ndarray, cell: float) -> dict:
    """{cell key: highest z} over ``points`` (m, 3)."""
    key = np.floor(points[:, :2] / cell).astype(np.int64)
    k = key[:, 0] * 10_000_019 + key[:, 1]
    order = np.lexsort((points[:, 2], k))
    last = np.r_[np.flatnonzero(np.diff(k[order])), len(order) - 1]
    return dict(zip(k[order][last].tolist(), points[order][last, 2].tolist()))


def top_change(before: np.ndarray, after: np.ndarray, cell: float) -> dict:
    """The change of each cell's highest point (after - before; cells by the input's xy): median and p10, count."""
    a, b = cell_tops(before, cell), cell_tops(np.column_stack([before[:, :2], after[:, 2]]), cell)
    d = np.array([b[k] - a[k] for k in a])
    return {"cells": len(d), "median": float(np.median(d)) if len(d) else 0.0,
            "p10": float(np.quantile(d, 0.1)) if len(d) else 0.0, "min": float(d.min()) if len(d) else 0.0}


def truth_table(blk, noisy: np.ndarray, out: np.ndarray, classes: np.ndarray) -> dict:
    """Per class and over the surfaces: RMSE and p99 |error| before and after, median move (metres)."""
    shift = np.asarray(blk.origin)
    p0, p1 = noisy - shift, out - shift
    e0 = p0[:, 2] - blk.height(p0[:, 0], p0[:, 1])[0]
    e1 = p1[:, 2] - blk.height(p1[:, 0], p1[:, 1])[0]
    moved = np.linalg.norm(out - noisy, axis=1)
    # A point stored with 1 mm coordinates that lands across a wall or a car's side from where it was sampled has
    # metres of "error" before any denoising: such points (the input's error over 1 m) are left out, and counted.
    edge = np.abs(e0) > 1.0
    rows = {"left out: across a wall after quantisation": int(edge.sum())}
    classes = np.where(edge, 255, classes)
    for name, sel in [*[(CLASS_NAMES[c], classes == c) for c in CLASS_NAMES], ("surfaces (1, 2, 6)", np.isin(classes, SURFACES))]:
        if not sel.any():
            continue
        rows[name] = {"points": int(sel.sum()), "rmse_before": float(np.sqrt(np.mean(e0[sel] ** 2))),
                      "rmse_after": float(np.sqrt(np.mean(e1[sel] ** 2))),
                      "p99_before": float(np.quantile(np.abs(e0[sel]), 0.99)),
                      "p99_after": float(np.quantile(np.abs(e1[sel]), 0.99)), "moved_median": float(np.median(moved[sel]))}
    veg = classes == 5
    rows["canopy top (2 m cells)"] = top_change(noisy[veg], out[veg], 2.0) if veg.any() else None
    return rows


def part_block(args) -> dict:
    from adafit.baselines import cgal_available
    from adafit.geometry.denoise import cgal_jet_smooth
    from pipelines.denoise import run

    out = []
    for noise in args.noise:
        for seed in args.seeds:
            pts, cls, blk = block_points(args.points, seed, noise)
            runs = {}
            for method in ("lu:adafit-lite",):
                t0 = time.perf_counter()
                res = run(pts, methods=[method], classes=cls, airborne=True, cache=False, clean={"max_points": 0})
                moved = np.full(pts.shape, np.nan)
                moved[res.index] = res.points
                kept = np.zeros(len(pts), bool)
                kept[res.index] = True
                runs[method + (" (default)" if method == "lu:adafit-lite" else "")] = {
                    "seconds": round(time.perf_counter() - t0, 1), "dropped_by_cleaning": int((~kept).sum()),
                    **truth_table(blk, pts[kept], moved[kept], cls[kept]),
                    "max_move_per_noise": max(c.get("moved_per_noise_max", 0.0)
                                              for c in res.report.results[method]["classes"].values())}
                print(f"block seed {seed} noise {noise} {method}: {runs[list(runs)[-1]]['surfaces (1, 2, 6)']}", flush=True)
            if cgal_available():
                local = pts - np.asarray(blk.origin)
                for k in (16, 32):
                    t0 = time.perf_counter()
                    sm = cgal_jet_smooth(local, k=k) + np.asarray(blk.origin)
                    runs[f"CGAL jet_smooth_point_set k={k}"] = {"seconds": round(time.perf_counter() - t0, 1),
                                                              **truth_table(blk, pts, sm, cls)}
            out.append({"seed": seed, "noise": noise, "points": len(pts), "runs": runs})
            save(f"block_{args.points}", {"machine": machine(), "command": command(), "blocks": out})
    return {"machine": machine(), "command": command(), "blocks": out}


def part_tiled(args) -> dict:
    from adafit.data.synthetic_survey import SurveyBlock, side_for, write_block
    from pipelines.survey.denoise import run_tiled_denoise
    from pipelines.tiled import TileConfig

    out = []
    for noise in args.noise[:1]:
        seed = args.seeds[0]
        path = OUT / f"block_{args.tiled_points}_{seed}_{noise}.laz"
        path.parent.mkdir(parents=True, exist_ok=True)
        blk = write_block(path, args.tiled_points, seed, noise=noise) if not path.is_file() else \
            SurveyBlock.make(side_for(args.tiled_points), seed)
        t0 = time.perf_counter()
        res = run_tiled_denoise(path, None, config=TileConfig(), workers=2, store_root=OUT / "store")
        secs = round(time.perf_counter() - t0, 1)
        from adafit.data.survey import read_las

        cloud = read_las(path)
        cls = np.asarray(cloud.dims["classification"])[res.rows]
        row = {"seed": seed, "noise": noise, "points": len(cloud.points), "seconds": secs,
               "tiles": res.report["tiles"], "noise_levels": res.report["noise_levels"],
               **truth_table(blk, cloud.points[res.rows], res.points, cls)}
        print(f"tiled {row}", flush=True)
        out.append(row)
    return {"machine": machine(), "command": command(), "tiled": out}


def part_files(args) -> dict:
    from adafit.data.root import data_root
    from adafit.data.survey import VEGETATION_CLASSES
    from pipelines.denoise import run

    out = []
    for name in args.files:
        path = data_root() / "lidar" / name
        t0 = time.perf_counter()
        res = run(path, cache=False)
        secs = round(time.perf_counter() - t0, 1)
        r = res.report.results[res.report.methods[0]]
        before = res.noisy
        cell = 5.0 if "autzen" in name else 2.0
        row = {"file": name, "points": len(before), "seconds": secs, "direction": res.report.direction,
               "classes": r["classes"], "top_change_all": top_change(before, res.points, cell), "cell": cell}
        cls = None if res.source.survey is None else res.source.survey.dims.get("classification")
        if cls is not None:
            c = np.asarray(cls)[res.index]
            veg = np.isin(c, VEGETATION_CLASSES)
            unc = np.isin(c, (0, 1))
            if veg.any():
                row["top_change_vegetation"] = top_change(before[veg], res.points[veg], cell)
            if unc.any():
                row["top_change_unclassified"] = top_change(before[unc], res.points[unc], cell)
        print(f"{name}: {row}", flush=True)
        out.append(row)
    return {"machine": machine(), "command": command(), "files": out}


def part_reconstruct(args) -> dict:
    from pipelines.reconstruct import run

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from survey_scale import truth_figures

    from adafit.data.synthetic_survey import write_block

    path = OUT / f"block_{args.reconstruct_points}_{args.seeds[0]}_{args.noise[0]}.laz"
    path.parent.mkdir(parents=True, exist_ok=True)
    blk = write_block(path, args.reconstruct_points, args.seeds[0], noise=args.noise[0])
    rows = {}
    for mode in ("never", "always"):
        t0 = time.perf_counter()
        res = run(path, cache=False, denoise={"mode": mode}, clean={"max_points": 0})
        rows[mode] = {"seconds": round(time.perf_counter() - t0, 1),
                      **truth_figures(blk, res.mesh.vertices, res.mesh.faces)}
        print(f"reconstruct denoise {mode}: {rows[mode]}", flush=True)
    return {"machine": machine(), "command": command(), "points": int(res.report.input_rows), "seed": args.seeds[0],
            "noise": args.noise[0], "runs": rows}


def command() -> str:
    return "python benchmarks/denoise_survey.py " + " ".join(sys.argv[1:])


def save(part: str, data: dict) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{part}.json").write_text(json.dumps(data, indent=1))


def fmt_truth(rows: dict) -> list[str]:
    return [f"| {name} | {r['points']:,} | {r['rmse_before']:.4f} → {r['rmse_after']:.4f} "
            f"({r['rmse_after'] / r['rmse_before']:.2f}×) | {r['p99_before']:.3f} → {r['p99_after']:.3f} | "
            f"{r['moved_median']:.3f} |" for name, r in rows.items() if isinstance(r, dict) and "rmse_before" in r] + \
        ([f"\n({rows['left out: across a wall after quantisation']} points left out: their stored 1 mm coordinates lie "
          "across a wall or a car's side from where they were sampled, an error of metres before denoising.)"]
         if rows.get("left out: across a wall after quantisation") else [])


def report() -> None:
    parts = {p: json.loads((OUT / f"{p}.json").read_text()) for p in ("tiled", "files", "reconstruct")
             if (OUT / f"{p}.json").is_file()}
    blocks = [json.loads(p.read_text()) for p in sorted(OUT.glob("block_*.json"), key=lambda p: -int(p.stem[6:]))]
    md = ["# Survey denoising against the truth", "",
          "The denoise job's defaults (`pipelines.denoise`): each class against its own points, vegetation and wires "
          "held, a point moved only where a plane explains its 20 nearest of its class to within 2× the class's noise "
          "level (the 10th percentile of those plane residuals), vertically on airborne data, never more than 3× its "
          "neighbourhood's noise estimate. Produced by `benchmarks/denoise_survey.py` (commands below); machine in "
          "each section.", ""]
    for b in blocks:
        md += [f"## The synthetic block, one grid, {b['blocks'][0]['points']:,} points", "", f"Command: `{b['command']}`  ",
               f"Machine: {b['machine']}", "",
               "Error: `z − height(x, y)` at each point's own position (m). Per class: RMSE before → after (ratio), "
               "p99 of |error| before → after, median move. All methods on the same noisy points.", ""]
        for blk in b["blocks"]:
            md += [f"### seed {blk['seed']}, {blk['noise'] * 100:g} cm noise, {blk['points']:,} points", ""]
            for method, r in blk["runs"].items():
                extra = ""
                if r.get("canopy top (2 m cells)"):
                    t = r["canopy top (2 m cells)"]
                    extra = f"; canopy top change median {t['median'] * 100:+.1f} cm, p10 {t['p10'] * 100:+.1f} cm"
                if "max_move_per_noise" in r:
                    extra += f"; largest move {r['max_move_per_noise']:.2f} noise estimates"
                md += [f"**{method}** ({r['seconds']} s{extra})", "", "| class | points | RMSE | p99 | median move |",
                       "|---|---|---|---|---|", *fmt_truth(r), ""]
    if "tiled" in parts:
        t = parts["tiled"]
        md += ["## The synthetic block in tiles", "", f"Command: `{t['command']}`  ", f"Machine: {t['machine']}", ""]
        for r in t["tiled"]:
            md += [f"seed {r['seed']}, {r['noise'] * 100:g} cm noise, {r['points']:,} points, {r['tiles']} tiles, "
                   f"{r['seconds']} s (2 workers); noise levels by group {r['noise_levels']}", "",
                   "| class | points | RMSE | p99 | median move |", "|---|---|---|---|---|", *fmt_truth(r), ""]
    if "files" in parts:
        f = parts["files"]
        md += ["## The shared lidar files", "", f"Command: `{f['command']}`  ", f"Machine: {f['machine']}", "",
               "Moves in the file's units. Cell tops: the change of the highest point of each cell (after − before).", ""]
        for r in f["files"]:
            md += [f"### {r['file']} ({r['points']:,} points, moves {r['direction']}, {r['seconds']} s)", "",
                   "| class | points | moved median | p99 | max | largest move / noise estimate | held |",
                   "|---|---|---|---|---|---|---|"]
            for label, c in r["classes"].items():
                held = ", ".join(f"{v:,} {k}" for k, v in c.get("held", {}).items()) or "none"
                md.append(f"| {label} | {c['points']:,} | {c['moved_median']:.4g} | {c['moved_p99']:.4g} | "
                          f"{c['moved_max']:.4g} | {c.get('moved_per_noise_max', 0):.2f} | {held} |")
            for key in ("top_change_all", "top_change_unclassified", "top_change_vegetation"):
                if key in r:
                    t = r[key]
                    md.append(f"\n{key.replace('top_change_', 'Cell tops, ')} ({t['cells']:,} cells of {r['cell']:g} units): "
                              f"median {t['median']:+.4f}, p10 {t['p10']:+.4f}, lowest {t['min']:+.4f}.")
            md.append("")
    if "reconstruct" in parts:
        r = parts["reconstruct"]
        md += ["## Reconstruction with denoising forced on", "", f"Command: `{r['command']}`  ", f"Machine: {r['machine']}",
               "", f"`pipelines.reconstruct.run` on a block of {r['points']:,} points (seed {r['seed']}, "
               f"{r['noise'] * 100:g} cm), truth → mesh over the visible top surface (m):", "",
               "| denoise.mode | RMSE | p90 | p99 | seconds |", "|---|---|---|---|---|",
               *[f"| {m} | {v['rmse']:.4f} | {v['p90']:.4f} | {v['p99']:.4f} | {v['seconds']} |" for m, v in r["runs"].items()], ""]
    RESULTS.write_text("\n".join(md))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=("block", "tiled", "files", "reconstruct"))
    ap.add_argument("--report", action="store_true", help="write results/denoise_survey.md from the parts' JSON")
    ap.add_argument("--seeds", type=int, nargs="+", default=[5, 11, 17])
    ap.add_argument("--noise", type=float, nargs="+", default=[0.03, 0.10])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--tiled-points", type=int, default=10_000_000)
    ap.add_argument("--reconstruct-points", type=int, default=400_000)
    ap.add_argument("--files", nargs="+", default=["autzen_trim.laz", "sample_c.las", "pump.e57"])
    args = ap.parse_args()
    if args.part:
        data = {"block": part_block, "tiled": part_tiled, "files": part_files, "reconstruct": part_reconstruct}[args.part](args)
        save(f"block_{args.points}" if args.part == "block" else args.part, data)
    if args.report or not args.part:
        report()
    return 0


if __name__ == "__main__":
    sys.exit(main())
