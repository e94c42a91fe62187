"""The tile store: each tile's core and halo points, written by partition tasks that read point ranges of the survey
files (:func:`partition`), or, for COPC files, read by bounds by the tile itself (a manifest-only store); every
tile's input sorted by position (:func:`tile_arrays`). Keyed by the input's identity, the grid and the settings; a
store is used only once its ``manifest.json`` is written (last). :func:`prepare` plans and partitions."""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from adafit.geometry.tiling import HALO_K, HALO_POISSON_CELLS, TileGrid, halo_width, plan_grid, tile_of, tiles_holding
from pipelines.cache import fingerprint
from pipelines.config import TileConfig
from pipelines.survey.plan import BlockInput, kept_by_class, open_block, sample_spacing

STORE_VERSION = "tiles-v4"


def write_piece(folder: Path, ci: int, first: int, p: np.ndarray, keep: np.ndarray, cls: np.ndarray | None,
                grid: TileGrid) -> tuple[np.ndarray, np.ndarray, int]:
    """Append a piece of the input (rows ``first``.., points ``p`` (m, 3), ``keep`` (m,), classes or None) to the
    tiles holding it, as ``t<tile>/p<ci>.npy``, ``r<ci>.npy`` and ``c<ci>.npy`` in ``folder``. Returns (points held
    per tile, core points per tile, points kept)."""
    counts = np.zeros(grid.n_tiles, dtype=np.int64)
    rows = np.flatnonzero(keep & np.isfinite(p).all(axis=1))
    pr, tr = tiles_holding(p[rows], grid)
    cores = np.bincount(tile_of(p[rows], grid), minlength=grid.n_tiles).astype(np.int64)
    order = np.argsort(tr, kind="stable")
    pr, tr = pr[order], tr[order]
    for seg in np.split(np.arange(len(tr)), np.flatnonzero(np.diff(tr)) + 1):
        if len(seg) == 0:
            continue
        t = int(tr[seg[0]])
        d = folder / f"t{t:05d}"
        d.mkdir(exist_ok=True)
        sel = rows[pr[seg]]
        np.save(d / f"p{ci:06d}.npy", np.ascontiguousarray(p[sel], dtype=np.float64))
        np.save(d / f"r{ci:06d}.npy", (first + sel).astype(np.int64))
        if cls is not None:
            np.save(d / f"c{ci:06d}.npy", cls[sel])
        counts[t] += len(seg)
    return counts, cores, len(rows)


def partition_piece(folder: str, ci: int, file_dict: dict, start: int, count: int, grid_dict: dict, classes) -> dict:
    """A Dask task: read one range of one survey file (:func:`pipelines.survey.read.read_piece`) and write it to the
    tiles holding it (:func:`write_piece`); returns its counts. Failures are raised as ``RuntimeError`` naming the
    file and range."""
    from pipelines.survey.read import SurveyFile, read_piece

    f = SurveyFile.from_dict(file_dict)
    try:
        p, cls = read_piece(f, start, count)
        held, cores, kept = write_piece(Path(folder), ci, f.first_row + start, p, kept_by_class(cls, classes, len(p)),
                                        cls, TileGrid.from_dict(grid_dict))
    except Exception as exc:  # noqa: BLE001  (any failure of the read: named once, with the file and range)
        raise RuntimeError(f"{f.path.name} rows {start:,}..{start + count:,}: {type(exc).__name__}: {exc}") from None
    return {"held": held.tolist(), "core": cores.tolist(), "kept": kept, "rows": count}


def partition(block: BlockInput, grid: TileGrid, store_root: Path, key_parts: dict, *, chunk_size: int, classes,
              progress: Callable[[str], None] | None = None, client=None, times: dict | None = None) -> Path:
    """Write (or reuse) the tile store of ``block`` on ``grid``: ``<store_root>/<fingerprint>/t<tile>/`` with
    ``p<piece>.npy`` (m, 3) float64, ``r<piece>.npy`` (m,) int64 input rows and, for a classified file,
    ``c<piece>.npy`` (m,) uint8 classes; ``manifest.json`` last. With a ``client`` and survey files, each range of
    ``chunk_size`` points is read and written by a task on the cluster (:func:`partition_piece`): the client only
    adds up their counts; else one streaming pass here."""
    key = fingerprint(STORE_VERSION, block.identity, grid.to_dict(), key_parts)
    store = Path(store_root) / key
    if (store / "manifest.json").is_file():
        return store
    store.parent.mkdir(parents=True, exist_ok=True)
    if block.files and all(f.copc for f in block.files):
        return _copc_store(block, grid, store, key_parts, classes)
    tmp = store.parent / f".{key}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    counts = np.zeros(grid.n_tiles, dtype=np.int64)
    cores = np.zeros(grid.n_tiles, dtype=np.int64)
    kept = 0
    say = progress or (lambda s: None)
    try:
        if client is not None and block.files:
            from pipelines.survey.cluster import completed
            from pipelines.survey.read import file_pieces

            pieces = file_pieces(block.files, chunk_size)
            futs = [client.submit(partition_piece, str(tmp), ci, block.files[pc.file].to_dict(), pc.start, pc.count,
                                  grid.to_dict(), classes, key=f"partition-{key}-{ci}", pure=False, retries=1)
                    for ci, pc in enumerate(pieces)]
            done_rows = 0
            try:
                for fut in completed(futs, times):
                    r = fut.result()
                    counts += np.asarray(r["held"], dtype=np.int64)
                    cores += np.asarray(r["core"], dtype=np.int64)
                    kept += r["kept"]
                    done_rows += r["rows"]
                    say(f"partition: {done_rows:,} of {block.count:,} rows (tasks)")
            except BaseException:
                for fut in futs:
                    fut.cancel()
                raise
        else:
            for ci, (first, p, keep, cls) in enumerate(block.chunks(chunk_size, classes)):
                held, core, k = write_piece(tmp, ci, first, p, keep, cls, grid)
                counts, cores, kept = counts + held, cores + core, kept + k
                say(f"partition: {first + len(p):,} of {block.count:,} rows")
        manifest = {"version": STORE_VERSION, "grid": grid.to_dict(), "identity": block.identity, "key": key_parts,
                    "held": counts.tolist(), "core": cores.tolist(), "kept_rows": int(kept)}
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        try:
            os.replace(tmp, store)
        except OSError:  # another process finished the same store first
            if not (store / "manifest.json").is_file():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return store


def _copc_store(block: BlockInput, grid: TileGrid, store: Path, key_parts: dict, classes) -> Path:
    """The store of a COPC survey: a manifest only (no partition pass): each tile task reads its core and halo from
    the files by bounds (:func:`load_tile`). The tiles whose core meets a file's bounds are candidates; their counts
    come from the tiles themselves (:func:`run_tile_tasks`)."""
    cand = np.zeros(grid.n_tiles, dtype=np.int64)
    for t in range(grid.n_tiles):
        x0, y0, x1, y1 = grid.core_bounds(t)
        cand[t] = any(f.lo[0] <= x1 and f.hi[0] >= x0 and f.lo[1] <= y1 and f.hi[1] >= y0 for f in block.files)
    manifest = {"version": STORE_VERSION, "grid": grid.to_dict(), "identity": block.identity, "key": key_parts,
                "copc": True, "files": [f.to_dict() for f in block.files],
                "classes": None if classes is None else [int(c) for c in classes],
                "held": None, "core": cand.tolist(), "kept_rows": None}
    tmp = store.parent / f".{store.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
    try:
        os.replace(tmp, store)
    except OSError:  # another process finished the same store first
        shutil.rmtree(tmp, ignore_errors=True)
        if not (store / "manifest.json").is_file():
            raise
    return store


#: Scale units the COPC box of a tile is widened by beyond its held region (the exact test is tiles_holding's).
COPC_PAD = 4.0


def _copc_tile(manifest: dict, tile: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (m, 3), input rows (m,), classes (m,)) tile ``tile`` of a COPC store holds: every file whose bounds
    meet the tile's core plus halo read by bounds (:func:`pipelines.survey.copc.read_bounds`), kept by class, and
    the points :func:`adafit.geometry.tiling.tiles_holding` gives the tile, in input row order: exactly what the
    partition of the same files read as LAZ gives it."""
    from pipelines.survey.copc import read_bounds
    from pipelines.survey.read import SurveyFile, check_unchanged

    grid = TileGrid.from_dict(manifest["grid"])
    classes = None if manifest["classes"] is None else tuple(manifest["classes"])
    x0, y0, x1, y1 = grid.core_bounds(tile)
    ix, iy = grid.ij(tile)
    pts, rows, cls = [], [], []
    for d in manifest["files"]:
        f = SurveyFile.from_dict(d)
        pad = COPC_PAD * max(f.scales[0], f.scales[1])
        # border tiles hold whatever lies beyond the grid's edge on their side: the file's bounds there
        lo = np.array([f.lo[0] - pad if ix == 0 else x0 - grid.halo - pad,
                       f.lo[1] - pad if iy == 0 else y0 - grid.halo - pad])
        hi = np.array([f.hi[0] + pad if ix == grid.nx - 1 else x1 + grid.halo + pad,
                       f.hi[1] + pad if iy == grid.ny - 1 else y1 + grid.halo + pad])
        if (lo > np.asarray(f.hi[:2])).any() or (hi < np.asarray(f.lo[:2])).any() or (hi <= lo).any():
            continue
        check_unchanged(f)
        q = read_bounds(f.path, lo, hi)
        keep = kept_by_class(q.classes, classes, len(q.points)) & np.isfinite(q.points).all(axis=1)
        p = q.points[keep]
        r, tt = tiles_holding(p, grid)
        sel = r[tt == tile]
        pts.append(p[sel])
        rows.append(f.first_row + q.keys[keep][sel])
        cls.append(q.classes[keep][sel])
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.uint8)
    rows_all = np.concatenate(rows)
    order = np.argsort(rows_all, kind="stable")
    return np.concatenate(pts)[order], rows_all[order], np.concatenate(cls)[order]


def read_manifest(store: Path) -> dict:
    return json.loads((Path(store) / "manifest.json").read_text())


def tile_arrays(store: Path, tile: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(points (m, 3), input rows (m,), ASPRS classes (m,) or None) a tile holds, sorted by x, then y, then z (then
    row): the tile's input is the same whatever order the files store their points in, or whether they are read by
    ranges or, as COPC, by bounds."""
    if (m := read_manifest(store)).get("copc"):
        pts, rows, cls = _copc_tile(m, tile)
    else:
        d = Path(store) / f"t{tile:05d}"
        if not d.is_dir():
            return np.zeros((0, 3)), np.zeros(0, dtype=np.int64), None
        ps = sorted(d.glob("p*.npy"))
        pts = np.concatenate([np.load(p) for p in ps])
        rows = np.concatenate([np.load(p.with_name("r" + p.name[1:])) for p in ps])
        cs = [p.with_name("c" + p.name[1:]) for p in ps]
        cls = np.concatenate([np.load(c) for c in cs]) if cs and all(c.is_file() for c in cs) else None
    order = np.lexsort((rows, pts[:, 2], pts[:, 1], pts[:, 0]))
    return pts[order], rows[order], (cls[order] if cls is not None else None)


def load_tile(store: Path, tile: int) -> tuple[np.ndarray, np.ndarray]:
    """(points (m, 3), input rows (m,)) of :func:`tile_arrays`."""
    return tile_arrays(store, tile)[:2]


def load_tile_classes(store: Path, tile: int) -> np.ndarray | None:
    """The ASPRS class (m,) of each point :func:`load_tile` gives, or None where the input has no classes."""
    return tile_arrays(store, tile)[2]


def prepare(source, cfg: TileConfig, store_root, say, *, halo: Callable[[float], float] | None = None, client=None):
    """Plan and partition (module notes 1-2): (block, grid, spacing, store, manifest, times). ``halo``: the halo
    width from the spacing (default :func:`adafit.geometry.tiling.halo_width` with ``cfg.halo_margin``); ``client``:
    the cluster whose workers read the survey files (the windows of the spacing, the partition)."""
    from adafit.data.root import PROJECT_ROOT

    times: dict[str, float] = {}
    block = open_block(source)
    classes = None
    if cfg.classes:
        from adafit.data.survey import parse_classes

        classes = parse_classes(cfg.classes)
    t0 = time.perf_counter()
    spacing = cfg.spacing or sample_spacing(block, cfg.chunk_size, classes, client=client, times=times)
    width = cfg.halo or (halo(spacing) if halo is not None else
                         halo_width(spacing, k=HALO_K, poisson_cells=HALO_POISSON_CELLS, margin=cfg.halo_margin))
    grid = plan_grid(block.lo[:2], block.hi[:2], spacing, n_points=block.count, budget=cfg.budget, halo=width,
                     size=cfg.size or None)
    times["plan"] = round(time.perf_counter() - t0, 2)
    say(f"plan: {grid.nx} x {grid.ny} tiles of {grid.size:.2f}, halo {grid.halo:.2f}, spacing {spacing:.4g}")
    t0 = time.perf_counter()
    store_root = Path(store_root) if store_root is not None else PROJECT_ROOT / ".cache" / "tiles"
    key_parts = {"classes": cfg.classes, "chunk_size": cfg.chunk_size}
    store = partition(block, grid, store_root, key_parts, chunk_size=cfg.chunk_size, classes=classes, progress=say,
                      client=client, times=times)
    manifest = json.loads((store / "manifest.json").read_text())
    times["partition"] = round(time.perf_counter() - t0, 2)
    return block, grid, spacing, store, manifest, times
