"""The real scans of the data root, as they are, through ``pipelines.reconstruct`` with default settings:
``python -m evaluation.real_scans``.

For each scan under ``<data root>/real`` the default chain runs through the command-line entry point
(exit status, outputs in the scan's coordinates), and, on the same cleaned cloud, the recipe a careful
Open3D user would try: Open3D's PCA normals (k = 30) oriented toward the sensor where it is known
(else by Open3D's tangent-plane propagation), screened Poisson depth 9, and the 5% lowest-density
vertices dropped. Both are scored without ground truth: the invented area (mesh farther than 5
spacings from every point) and the data coverage (points within 3 spacings of the mesh).
Writes ``results/real_scans.{md,json}``, the index page ``results/real_scans.html`` (each scan's row linking to its
run's 3D page, :mod:`evaluation.index_page`) and, for the stereo mug scan, ``results/real_scans.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT, data_root
from adafit.geometry.poisson import poisson_reconstruct
from adafit.geometry.support import mesh_support
from evaluation.normals import machine_line
from evaluation.reconstruction import markdown_table
from pipelines import reconstruct
from pipelines.cache import StageCache
from pipelines.config import PipelineConfig
from pipelines.source import resolve_shape
from pipelines.stages import local_origin, stage_clean

SCAN_SUFFIXES = (".pcd", ".ply", ".xyz", ".pts")


def open3d_recipe(points: np.ndarray, viewpoint: np.ndarray | None, *, k: int = 30, depth: int = 9,
                  trim: float = 0.05):
    """Open3D's usual recipe on a clean (n, 3) cloud: PCA normals, turned toward the sensor (``viewpoint``
    (3,), or (n, 3) one per point) or, without one, oriented by tangent-plane propagation; screened Poisson,
    the ``trim`` lowest-density share of vertices dropped. Returns (oriented normals, mesh)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    if viewpoint is None:
        pcd.orient_normals_consistent_tangent_plane(10)
    n = np.asarray(pcd.normals)
    if viewpoint is not None:  # Open3D's own takes one camera; the same flip, per point
        n = n * np.where((n * (np.asarray(viewpoint, dtype=np.float64) - points)).sum(1) < 0, -1.0, 1.0)[:, None]
    return n, poisson_reconstruct(points, n, depth=depth, trim_quantile=trim)


def evaluate_scan(path: Path, out_dir: Path, *, config: PipelineConfig | None = None, quiet: bool = True) -> dict:
    """The chain of ``config`` (default: the defaults; :func:`pipelines.reconstruct.run`, its run folder written) and
    the Open3D recipe on one scan."""
    t0 = time.perf_counter()
    try:
        result = reconstruct.run(path, config=config)
    except ValueError as exc:
        return {"scan": path.name, "exit_status": 2, "error": str(exc), "seconds": round(time.perf_counter() - t0, 1)}
    reconstruct.write_outputs(result, out_dir / path.stem, inputs=(path,))
    rep = result.report
    row: dict = {"scan": path.name, "exit_status": 0, "seconds": round(time.perf_counter() - t0, 1)}
    row.update({"input_rows": rep.input_rows, "points": rep.points, "cleaning": rep.cleaning, "orientation": rep.orientation,
                "support": {"invented_area": rep.invented_area, "data_coverage": rep.data_coverage, "spacing": rep.spacing,
                            "support_trimmed_area": rep.support_trimmed_area},
                "stage_seconds": rep.stage_seconds, "frame_origin": rep.frame_origin})
    src = resolve_shape(str(path))
    finite = src.points[np.isfinite(src.points).all(axis=1)]

    mesh = result.mesh
    lo, hi = finite.min(0), finite.max(0)
    margin = 0.05 * float(np.linalg.norm(hi - lo))
    row["mesh_in_scan_box"] = bool((mesh.vertices >= lo - margin).all() and (mesh.vertices <= hi + margin).all())
    # the Open3D recipe on the same cleaned cloud (local frame, as the pipeline computes)
    origin = local_origin(src.points)
    clean = stage_clean(StageCache(), src.points - origin, PipelineConfig().clean)
    vp = None if src.viewpoint is None else src.viewpoint - origin
    t1 = time.perf_counter()
    _, m = open3d_recipe(clean.points, vp)
    sup = mesh_support(m.vertices, m.faces, clean.points, spacing=clean.spacing)
    row["open3d"] = {"invented_area": sup.invented_area, "data_coverage": sup.data_coverage,
                     "seconds": round(time.perf_counter() - t1, 1)}
    return row


def plot_scan_and_mesh(scan: Path, run: Path, path: Path) -> None:
    """The scan's points in their colours beside the reconstructed mesh in its vertex colours, seen from
    the sensor (organised clouds are in the camera's frame: x right, y down, z forward)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    from adafit.data.io import read_scan, save_figure

    pts = read_scan(run / "points_with_normals.ply")
    mesh = read_scan(run / "mesh.ply")
    import trimesh

    m = trimesh.load(run / "mesh.ply", process=False)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), dpi=100)
    sel = np.random.default_rng(0).choice(len(pts.points), min(120_000, len(pts.points)), replace=False)
    col = pts.colors[sel] / 255.0 if pts.colors is not None else "k"
    axes[0].scatter(pts.points[sel, 0], -pts.points[sel, 1], c=col, s=0.2, linewidths=0)
    axes[0].set_title(f"{scan.name}: {len(pts.points):,} cleaned points", fontsize=9)
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    shade = 0.45 + 0.55 * np.abs(nrm[:, 2])
    fc = (mesh.colors[f].mean(1) / 255.0 if mesh.colors is not None else np.full((len(f), 3), 0.8)) * shade[:, None]
    order = np.argsort(-tri[:, :, 2].mean(1))  # far to near, seen from the sensor at the origin
    poly = tri[order][:, :, :2] * [1, -1]
    axes[1].add_collection(PolyCollection(poly, facecolors=np.clip(fc[order], 0, 1), edgecolors="none"))
    axes[1].set_title(f"reconstructed mesh: {len(f):,} faces, in the scan's colours", fontsize=9)
    for ax in axes:
        ax.set_xlim(pts.points[:, 0].min(), pts.points[:, 0].max())
        ax.set_ylim(-pts.points[:, 1].max(), -pts.points[:, 1].min())
        ax.set_aspect("equal")
        ax.axis("off")
    fig.tight_layout()
    save_figure(fig, path)


def write_report(rows: list[dict], path: Path, seconds: float, *, settings: list[str] = ()) -> None:
    """``path`` (.md) and its .json from :func:`evaluate_scan`'s rows; ``settings``: the ``--set`` overrides used."""
    ok = [r for r in rows if r["exit_status"] == 0]
    table = []
    for r in rows:
        if r["exit_status"] != 0:
            table.append([r["scan"], f"exit {r['exit_status']}"] + [""] * 7)
            continue
        c = r["cleaning"]["removed"]
        o = r["orientation"]
        table.append([r["scan"], str(r["input_rows"]), f"{c['non_finite']} / {c['duplicates']} / {c['near_duplicates']} / "
                      f"{c['outliers']} / {c['thinned']}", str(r["points"]),
                      o["method"] + (f" ({o['viewpoint_from']})" if o["viewpoint_from"] else ""),
                      f"{100 * r['support']['invented_area']:.2f}%", f"{100 * r['support']['data_coverage']:.2f}%",
                      f"{100 * r['open3d']['invented_area']:.2f}% / {100 * r['open3d']['data_coverage']:.2f}%",
                      f"{r['seconds']:.0f}"])
    md = [f"# Real scans, as they are, with {'the settings ' + ' '.join(settings) if settings else 'default settings'}", "",
          f"Command: `python -m evaluation.real_scans{''.join(' --set ' + s for s in settings[:1])}"
          f"{''.join(' ' + s for s in settings[1:])}` ({seconds / 60:.1f} min). Machine: {machine_line()}.", "",
          "Each scan of `<data root>/real` through `pipelines.reconstruct.run` with default settings (mesh "
          "and report in `outputs/real_scans/<scan>/`, in the scan's coordinates), then Open3D's usual recipe on the same "
          "cleaned cloud (PCA k = 30, toward the sensor where known, else tangent-plane propagation; Poisson depth 9; "
          "5% lowest-density vertices dropped). Invented area: share of the mesh area farther than 5 spacings from every "
          "point; data coverage: share of the (cleaned) points within 3 spacings of the mesh; spacing: median "
          "8th-neighbour distance. Targets: invented area <= 1%, coverage >= 95%.", "",
          *markdown_table(["scan", "rows", "removed: NaN / duplicates / near dup. / outliers / thinned", "points",
                           "orientation", "invented area", "data coverage", "Open3D recipe: invented / coverage", "s"],
                          table), ""]
    if ok:
        md += ["Seconds per stage (default chain):", ""]
        stages = list(ok[0]["stage_seconds"])
        md += markdown_table(["scan", *stages], [[r["scan"], *[f"{r['stage_seconds'].get(s, 0):.1f}" for s in stages]]
                                                 for r in ok])
        met = all(r["support"]["invented_area"] <= 0.01 and r["support"]["data_coverage"] >= 0.95 and r["mesh_in_scan_box"]
                  for r in ok) and len(ok) == len(rows)
        md += ["", f"All scans exit 0 with the mesh inside the scan's bounding box (5% margin), invented area <= 1% and "
               f"coverage >= 95%: **{'yes' if met else 'no'}**.", ""]
    with atomic_path(path.with_suffix(".md")) as tmp:
        tmp.write_text("\n".join(md))
    with atomic_path(path.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps(rows, indent=1))


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.real_scans", description=__doc__.splitlines()[0])
    ap.add_argument("--scans", nargs="+", type=Path, default=None, help="default: every scan under <data root>/real")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "results" / "real_scans.md")
    ap.add_argument("--meshes", type=Path, default=PROJECT_ROOT / "outputs" / "real_scans", help="where the runs go")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="overrides of the default settings, e.g. normals.gate=3")
    args = ap.parse_args(argv)
    config = PipelineConfig().override(args.set)
    scans = args.scans or sorted(p for p in (data_root() / "real").iterdir() if p.suffix.lower() in SCAN_SUFFIXES)
    if not scans:
        raise ValueError(f"--scans: expected scan files, found none under {data_root() / 'real'}")
    t0 = time.perf_counter()
    rows = []
    for p in scans:
        print(f"{p.name} ...", file=sys.stderr, flush=True)
        rows.append(evaluate_scan(p, args.meshes, config=config))
        r = rows[-1]
        print(f"  exit {r['exit_status']}" + ("" if r["exit_status"] else
              f", invented {100 * r['support']['invented_area']:.2f}%, coverage {100 * r['support']['data_coverage']:.2f}%, "
              f"{r['seconds']:.0f} s"), file=sys.stderr, flush=True)
    write_report(rows, args.out, time.perf_counter() - t0, settings=args.set)
    from evaluation.index_page import real_scans_index

    real_scans_index(rows, args.out.with_suffix(".html"), args.meshes, source=args.out.with_suffix(".md"))
    shown = next((p for p, r in zip(scans, rows) if r["exit_status"] == 0 and "mug" in p.name), None)
    if shown is not None:
        plot_scan_and_mesh(shown, args.meshes / shown.stem, args.out.with_suffix(".png"))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
