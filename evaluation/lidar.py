"""The shared survey files, as they are, through both jobs with default settings: ``python -m evaluation.lidar``.

For each file under ``<data root>/lidar`` (LAS/LAZ airborne tiles, an E57 terrestrial scan):

- ``pipelines.reconstruct.run`` with default settings, its run folder written to ``outputs/lidar/<file>/``
  (``mesh.ply``, ``mesh.prj`` where the file has a CRS): points, classes kept and dropped, the orientation ``auto``
  chose, invented area (mesh farther than 5 spacings from every point; target <= 1%), data coverage (points within
  3 spacings of the mesh; target >= 95%), seconds; for an E57 scan the share of normals facing their scanner
  (target >= 99%).
- On the LAS/LAZ tiles, the same chain with ``orient.method`` ``up``, ``exterior`` and ``mst`` on the same normals
  (the stage cache serves them): invented area, coverage, and the share of ground-class (2) normals with n_z > 0.
- ``pipelines.denoise.run`` with default settings, its run folder written: the denoised survey file read back,
  its point format, CRS and dimensions against the input's, and per point every input dimension (classification,
  intensity, GPS time ...) against the input row the result's ``index`` names.

Writes ``results/lidar.{md,json}`` and the index page ``results/lidar.html`` (each file's row linking to its two
runs' 3D pages, :mod:`evaluation.index_page`).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.data.root import PROJECT_ROOT, data_root
from adafit.data.survey import SURVEY_SUFFIXES, read_survey, survey_suffix

TARGET_INVENTED = 0.01
TARGET_COVERAGE = 0.95
TARGET_FACING = 0.99
COMPARED = ("up", "exterior", "mst")


def ground_up_share(result) -> float | None:
    """Share of the ground-class (2) points whose normal has n_z > 0 (None without ground points)."""
    cls = result.source.survey.dims.get("classification") if result.source.survey is not None else None
    if cls is None:
        return None
    ground = cls[result.index] == 2
    return float((result.normals[ground, 2] > 0).mean()) if ground.any() else None


def facing_share(result) -> float | None:
    """Share of the normals facing their point's scanner (E57 scan poses), None without them."""
    sv = result.source.survey
    if sv is None or sv.viewpoint is None:
        return None
    sight = sv.viewpoint[result.index] - result.points
    return float(((sight * result.normals).sum(1) > 0).mean())


def check_denoised(path: Path, src_cloud, index: np.ndarray) -> dict:
    """The written survey file against its input: point format, CRS, dimensions, and per point every input dimension
    equal to the input row ``index`` names (an E57's float intensity becomes LAS's uint16, so it is checked by
    rank order instead)."""
    back = read_survey(path)
    h = back.header
    dims_in = set(src_cloud.dims)
    kept = sorted(dims_in & set(back.dims))
    equal = {}
    for d in kept:
        a, b = back.dims[d], src_cloud.dims[d][index]
        if src_cloud.header is None and d == "intensity":  # E57 float -> uint16: order kept
            equal[d] = bool(np.all(np.diff(b[np.argsort(a, kind="stable")]) >= -1e-3 * max(1.0, float(np.ptp(b)))))
        else:
            equal[d] = bool(np.array_equal(a, b))
    same_format = src_cloud.header is None or (
        h.point_format.id == src_cloud.header.point_format.id and str(h.version) == str(src_cloud.header.version)
        and np.array_equal(h.scales, src_cloud.header.scales) and np.array_equal(h.offsets, src_cloud.header.offsets))
    return {"file": path.name, "points": len(back), "point_format": int(h.point_format.id), "version": str(h.version),
            "same_format_scale_offset": bool(same_format), "crs_kept": back.crs_wkt == src_cloud.crs_wkt,
            "crs": None if back.crs_wkt is None else back.crs_wkt.split('"')[1] if '"' in back.crs_wkt else back.crs_wkt[:60],
            "dimensions_missing": sorted(dims_in - set(back.dims)),
            "normals": all(n in back.dims for n in ("NormalX", "NormalY", "NormalZ")),
            "per_point_equal": equal, "all_equal": all(equal.values())}


def evaluate_file(path: Path, out_dir: Path, cache_dir: Path) -> dict:
    from pipelines import denoise, reconstruct
    from pipelines.cache import StageCache

    row: dict = {"file": path.name}
    t0 = time.perf_counter()
    try:
        res = reconstruct.run(path, cache=StageCache(cache_dir))
    except ValueError as exc:
        return {**row, "exit_status": 2, "error": str(exc)}
    row["seconds"] = round(time.perf_counter() - t0, 1)
    reconstruct.write_outputs(res, out_dir / path.name, inputs=(path,))
    rep = res.report
    row.update({"exit_status": 0, "input_rows": rep.input_rows, "points": rep.points, "cleaning": rep.cleaning["removed"],
                "classes": rep.classes, "survey": {k: v for k, v in rep.survey.items() if k != "crs"},
                "crs": None if rep.survey["crs"] is None else rep.survey["crs"]["name"],
                "prj_written": (out_dir / path.name / "mesh.prj").is_file(),
                "orientation": rep.orientation["method"], "viewpoint_from": rep.orientation["viewpoint_from"],
                "invented_area": rep.invented_area, "data_coverage": rep.data_coverage,
                "normals": rep.config["normals"]["method"], "denoised": rep.denoised,
                "ground_up": ground_up_share(res), "facing": facing_share(res), "stage_seconds": rep.stage_seconds})
    if res.source.survey.format != "e57":
        row["compare"] = {}
        for m in COMPARED:
            r = res if m == rep.orientation["method"] else reconstruct.run(path, cache=StageCache(cache_dir),
                                                                            orient={"method": m})
            row["compare"][m] = {"invented_area": r.report.invented_area, "data_coverage": r.report.data_coverage,
                                 "ground_up": ground_up_share(r), "orient_seconds": r.report.stage_seconds.get("orient")}
    t1 = time.perf_counter()
    dn = denoise.run(path, cache=StageCache(cache_dir))
    row["denoise_seconds"] = round(time.perf_counter() - t1, 1)
    run_dir = denoise.write_outputs(dn, out_dir / f"{path.name}-denoised", inputs=(path,))
    written = next(p for p in run_dir.iterdir() if p.name.startswith("denoised.") and survey_suffix(p) is not None)
    m = dn.report.methods[0]
    row["denoise"] = {**check_denoised(written, res.source.survey, dn.index), "orientation": dn.report.orientation,
                      "moved_mean_spacings": dn.report.results[m]["moved_mean"],
                      "thickness": [dn.report.results[m]["thickness_before"], dn.report.results[m]["thickness_after"]]}
    return row


def pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.2f}%"


def write_report(rows: list[dict], path: Path, seconds: float, command: str) -> None:
    from evaluation.normals import machine_line
    from evaluation.reconstruction import markdown_table

    def classes(c):
        if c is None:
            return "none (no classes)"
        kept = ", ".join(f"{k}" for k in c["kept"])
        dropped = ", ".join(f"{k}: {n}" for k, n in c["dropped"].items()) or "none"
        return f"kept {kept}; dropped {dropped}"

    def mark(ok):
        return "" if ok else " (missed)"

    table = []
    for r in rows:
        if r["exit_status"] != 0:
            table.append([r["file"], f"exit {r['exit_status']}: {r['error']}"] + [""] * 7)
            continue
        table.append([r["file"], f"{r['input_rows']:,} / {r['points']:,}", classes(r["classes"]),
                      r["orientation"] + (f" ({r['viewpoint_from']})" if r["viewpoint_from"] else ""),
                      pct(r["invented_area"]) + mark(r["invented_area"] <= TARGET_INVENTED),
                      pct(r["data_coverage"]) + mark(r["data_coverage"] >= TARGET_COVERAGE),
                      "n/a" if r["facing"] is None else pct(r["facing"]) + mark(r["facing"] >= TARGET_FACING),
                      pct(r["ground_up"]), f"{r['seconds']:.0f}"])
    md = ["# Survey files (LAS/LAZ/E57), as they are, with default settings", "",
          f"Command: `{command}` ({seconds / 60:.1f} min). Machine: {machine_line()}.", "",
          "Each file of `<data root>/lidar` through `pipelines.reconstruct.run` and `pipelines.denoise.run` with "
          "default settings (runs in `outputs/lidar/`). Classes: LAS classes 7 and 18 (noise) are dropped by default. "
          "Invented area: share of the mesh area farther than 5 spacings from every point (target <= 1%); data "
          "coverage: share of the cleaned points within 3 spacings of the mesh (target >= 95%); facing: share of "
          "normals facing their scanner (E57 scan pose; target >= 99%); ground up: share of ground-class (2) normals "
          "with n_z > 0. Seconds: the reconstruction alone, from scratch.", "",
          *markdown_table(["file", "rows / points", "classes", "orientation (auto)", "invented area", "data coverage",
                           "facing the scanner", "ground up", "s"], table), ""]
    cmp_rows = [[r["file"], m, pct(c["invented_area"]), pct(c["data_coverage"]), pct(c["ground_up"]),
                 f"{c['orient_seconds']:.1f}" if c["orient_seconds"] is not None else ""]
                for r in rows if r.get("compare") for m, c in r["compare"].items()]
    if cmp_rows:
        md += ["Orientation of the airborne tiles, the same normals (the default chain otherwise):", "",
               *markdown_table(["file", "orient.method", "invented area", "data coverage", "ground up", "orient s"],
                               cmp_rows), ""]
    dn_rows = []
    for r in rows:
        d = r.get("denoise")
        if not d:
            continue
        bad = [k for k, ok in d["per_point_equal"].items() if not ok]
        dn_rows.append([r["file"], d["file"], f"{d['points']:,}", f"{d['point_format']} (LAS {d['version']})",
                        "yes" if d["same_format_scale_offset"] else "no", d["crs"] or "none",
                        "yes" if d["crs_kept"] else "no",
                        f"{len(d['per_point_equal'])} of {len(d['per_point_equal']) + len(d['dimensions_missing'])}"
                        + ("" if not d["dimensions_missing"] else f" (missing {', '.join(d['dimensions_missing'])})"),
                        "yes" if d["all_equal"] else f"no: {', '.join(bad)}", "yes" if d["normals"] else "no",
                        d["orientation"], f"{r['denoise_seconds']:.0f}"])
    if dn_rows:
        md += ["Denoised survey files (`pipelines.denoise`, read back): every input dimension of each kept row, checked "
               "per point against the input row the result's `index` names (classification, intensity, GPS time, "
               "returns, RGB, ...; an E57's float intensity becomes LAS uint16 and is checked by its order).", "",
               *markdown_table(["input", "written", "points", "point format", "format/scale/offset as input", "CRS",
                                "CRS kept", "dimensions kept", "per point equal", "NormalX/Y/Z", "orientation", "s"],
                               dn_rows), ""]
    ok = [r for r in rows if r["exit_status"] == 0]
    met = (len(ok) == len(rows) and all(r["invented_area"] <= TARGET_INVENTED and r["data_coverage"] >= TARGET_COVERAGE
                                        and (r["facing"] is None or r["facing"] >= TARGET_FACING) for r in ok))
    md += [f"Every file exits 0 and meets the invented-area, coverage and facing targets: **{'yes' if met else 'no'}**.",
           ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".md").write_text("\n".join(md))
    path.with_suffix(".json").write_text(json.dumps(rows, indent=1))


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.lidar", description=__doc__.splitlines()[0])
    ap.add_argument("--files", nargs="+", type=Path, default=None, help="default: every survey file under <data root>/lidar")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "results" / "lidar.md")
    ap.add_argument("--runs", type=Path, default=PROJECT_ROOT / "outputs" / "lidar", help="where the run folders go")
    args = ap.parse_args(argv)
    files = args.files or sorted(p for p in (data_root() / "lidar").iterdir() if survey_suffix(p) in SURVEY_SUFFIXES)
    if not files:
        raise ValueError(f"--files: expected survey files, found none under {data_root() / 'lidar'}")
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory(prefix="lidar-cache-") as cache_dir:  # from scratch, shared within the run
        for p in files:
            print(f"{p.name} ...", file=sys.stderr, flush=True)
            rows.append(evaluate_file(p, args.runs, Path(cache_dir)))
            r = rows[-1]
            print(f"  exit {r['exit_status']}" + ("" if r["exit_status"] else
                  f", {r['orientation']}, invented {pct(r['invented_area'])}, coverage {pct(r['data_coverage'])}, "
                  f"{r['seconds']:.0f} s"), file=sys.stderr, flush=True)
    given = sys.argv[1:] if argv is None else argv
    command = " ".join(["python -m evaluation.lidar", *given])
    write_report(rows, args.out, time.perf_counter() - t0, command)
    from evaluation.index_page import lidar_index

    lidar_index(rows, args.out.with_suffix(".html"), args.runs, source=args.out.with_suffix(".md"))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
