"""Survey-scale denoising in tiles over Dask: ``python -m pipelines.tiled --denoise --shape block.laz --out out/block``.

The tiled job's plan, partition and Dask tasks (:mod:`pipelines.tiled`) with the denoise chain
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

import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adafit.geometry.tiling import TileGrid, denoise_halo_width, tile_of
from pipelines.tiled import MIN_TILE_POINTS, TileConfig, _digest, _prepare, _run_tiles, job_client, load_tile, tile_label

#: Version of a tile's stored denoise result (bump when the per-tile chain changes).
DENOISE_RESULT_VERSION = "denoise-result-v1"
#: Bins of the displacement histogram (in spacings, up to :data:`MOVED_MAX_SPACINGS`) the report's quantiles come from.
MOVED_BINS = 2000
MOVED_MAX_SPACINGS = 20.0
#: Core points per tile kept for the report page's sample.
PAGE_SAMPLE = 2000


def denoise_tile_settings(cfg: TileConfig) -> dict:
    """The section overrides of :func:`pipelines.denoise.run` for one tile: thinning off, normals ``cfg.normals``,
    orientation ``up`` (the survey's airborne default; one decision for the block)."""
    s = {"clean": {"max_points": 0}, "orient": {"method": "up"}}
    if cfg.normals:
        s["normals"] = {"method": cfg.normals}
    return s


def denoise_halo(cfg: TileConfig) -> Callable[[float], float]:
    """The halo of a denoise tile from the spacing (the pipelines' denoise settings: rounds, iterations, k)."""
    from pipelines.config import PipelineConfig

    d = PipelineConfig().denoise
    return lambda spacing: denoise_halo_width(spacing, rounds=d.rounds, iterations=d.iterations, k_update=d.k,
                                              margin=cfg.halo_margin)


def _result_path(store: Path, tile: int, cfg_dict: dict, spacing: float) -> Path:
    return Path(store) / "denoised" / _digest(DENOISE_RESULT_VERSION, cfg_dict, float(spacing)) / f"t{tile:05d}.npz"


def process_denoise_tile(store: str, tile: int, grid_dict: dict, cfg_dict: dict, spacing: float) -> dict:
    """Denoise one tile (core + halo) and keep its core points: input rows, new positions, normals (stored; the
    client gets the figures and the path). Any failure is raised as ``RuntimeError`` naming the tile."""
    grid = TileGrid.from_dict(grid_dict)
    cfg = TileConfig.from_dict(cfg_dict)
    try:
        path = _result_path(Path(store), tile, cfg_dict, spacing)
        if path.is_file():
            try:
                with np.load(path) as z:
                    return {**json.loads(str(z["meta"])), "result": str(path), "cached": True}
            except (OSError, ValueError, KeyError):
                path.unlink(missing_ok=True)  # a torn result: recomputed
        r, arrays = _denoise_tile(Path(store), tile, grid, cfg, spacing)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial.npz")
        np.savez(tmp, **arrays, meta=np.array(json.dumps(r)))
        os.replace(tmp, path)
        return {**r, "result": str(path), "cached": False}
    except Exception as exc:  # noqa: BLE001  (any failure of the chain: named once, with the tile)
        raise RuntimeError(f"{tile_label(grid, tile)}: {type(exc).__name__}: {exc}") from None


def _denoise_tile(store: Path, tile: int, grid: TileGrid, cfg: TileConfig, spacing: float):
    from pipelines.denoise import run

    t0 = time.perf_counter()
    pts, rows = load_tile(store, tile)
    core_in = tile_of(pts, grid) == tile
    empty = {"rows": np.zeros(0, dtype=np.int64), "points": np.zeros((0, 3)), "normals": np.zeros((0, 3), np.float32),
             "sample": np.zeros((0, 4))}
    out = {"tile": tile, "held": len(pts), "core_rows_in": int(core_in.sum())}
    if core_in.sum() < MIN_TILE_POINTS:
        return {**out, "skipped": True, "core_kept": 0, "hist": [0] * MOVED_BINS, "moved_sum": 0.0, "moved_max": 0.0,
                "seconds": {}}, empty
    res = run(pts, cache=False, **denoise_tile_settings(cfg))
    core = tile_of(pts[res.index], grid) == tile  # by where the point was scanned: its row's tile
    moved = np.linalg.norm(res.points[core] - pts[res.index[core]], axis=1) / spacing
    hist = np.histogram(np.minimum(moved, MOVED_MAX_SPACINGS), bins=MOVED_BINS, range=(0.0, MOVED_MAX_SPACINGS))[0]
    rng = np.random.default_rng(tile)
    pick = rng.choice(int(core.sum()), min(PAGE_SAMPLE, int(core.sum())), replace=False) if core.any() else []
    sample = np.column_stack([res.points[core][pick], moved[pick]]) if core.any() else np.zeros((0, 4))
    secs = {"tile_total": round(time.perf_counter() - t0, 2)}
    r = {**out, "skipped": False, "core_kept": int(core.sum()), "hist": hist.tolist(), "moved_sum": float(moved.sum()),
         "moved_max": float(moved.max()) if len(moved) else 0.0, "seconds": secs,
         "orientation": res.report.orientation}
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
    ``out=None``, also an ``.npy`` path or (n, 3) array; the other arguments as :func:`pipelines.tiled.run_tiled`."""
    from adafit.data.io import staged_dir

    cfg = config or TileConfig()
    say = progress or (lambda s: None)
    t_start = time.perf_counter()

    def line(r):
        return f"{r['core_kept']:,} core points, {r['seconds'].get('tile_total', 0.0):.1f} s"

    if out is not None and not (isinstance(source, (str, Path)) and str(source).lower().endswith((".las", ".laz"))):
        got = Path(source).name if isinstance(source, (str, Path)) else f"an array {np.shape(source)}"
        raise ValueError(f"source: a tiled denoising writes LAS/LAZ; expected a .las or .laz input, got {got}")
    with job_client(scheduler, workers, client, say, worker_memory) as cl:
        block, grid, spacing, store, manifest, times = _prepare(source, cfg, store_root, say, halo=denoise_halo(cfg))
        results = _run_tiles(process_denoise_tile, "tile", grid, cfg, spacing, store, manifest, times, say, line, cl)
    report = _report(block, grid, cfg, spacing, manifest, results, times)
    done = [results[t] for t in sorted(results) if not results[t]["skipped"]]
    if out is None:
        parts = [dict(np.load(r["result"])) for r in done]
        rows = np.concatenate([p["rows"] for p in parts]) if parts else np.zeros(0, dtype=np.int64)
        order = np.argsort(rows, kind="stable")
        pts = np.vstack([p["points"] for p in parts])[order] if parts else np.zeros((0, 3))
        nrm = np.vstack([p["normals"] for p in parts])[order] if parts else np.zeros((0, 3))
        report["wall_seconds"] = round(time.perf_counter() - t_start, 2)
        return TiledDenoiseResult(report, grid, None, rows[order], pts, nrm)
    out = Path(out)
    from adafit.data.survey import rewrite_las

    name = "denoised.las" if block.path.name.lower().endswith(".las") else "denoised.laz"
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

        written = rewrite_las(tmp / name, block.path, rows_of_chunk, chunk_size=cfg.chunk_size)
        times["write"] = round(time.perf_counter() - t0, 2)
        report["written"] = {"file": name, "points": int(written)}
        if report_page:
            t1 = time.perf_counter()
            _page(tmp, report, done, name)
            times["report_page"] = round(time.perf_counter() - t1, 2)
        report["stage_seconds"] = times
        report["wall_seconds"] = round(time.perf_counter() - t_start, 2)
        (tmp / "report.json").write_text(json.dumps(report, indent=1))
        (tmp / "report.md").write_text("\n".join(report_markdown(report)) + "\n")
    return TiledDenoiseResult(report, grid, out)


def _report(block, grid, cfg, spacing, manifest, results, times) -> dict:
    done = [r for r in results.values() if not r["skipped"]]
    hist = np.sum([r["hist"] for r in done], axis=0) if done else np.zeros(MOVED_BINS)
    kept = int(sum(r["core_kept"] for r in done))
    edges = np.linspace(0.0, MOVED_MAX_SPACINGS, MOVED_BINS + 1)

    def quantile(q):
        if not kept:
            return 0.0
        i = int(np.searchsorted(np.cumsum(hist), q * kept))
        return float(edges[min(i + 1, MOVED_BINS)])

    return {"shape": block.name, "input_rows": block.count, "kept_rows": manifest["kept_rows"], "points_denoised": kept,
            "spacing": spacing, "crs_wkt": block.crs_wkt, "grid": grid.to_dict(), "tiles": len(results),
            "tiles_skipped": sum(r["skipped"] for r in results.values()),
            "tiles_cached": sum(bool(r.get("cached")) for r in results.values()),
            "halo_copies": int(sum(manifest["held"]) - sum(manifest["core"])), "config": cfg.to_dict(),
            "pipeline_settings": denoise_tile_settings(cfg),
            "moved_spacings": {"mean": sum(r["moved_sum"] for r in done) / kept if kept else 0.0,
                               "p50": quantile(0.5), "p95": quantile(0.95),
                               "max": max((r["moved_max"] for r in done), default=0.0)},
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
    return (f"{r['shape']}: {r['tiles']} tiles, every point ({r['points_denoised']:,}) denoised, moved "
            f"{r['moved_spacings']['mean']:.3f} spacings on average; wrote {res.out / r['written']['file']}")


def report_markdown(r: dict) -> list[str]:
    g, m = r["grid"], r["moved_spacings"]
    times = ", ".join(f"{k} {v:.1f} s" for k, v in r["stage_seconds"].items())
    return [f"# Tiled denoising of {r['shape']}", "",
            f"{r['input_rows']:,} input rows, {r['kept_rows']:,} kept by class, {r['points_denoised']:,} denoised and "
            f"written to {r.get('written', {}).get('file', '(nothing written)')} (every point, no thinning; spacing "
            f"{r['spacing']:.4g}).", "",
            f"Grid {g['nx']} x {g['ny']} tiles of {g['size']:.2f}, halo {g['halo']:.2f} ({r['halo_copies']:,} halo copies: "
            "wide enough for every core point to move as it would untiled).", "",
            f"Moved (spacings): mean {m['mean']:.3f}, median {m['p50']:.3f}, p95 {m['p95']:.3f}, max {m['max']:.3f}.", "",
            f"Time: {times}; tiles summed {r['tile_seconds_sum']:.1f} s."]
