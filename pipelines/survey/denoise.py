"""Survey-scale denoising in tiles over Dask: ``python -m pipelines.tiled --denoise --shape block.laz --out out/block``.

The tiled job's plan, store and Dask tasks (:mod:`pipelines.survey`) with the denoise chain
(:func:`pipelines.denoise.run`: clean, normals, the normal-guided update, oriented normals) in every tile, whose
halo is wide enough for a core point to move exactly as it would untiled
(:func:`adafit.geometry.tiling.denoise_halo_width`: the normals' patch, every iteration of the update, and the
output normals). Each tile keeps its core points' new positions and normals in the store (keyed by the tile
settings: a rerun recomputes only missing tiles); the client then streams the input once more and writes the
denoised LAS/LAZ of every kept point (:func:`adafit.data.survey.rewrite_las`: every dimension of its row as
stored, the normals as ``NormalX/Y/Z``), in the input's point format, scale, offset and CRS. No process holds the
cloud: the positions and normals wait on disk (memory maps in the store) between the tiles and the write.
"""

from __future__ import annotations

import functools
import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adafit.geometry.tiling import TileGrid, denoise_halo_width, tile_label, tile_of
from pipelines.cache import fingerprint
from pipelines.config import TileConfig, tile_cache_settings, tile_normals
from pipelines.survey.cluster import job_client, run_tile_tasks, serial_share
from pipelines.survey.plan import MIN_TILE_POINTS
from pipelines.survey.report import split_lines
from pipelines.survey.store import prepare, tile_arrays

#: Version of a tile's stored denoise result (bump when the per-tile chain changes).
DENOISE_RESULT_VERSION = "denoise-result-v2"
#: Bins of the displacement histogram (in spacings, up to :data:`MOVED_MAX_SPACINGS`) the report's quantiles come from.
MOVED_BINS = 2000
MOVED_MAX_SPACINGS = 20.0
#: Core points per tile kept for the report page's sample.
PAGE_SAMPLE = 2000


def denoise_tile_settings(cfg: TileConfig) -> dict:
    """The section overrides of :func:`pipelines.denoise.run` for one tile: thinning off, normals ``cfg.normals``,
    orientation ``up`` (the survey's airborne default; one decision for the block)."""
    s = {"clean": {"max_points": 0}, "orient": {"method": "up"}}
    s["normals"] = tile_normals(cfg)
    return s


def denoise_halo(cfg: TileConfig) -> Callable[[float], float]:
    """The halo of a denoise tile from the spacing (the pipelines' denoise settings: rounds, iterations, k)."""
    from pipelines.config import PipelineConfig

    d = PipelineConfig().denoise
    return lambda spacing: denoise_halo_width(spacing, rounds=d.rounds, iterations=d.iterations, k_update=d.k,
                                              margin=cfg.halo_margin)


def _result_path(store: Path, tile: int, cfg_dict: dict, spacing: float, levels: dict, airborne: bool) -> Path:
    key = fingerprint(DENOISE_RESULT_VERSION, tile_cache_settings(cfg_dict), float(spacing),
                      {str(g): v for g, v in levels.items()}, airborne)
    return Path(store) / "denoised" / key / f"t{tile:05d}.npz"


def process_noise_tile(store: str, tile: int, grid_dict: dict, cfg_dict: dict, spacing: float) -> dict:
    """The first pass over a tile: per denoising group, the histogram (sparse: bins, counts) of the surface test's
    noise estimates of its core points (:func:`pipelines.denoise.noise_histograms`). Any failure is raised as
    ``RuntimeError`` naming the tile."""
    from pipelines.denoise import noise_histograms

    grid = TileGrid.from_dict(grid_dict)
    cfg = TileConfig.from_dict(cfg_dict)
    try:
        pts, _, classes = tile_arrays(Path(store), tile)
        core = tile_of(pts, grid) == tile
        out = {"tile": tile, "core": int(core.sum()), "hist": {}}
        if core.sum() < MIN_TILE_POINTS:
            return out
        h = noise_histograms(pts, core, classes=classes, **denoise_tile_settings(cfg))
        out["hist"] = {str(g): [np.flatnonzero(v).tolist(), v[v > 0].tolist()] for g, v in h.items()}
        return out
    except Exception as exc:  # noqa: BLE001  (any failure of the chain: named once, with the tile)
        raise RuntimeError(f"{tile_label(grid, tile)}: {type(exc).__name__}: {exc}") from None


def survey_noise_levels(results: dict[int, dict]) -> dict[int, float]:
    """The noise level of each group from the first pass's sparse histograms of every tile."""
    from adafit.geometry.denoise import NOISE_BIN_EDGES
    from pipelines.denoise import noise_levels

    parts = []
    for r in results.values():
        part = {}
        for g, (bins, counts) in r["hist"].items():
            h = np.zeros(len(NOISE_BIN_EDGES) - 1, dtype=np.int64)
            h[np.asarray(bins, dtype=np.int64)] = counts
            part[int(g)] = h
        parts.append(part)
    return noise_levels(parts)


def process_denoise_tile(store: str, tile: int, grid_dict: dict, cfg_dict: dict, spacing: float, *,
                         levels: dict, airborne: bool) -> dict:
    """Denoise one tile (core + halo) with the survey's noise ``levels`` and keep its core points: input rows, new
    positions, normals (stored; the client gets the figures and the path). Any failure is raised as
    ``RuntimeError`` naming the tile."""
    grid = TileGrid.from_dict(grid_dict)
    cfg = TileConfig.from_dict(cfg_dict)
    try:
        path = _result_path(Path(store), tile, cfg_dict, spacing, levels, airborne)
        if path.is_file():
            try:
                with np.load(path) as z:
                    return {**json.loads(str(z["meta"])), "result": str(path), "cached": True}
            except (OSError, ValueError, KeyError):
                path.unlink(missing_ok=True)  # a torn result: recomputed
        r, arrays = _denoise_tile(Path(store), tile, grid, cfg, spacing, levels, airborne)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial.npz")
        np.savez(tmp, **arrays, meta=np.array(json.dumps(r)))
        os.replace(tmp, path)
        return {**r, "result": str(path), "cached": False}
    except Exception as exc:  # noqa: BLE001  (any failure of the chain: named once, with the tile)
        raise RuntimeError(f"{tile_label(grid, tile)}: {type(exc).__name__}: {exc}") from None


def _class_figures(codes, moved: np.ndarray, held: np.ndarray | None) -> dict:
    """Per class label of a tile's core points: count, displacement histogram (spacings), largest move, held counts."""
    from adafit.geometry.denoise import HELD_REASONS
    from pipelines.denoise import class_label

    out = {}
    for code in [None] if codes is None else [int(c) for c in np.unique(codes)]:
        rows = np.ones(len(moved), bool) if code is None else codes == code
        m = moved[rows]
        hist = np.histogram(np.minimum(m, MOVED_MAX_SPACINGS), bins=MOVED_BINS, range=(0.0, MOVED_MAX_SPACINGS))[0]
        h = held[rows] if held is not None else np.zeros(int(rows.sum()), dtype=np.int8)
        out[class_label(code)] = {"points": int(rows.sum()), "hist": [np.flatnonzero(hist).tolist(), hist[hist > 0].tolist()],
                                  "max": float(m.max()) if len(m) else 0.0,
                                  "held": {w: int((h == r).sum()) for r, w in HELD_REASONS.items() if (h == r).any()}}
    return out


def _denoise_tile(store: Path, tile: int, grid: TileGrid, cfg: TileConfig, spacing: float, levels: dict,
                  airborne: bool):
    from pipelines.denoise import run

    t0 = time.perf_counter()
    pts, rows, classes = tile_arrays(store, tile)
    core_in = tile_of(pts, grid) == tile
    empty = {"rows": np.zeros(0, dtype=np.int64), "points": np.zeros((0, 3)), "normals": np.zeros((0, 3), np.float32),
             "sample": np.zeros((0, 4))}
    out = {"tile": tile, "held": len(pts), "core_rows_in": int(core_in.sum())}
    if core_in.sum() < MIN_TILE_POINTS:
        return {**out, "skipped": True, "core_kept": 0, "hist": [0] * MOVED_BINS, "moved_sum": 0.0, "moved_max": 0.0,
                "classes": {}, "seconds": {}}, empty
    res = run(pts, cache=False, classes=classes, airborne=airborne, noise_levels=levels, **denoise_tile_settings(cfg))
    core = tile_of(pts[res.index], grid) == tile  # by where the point was scanned: its row's tile
    moved = np.linalg.norm(res.points[core] - pts[res.index[core]], axis=1) / spacing
    hist = np.histogram(np.minimum(moved, MOVED_MAX_SPACINGS), bins=MOVED_BINS, range=(0.0, MOVED_MAX_SPACINGS))[0]
    rng = np.random.default_rng(tile)
    pick = rng.choice(int(core.sum()), min(PAGE_SAMPLE, int(core.sum())), replace=False) if core.any() else []
    sample = np.column_stack([res.points[core][pick], moved[pick]]) if core.any() else np.zeros((0, 4))
    secs = {"tile_total": round(time.perf_counter() - t0, 2)}
    codes = None if classes is None else classes[res.index[core]]
    r = {**out, "skipped": False, "core_kept": int(core.sum()), "hist": hist.tolist(), "moved_sum": float(moved.sum()),
         "moved_max": float(moved.max()) if len(moved) else 0.0, "seconds": secs,
         "orientation": res.report.orientation,
         "classes": _class_figures(codes, moved, None if res.test is None else res.test.held[core])}
    return r, {"rows": rows[res.index[core]], "points": res.points[core], "normals": res.normals[core].astype(np.float32),
               "sample": sample}


@dataclass
class TiledDenoiseResult:
    """The tiled denoising's outcome: ``report`` (dict, as report.json), ``grid``, ``out`` (the run folder or None)
    and, when nothing was written, ``rows`` (m,), ``points`` (m, 3) and ``normals`` (m, 3) of every kept point in
    input row order."""

    report: dict
    grid: TileGrid
    out: Path | None
    rows: np.ndarray | None = None
    points: np.ndarray | None = None
    normals: np.ndarray | None = None


def run_tiled_denoise(source, out: str | Path | None = None, *, config: TileConfig | None = None,
                      scheduler: str | None = None, workers: int | None = None, store_root: str | Path | None = None,
                      progress: Callable[[str], None] | None = None, client=None,
                      report_page: bool = True, worker_memory="auto") -> TiledDenoiseResult:
    """Denoise a survey block in tiles (module notes). ``source``: a .las/.laz path (written back as LAS/LAZ) or, with
    ``out=None``, also an ``.npy`` path or (n, 3) array; the other arguments as :func:`pipelines.survey.job.run_tiled`."""
    from adafit.data.io import staged_dir

    cfg = config or TileConfig()
    say = progress or (lambda s: None)
    t_start = time.perf_counter()

    def line(r):
        return f"{r['core_kept']:,} core points, {r['seconds'].get('tile_total', 0.0):.1f} s"

    from pipelines.survey.read import resolve_inputs

    many = None if isinstance(source, np.ndarray) else resolve_inputs(source)
    if out is not None and many is None and not (isinstance(source, (str, Path)) and
                                                 str(source).lower().endswith((".las", ".laz"))):
        got = Path(source).name if isinstance(source, (str, Path)) else f"an array {np.shape(source)}"
        raise ValueError(f"source: a tiled denoising writes LAS/LAZ; expected a .las or .laz input, got {got}")
    if out is not None and many is not None and len({p.name for p in many}) != len(many):
        raise ValueError("source: a tiled denoising writes one file per input file under its name; expected files of "
                         "distinct names, got two of the same name")
    from pipelines.survey.plan import open_block

    source = open_block(source)  # the headers checked before any worker starts
    with job_client(scheduler, workers, client, say, worker_memory) as cl:
        block, grid, spacing, store, manifest, times = prepare(source, cfg, store_root, say, halo=denoise_halo(cfg), client=cl)
        first = run_tile_tasks(process_noise_tile, "noise", grid, cfg, spacing, store, manifest, times, say,
                           lambda r: f"{r['core']:,} core points", cl)
        times["noise"] = times.pop("tiles")
        levels = survey_noise_levels(first)
        airborne = block_is_airborne(block)
        say(f"noise levels (input units) by group: {', '.join(f'{g}: {v:.4g}' for g, v in levels.items()) or 'none'}")
        task = functools.partial(process_denoise_tile, levels=levels, airborne=airborne)
        results = run_tile_tasks(task, "tile", grid, cfg, spacing, store, manifest, times, say, line, cl)
    report = _report(block, grid, cfg, spacing, manifest, results, times)
    report["noise_levels"] = {str(g): v for g, v in levels.items()}
    report["direction"] = "vertical" if airborne else "free"
    done = [results[t] for t in sorted(results) if not results[t]["skipped"]]
    if out is None:
        parts = [dict(np.load(r["result"])) for r in done]
        rows = np.concatenate([p["rows"] for p in parts]) if parts else np.zeros(0, dtype=np.int64)
        order = np.argsort(rows, kind="stable")
        pts = np.vstack([p["points"] for p in parts])[order] if parts else np.zeros((0, 3))
        nrm = np.vstack([p["normals"] for p in parts])[order] if parts else np.zeros((0, 3))
        report["wall_seconds"] = round(time.perf_counter() - t_start, 2)
        report["split"] = serial_share(times, report["wall_seconds"])
        return TiledDenoiseResult(report, grid, None, rows[order], pts, nrm)
    out = Path(out)
    from adafit.data.survey import rewrite_las

    one = len(block.files) == 1
    names = ["denoised.las" if block.path.name.lower().endswith(".las") else "denoised.laz"] if one else \
        [f.path.name for f in block.files]
    with staged_dir(out) as tmp, tempfile.TemporaryDirectory(dir=store, prefix=".assemble-") as scratch:
        t0 = time.perf_counter()
        n = block.count
        pos = np.lib.format.open_memmap(Path(scratch) / "points.npy", mode="w+", dtype=np.float64, shape=(n, 3))
        nrm = np.lib.format.open_memmap(Path(scratch) / "normals.npy", mode="w+", dtype=np.float32, shape=(n, 3))
        kept = np.lib.format.open_memmap(Path(scratch) / "kept.npy", mode="w+", dtype=bool, shape=(n,))
        for r in done:
            with np.load(r["result"]) as z:
                rows = z["rows"]
                pos[rows], nrm[rows], kept[rows] = z["points"], z["normals"], True

        def rows_of_chunk(first, m):
            k = np.asarray(kept[first:first + m])
            return k, np.asarray(pos[first:first + m])[k], np.asarray(nrm[first:first + m])[k]

        written = 0
        for f, fname in zip(block.files, names):  # one output per input file, its rows offset in the survey's
            written += rewrite_las(tmp / fname, f.path, lambda first, m, base=f.first_row: rows_of_chunk(base + first, m),
                                   chunk_size=cfg.chunk_size)
        times["write"] = round(time.perf_counter() - t0, 2)
        name = names[0] if one else f"{len(names)} files"
        report["written"] = {"file": name, "files": names, "points": int(written)}
        if report_page:
            t1 = time.perf_counter()
            _page(tmp, report, done, name)
            times["report_page"] = round(time.perf_counter() - t1, 2)
        report["stage_seconds"] = times
        report["wall_seconds"] = round(time.perf_counter() - t_start, 2)
        report["split"] = serial_share(times, report["wall_seconds"])
        (tmp / "report.json").write_text(json.dumps(report, indent=1))
        (tmp / "report.md").write_text("\n".join(report_markdown(report)) + "\n")
    return TiledDenoiseResult(report, grid, out)


def block_is_airborne(block) -> bool:
    """Whether a tiled block's points move vertically: a LAS/LAZ whose header bounds are wider than high by
    ``orient.up_extent_ratio`` (:func:`pipelines.stages.is_airborne`'s rule, from the header: one decision for every
    tile)."""
    from pipelines.config import PipelineConfig

    if not block.files:
        return False
    ext = np.asarray(block.hi, dtype=np.float64) - np.asarray(block.lo, dtype=np.float64)
    return bool(max(ext[0], ext[1]) > PipelineConfig().orient.up_extent_ratio * ext[2])


def moved_quantile(hist: np.ndarray, n: int, q: float) -> float:
    """The ``q`` quantile (spacings; a bin's upper edge) of ``n`` moves counted in the displacement histogram."""
    if not n:
        return 0.0
    edges = np.linspace(0.0, MOVED_MAX_SPACINGS, MOVED_BINS + 1)
    return float(edges[min(int(np.searchsorted(np.cumsum(hist), q * n)) + 1, MOVED_BINS)])


def _class_report(done: list[dict], spacing: float) -> dict:
    """Per class over every tile: points, move in the input's units (median, p99 from the merged histograms, max)
    and the held counts by reason."""
    merged: dict[str, dict] = {}
    for r in done:
        for label, c in r.get("classes", {}).items():
            m = merged.setdefault(label, {"points": 0, "hist": np.zeros(MOVED_BINS, dtype=np.int64), "max": 0.0, "held": {}})
            m["points"] += c["points"]
            m["hist"][np.asarray(c["hist"][0], dtype=np.int64)] += np.asarray(c["hist"][1], dtype=np.int64)
            m["max"] = max(m["max"], c["max"])
            for why, v in c["held"].items():
                m["held"][why] = m["held"].get(why, 0) + v

    def quantile(h, n, q):
        return moved_quantile(h, n, q) * spacing

    return {label: {"points": m["points"], "moved_median": quantile(m["hist"], m["points"], 0.5),
                    "moved_p99": quantile(m["hist"], m["points"], 0.99), "moved_max": m["max"] * spacing,
                    "held": m["held"]} for label, m in sorted(merged.items(), key=lambda kv: kv[0])}


def _report(block, grid, cfg, spacing, manifest, results, times) -> dict:
    done = [r for r in results.values() if not r["skipped"]]
    hist = np.sum([r["hist"] for r in done], axis=0) if done else np.zeros(MOVED_BINS)
    kept = int(sum(r["core_kept"] for r in done))

    def quantile(q):
        return moved_quantile(hist, kept, q)

    return {"shape": block.name, "input_rows": block.count, "kept_rows": manifest["kept_rows"], "points_denoised": kept,
            "spacing": spacing, "crs_wkt": block.crs_wkt, "grid": grid.to_dict(), "tiles": len(results),
            "tiles_skipped": sum(r["skipped"] for r in results.values()),
            "tiles_cached": sum(bool(r.get("cached")) for r in results.values()),
            "halo_copies": int(sum(manifest["held"]) - sum(manifest["core"])), "config": cfg.to_dict(),
            "pipeline_settings": denoise_tile_settings(cfg),
            "moved_spacings": {"mean": sum(r["moved_sum"] for r in done) / kept if kept else 0.0,
                               "p50": quantile(0.5), "p95": quantile(0.95),
                               "max": max((r["moved_max"] for r in done), default=0.0)},
            "classes": _class_report(done, spacing),
            "stage_seconds": times,
            "tile_seconds_sum": round(sum(r["seconds"].get("tile_total", 0.0) for r in done), 2)}


def _page(folder: Path, report: dict, done: list[dict], name: str) -> None:
    from pipelines.report_page import write_report_page

    samples = []
    for r in done:
        with np.load(r["result"]) as z:
            samples.append(z["sample"])
    s = np.vstack(samples) if samples else np.zeros((0, 4))
    figures = {k: report[k] for k in ("input_rows", "kept_rows", "points_denoised", "spacing", "moved_spacings")}
    write_report_page(folder, title=f"Tiled denoising of {report['shape']}", points=s[:, :3] if len(s) else None,
                      point_values=s[:, 3] if len(s) else None, value_label="displacement", value_unit="spacings",
                      figures=figures, stage_seconds=report["stage_seconds"],
                      links=[name, "report.json", "report.md"],
                      notes=[f"A sample of {len(s):,} of the {report['points_denoised']:,} denoised points (up to "
                             f"{PAGE_SAMPLE:,} a tile), coloured by how far each moved."])


def summary_line(res: TiledDenoiseResult) -> str:
    """The command lines' one line on a tiled denoising."""
    r = res.report
    wrote = res.out / r["written"]["file"] if len(r["written"].get("files", [])) <= 1 else \
        f"{len(r['written']['files'])} files in {res.out}"
    return (f"{r['shape']}: {r['tiles']} tiles, every point ({r['points_denoised']:,}) denoised, moved "
            f"{r['moved_spacings']['mean']:.3f} spacings on average; wrote {wrote}")


def report_markdown(r: dict) -> list[str]:
    g, m = r["grid"], r["moved_spacings"]
    times = ", ".join(f"{k} {v:.1f} s" for k, v in r["stage_seconds"].items())
    return [f"# Tiled denoising of {r['shape']}", "",
            f"{r['input_rows']:,} input rows, {r['kept_rows']:,} kept by class, {r['points_denoised']:,} denoised and "
            f"written to {r.get('written', {}).get('file', '(nothing written)')} (every point, no thinning; spacing "
            f"{r['spacing']:.4g}).", "",
            f"Grid {g['nx']} x {g['ny']} tiles of {g['size']:.2f}, halo {g['halo']:.2f} ({r['halo_copies']:,} halo copies: "
            "wide enough for every core point to move as it would untiled).", "",
            f"Points move {r.get('direction', 'free')}, only where a plane explains their neighbourhood to within the "
            "noise of their class (levels from every tile, input units: "
            f"{', '.join(f'{g}: {v:.4g}' for g, v in r.get('noise_levels', {}).items()) or 'none'}).", "",
            "| class | points | moved median | moved p99 | moved max | held |", "|---|---|---|---|---|---|",
            *[f"| {label} | {c['points']:,} | {c['moved_median']:.4g} | {c['moved_p99']:.4g} | {c['moved_max']:.4g} | "
              f"{', '.join(f'{v:,} {k}' for k, v in c['held'].items()) or 'none'} |" for label, c in r.get("classes", {}).items()],
            "", "(moves in the input's units; median and p99 to 1/100 of a spacing.)", "",
            f"Moved (spacings): mean {m['mean']:.3f}, median {m['p50']:.3f}, p95 {m['p95']:.3f}, max {m['max']:.3f}.", "",
            f"Time: {times}; tiles summed {r['tile_seconds_sum']:.1f} s.", "", *split_lines(r)]
