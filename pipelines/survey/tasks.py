"""The tile task: one tile's core and halo through the reconstruct chain (:func:`pipelines.reconstruct.run`, every
point, thinning off), the mesh clipped to the core; its result (mesh, cut piece, seam band, core points with normals
and rows) kept in the store, so that a rerun recomputes only the missing tiles and the join's tasks read it there."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from adafit.geometry.tiling import TileGrid, tile_label, tile_of
from pipelines.cache import fingerprint
from pipelines.config import TileConfig, tile_cache_settings, tile_normals
from pipelines.survey.output import DOUBLED_SPACINGS
from pipelines.survey.plan import MIN_TILE_POINTS
from pipelines.survey.store import load_tile


def tile_settings(cfg: TileConfig, spacing: float) -> dict:
    """The section overrides of :func:`pipelines.reconstruct.run` for one tile: thinning off, normals up
    (``orient.method: up``, walls from their neighbours), no density trims (per-tile quantiles would differ
    between neighbours), the Poisson cube on the block's lattice of ``cfg.poisson_cell * spacing`` cells (or the
    tile's own cube at ``cfg.depth``) and ``cfg.poisson_threads`` threads."""
    own = {"depth": int(cfg.depth), "lattice": 0.0} if cfg.depth else {"lattice": float(cfg.poisson_cell * spacing)}
    s = {"clean": {"max_points": 0}, "orient": {"method": "up"}, "denoise": {"mode": cfg.denoise},
         "poisson": {**own, "trim_quantile": 0.0, "noisy_trim_quantile": 0.0,
                     "threads": int(cfg.poisson_threads), "support_trim": float(cfg.support_trim)},
         "eval": {"samples": 1000}}
    s["normals"] = tile_normals(cfg)
    return s


#: Samples of each tile's own doubled-area figure (a sheet doubled inside one tile).
DOUBLED_TILE_SAMPLES = 10_000


def tile_doubled_share(v: np.ndarray, f: np.ndarray, spacing: float, samples: int) -> float:
    """Share of a tile's clipped mesh with another sheet of it within ``DOUBLED_SPACINGS * spacing``."""
    from adafit.geometry.weld import doubled_area

    return doubled_area(v, f, DOUBLED_SPACINGS * spacing, samples=samples)[0] if len(f) else 0.0


def process_tile(store: str, tile: int, grid_dict: dict, cfg_dict: dict, spacing: float) -> dict:
    """Reconstruct one tile and clip it to its core. Returns the clipped mesh in the grid's local frame
    (x - x0, y - y0, z), the core points (input coordinates) with normals and rows, and the tile's figures.
    Any failure is raised as ``RuntimeError`` naming the tile and its bounds."""
    grid = TileGrid.from_dict(grid_dict)
    cfg = TileConfig.from_dict(cfg_dict)
    try:
        path = tile_result_path(Path(store), tile, cfg_dict, spacing)
        hit = _load_result(path)
        if hit is not None:
            return _for_client(hit, path, grid, cached=True)
        r = _process_tile(Path(store), tile, grid, cfg, spacing)
        _save_result(path, r)
        return _for_client(r, path, grid)
    except Exception as exc:  # noqa: BLE001  (any failure of the chain: named once, with the tile)
        raise RuntimeError(f"{tile_label(grid, tile)}: {type(exc).__name__}: {exc}") from None


#: Version of a tile's stored result (bump when the per-tile chain or the clipping changes).
TILE_RESULT_VERSION = "tile-result-v6"


RESULT_ARRAYS = ("v", "f", "points", "normals", "rows", "cut_ids", "cut_v", "cut_f", "band_ids", "band_v", "band_f")


#: Settings of the join only: a tile's stored result is reused whatever they are.
JOIN_SETTINGS = ("weld_tol", "weld_meet", "weld_cap", "single_mesh")


def tile_result_path(store: Path, tile: int, cfg_dict: dict, spacing: float) -> Path:
    """Where a tile's result is kept: ``<store>/results/<settings digest>/t<tile>.npz``, keyed by the tile
    settings (all but :data:`JOIN_SETTINGS`; :func:`pipelines.config.tile_cache_settings`, with the gate's own rule
    where the normals are an AdaFit model), the spacing and
    :data:`TILE_RESULT_VERSION` (the store itself is keyed by input and grid)."""
    tile_keys = {k: v for k, v in tile_cache_settings(cfg_dict).items() if k not in JOIN_SETTINGS}
    return Path(store) / "results" / fingerprint(TILE_RESULT_VERSION, tile_keys, float(spacing)) / f"t{tile:05d}.npz"


def _save_result(path: Path, r: dict) -> None:
    """Write a tile's result atomically (a rerun after a crash recomputes only the tiles without one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial.npz")
    meta = {k: v for k, v in r.items() if k not in RESULT_ARRAYS}
    np.savez(tmp, **{k: np.asarray(r[k]) for k in RESULT_ARRAYS}, meta=np.array(json.dumps(meta, default=_plain)))
    os.replace(tmp, path)


def _plain(o):
    return o.item() if hasattr(o, "item") else str(o)


def _load_result(path: Path) -> dict | None:
    """A stored tile result's figures (its arrays stay on disk), or None where there is no whole one."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            if not set(RESULT_ARRAYS) <= set(z.files):
                return None
            return json.loads(str(z["meta"]))
    except (OSError, ValueError, KeyError):
        return None


def _for_client(r: dict, path: Path, grid: TileGrid, cached: bool = False) -> dict:
    """What a tile task hands the client: the figures only (the mesh, its cut piece, its band and the core points
    stay in the stored result ``result``, which the join's and the outputs' tasks read)."""
    out = {k: v for k, v in r.items() if k not in RESULT_ARRAYS}
    out["result"] = str(path)
    out["cached"] = cached
    return out


def _process_tile(store: Path, tile: int, grid: TileGrid, cfg: TileConfig, spacing: float) -> dict:
    from adafit.geometry.support import COVERAGE_SPACINGS, INVENTED_SPACINGS, _face_areas
    from adafit.geometry.surface_distance import point_to_mesh, sample_mesh
    from adafit.geometry.weld import clip_to_core
    from pipelines.reconstruct import run
    from pipelines.survey.join import piece_arrays
    from pipelines.survey.output import band_of

    t0 = time.perf_counter()
    pts, rows = load_tile(store, tile)
    core_in = tile_of(pts, grid) == tile
    out = {"tile": tile, "held": len(pts), "core_rows_in": int(core_in.sum())}
    if core_in.sum() < MIN_TILE_POINTS:
        v0, f0 = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
        return {**out, "skipped": True, "v": v0, "f": f0, **piece_arrays(v0, f0, grid, tile, 0.0),
                **band_of(v0, f0, grid, spacing), "n_vertices": 0, "n_faces": 0,
                "points": np.zeros((0, 3)), "normals": np.zeros((0, 3)), "rows": np.zeros(0, dtype=np.int64),
                "area": 0.0, "invented_area": 0.0, "covered": 0, "core_kept": 0, "seconds": {}}
    res = run(pts, cache=False, **tile_settings(cfg, spacing))
    x0, y0 = grid.origin
    shift = np.array([x0, y0, 0.0])
    v_local = res.mesh.vertices - shift
    v, f = clip_to_core(v_local, res.mesh.faces, grid, tile)
    kept_pts = res.points - shift  # cleaned (denoised where on) points of core and halo, local frame
    core = tile_of(res.points, grid) == tile
    tile_spacing = float(res.report.spacing)
    # figures of the clipped mesh: invented area against every kept point of the tile (halo points are real data)
    area = float(_face_areas(v, f).sum()) if len(f) else 0.0
    invented = 0.0
    covered = 0
    if len(f):
        from scipy.spatial import cKDTree

        s = sample_mesh(v, f, cfg.samples, 0)
        invented = float((cKDTree(kept_pts).query(s, k=1)[0] > INVENTED_SPACINGS * tile_spacing).mean())
        covered = int((point_to_mesh(kept_pts[core], v, f) <= COVERAGE_SPACINGS * tile_spacing).sum())
    secs = dict(res.report.stage_seconds)
    t1 = time.perf_counter()
    doubled = tile_doubled_share(v, f, spacing, min(cfg.samples, DOUBLED_TILE_SAMPLES))
    secs["doubled"] = round(time.perf_counter() - t1, 2)
    secs["tile_total"] = round(time.perf_counter() - t0, 2)
    return {**out, "skipped": False, "v": v, "f": f, "points": res.points[core], "normals": res.normals[core],
            **piece_arrays(v, f, grid, tile, 0.5 * cfg.weld_fill * spacing), **band_of(v, f, grid, spacing),
            "n_vertices": len(v), "n_faces": len(f),
            "rows": rows[res.index[core]], "area": area, "invented_area": invented, "covered": covered,
            "doubled_share": doubled,
            "core_kept": int(core.sum()), "spacing": tile_spacing, "depth": int(res.report.mesh["poisson_depth"]), "seconds": secs,
            "bounds_held": [pts.min(0).tolist(), pts.max(0).tolist()], "denoised": bool(res.report.denoised),
            "orientation": res.report.orientation["method"]}
