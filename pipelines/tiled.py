"""Survey-scale reconstruction in tiles over Dask: ``python -m pipelines.tiled --shape block.laz --out out/block``.

Every point at full detail (no thinning): the block is cut into an xy grid of tiles
(:mod:`adafit.geometry.tiling`), each tile holds its core and a halo wide enough for every neighbourhood the
stages use, and each tile runs the reconstruct chain (:func:`pipelines.reconstruct.run`) as a
``dask.distributed`` task. The per-tile meshes are clipped exactly to their cores and welded along the cuts
(:mod:`adafit.geometry.weld`).

1. **Plan**: bounds and count from the LAS header (an array: its own), spacing from every point inside five small
   xy windows (:func:`sample_spacing`: the same in any point order; ``tile.spacing`` overrides), tile size from
   ``tile.budget`` points per core, halo from the spacing.
2. **Partition**: each range of ``tile.chunk_size`` points of each file read by a task on the cluster
   (:func:`partition_piece`; an array: one streaming pass here; nobody holds the cloud), each point
   appended, with its halo copies, to per-tile ``.npy`` chunk files in a store folder
   ``<store>/<fingerprint>/`` keyed by (file path, size, mtime, grid, settings); a store of other settings is
   never reused, and a store is only used once its ``manifest.json`` is written (written last).
3. **Tiles** (Dask tasks, each result kept in ``<store>/results/`` keyed by the tile settings, so a rerun
   after a crash recomputes only the missing tiles): the reconstruct chain on core + halo with thinning off,
   normals ``tile.normals`` (PCA by default, see there), Poisson depth from the tile's extent and spacing,
   orientation ``up``, one Poisson thread (``poisson.threads``), density trims off (per-tile quantiles would
   differ between neighbours); the mesh clipped to the core.
4. **Join**, streamed: each tile task hands the client only its mesh's cut faces
   (:class:`adafit.geometry.weld.CutPiece`); :func:`adafit.geometry.weld.plan_join` zippers the cuts from those
   (the strip between the two tiles' sections triangulated in the cut plane, the y cuts column by column first so
   that corners close too) and :class:`adafit.geometry.weld.JoinedMesh` renumbers the tiles' meshes one at a time,
   read back from their stored results, into ``mesh.ply`` (float64, input coordinates;
   :class:`adafit.data.io.PlyMeshWriter`): no process holds the block's mesh. The seam figures (boundary length
   left on the cuts, doubled area near them) come from the faces along the cuts. Also ``tiles/`` (each tile's mesh
   and core points with normals), ``tiles.json`` (with each tile's faces in ``mesh.ply``), ``report.json`` /
   ``report.md`` and ``report.html``; written in a staging folder and moved in at the end.

Local cluster by default (``--workers N``, one thread each); ``--scheduler tcp://host:port`` uses a running one.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adafit.geometry.tiling import (
    HALO_K,
    HALO_POISSON_CELLS,
    TileGrid,
    halo_width,
    plan_grid,
    poisson_depth,
    tile_of,
    tiles_holding,
)
from adafit.settings import build, int_in, number_in, one_of, to_dict
from adafit.settings import setting as setting_
from pipelines.survey.cluster import serial_share
from pipelines.survey.output import DOUBLED_SPACINGS, SINGLE_MESH_FACES, TILESET_DIR

STORE_VERSION = "tiles-v4"
MIN_TILE_POINTS = 64


def _text_or_empty(v):
    if not isinstance(v, str):
        raise ValueError("expected a name (empty: the pipelines' default)")
    return v


@dataclass
class TileConfig:
    """Settings of the tiled job (``--set tile.<name>=value``)."""

    budget: int = setting_(250_000, check=int_in(1000))
    """Points a tile's core should hold (halo copies on top)."""
    size: float = setting_(0.0, check=number_in(0.0))
    """Tile size (input units); 0: from ``budget`` and the density."""
    halo: float = setting_(0.0, check=number_in(0.0))
    """Halo width (input units); 0: ``halo_margin * spacing * (sqrt(512 / 8) + 4)`` (adafit/geometry/tiling.py)."""
    halo_margin: float = setting_(1.5, check=number_in(1.0))
    """Safety factor of the automatic halo."""
    spacing: float = setting_(0.0, check=number_in(0.0))
    """Data spacing (median 8th-neighbour distance); 0: measured inside small windows of the block (any order)."""
    normals: str = setting_("pca", check=_text_or_empty)
    """normals.method of every tile (empty: the pipelines' default, the AdaFit model). Default ``pca`` (k auto):
    on the 1M-point synthetic block (results/survey_scale.md) it meshes as well as AdaFit (truth -> mesh RMSE
    0.0292 m against 0.0301 m, p90 0.0287 against 0.0290) at 1/130 of the normals' time (7.4 s against 984 s a
    250,000-point tile on one shared thread), and only it keeps 50M points near the hour on 2 cores: AdaFit's
    normals alone would take about 200 tiles x 984 s / 2 workers = 27 h. Airborne 2.5D surfaces at 4 pts/m^2 and
    3 cm noise are where a plane fit is already right; AdaFit's gain is on edges and noise of object scans."""
    denoise: str = setting_("never", check=one_of("never", "always"))
    """Denoising of every tile (one decision for the block: the auto test is relative to a tile's diagonal)."""
    support_trim: float = setting_(1.5, check=number_in(0.0))
    """``poisson.support_trim`` of every tile: mesh vertices farther than this many spacings from the data go
    (the pipelines' default is 3). 1.5 for airborne tiles: what a scanner above does not see (walls' middles, the
    undersides Poisson closes beneath crowns) is where two tiles' solves disagree in topology and a cut cannot be
    closed; trimmed at 1.5 spacings the 1M block's open seam fell from 2.65% to 0.35% of the section and the zipper's
    strips from 98 to 25 m^2, with the same truth RMSE and 100% coverage (results/survey_scale.md)."""
    depth: int = setting_(0, check=int_in(0, 12))
    """Poisson depth; 0: ``ceil(log2(tile extent with halo / spacing))`` clamped to [depth_min, depth_max]."""
    depth_min: int = setting_(6, check=int_in(1, 12))
    depth_max: int = setting_(12, check=int_in(1, 12))
    weld_tol: float = setting_(3.0, check=number_in(0.0))
    """Sections of two tiles within this many spacings of each other along a cut are zippered (the strip between
    them triangulated, :mod:`adafit.geometry.weld`); farther apart they stay open and are counted."""
    chunk_size: int = setting_(1_000_000, check=int_in(1000))
    """Points read per chunk of the partition pass."""
    classes: str = setting_("", check=_text_or_empty)
    """LAS classes to keep (``2,6`` or ``ground,building``); empty: every class but noise (7, 18)."""
    samples: int = setting_(20_000, check=int_in(1000))
    """Surface samples per tile of the invented-area figure."""
    single_mesh: str = setting_("auto", check=one_of("auto", "always", "never"))
    """One ``mesh.ply`` of the whole block beside the tiles' meshes: ``auto`` up to
    :data:`pipelines.survey.output.SINGLE_MESH_FACES` faces, ``always`` (``--single-mesh``), ``never``."""
    poisson_threads: int = setting_(1, check=int_in(0))
    """``poisson.threads`` of every tile; 0: all cores. Open3D's threaded solve is not deterministic when the cores
    are shared (two workers on two cores gave meshes 0.07 apart), one thread is: the parallelism is the workers'."""

    @classmethod
    def from_dict(cls, raw: dict | None) -> TileConfig:
        return build(cls, raw or {}, "tile")

    def to_dict(self) -> dict:
        return to_dict(self)

    def updated(self, **values) -> TileConfig:
        return TileConfig.from_dict({**self.to_dict(), **values})


# ---------------------------------------------------------------------------------------------------------------
# input: a LAS/LAZ path (streamed) or an array


def _digest(*parts) -> str:
    h = hashlib.sha1()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.dtype).encode() + str(p.shape).encode() + np.ascontiguousarray(p).tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"|")
    return h.hexdigest()[:16]


@dataclass
class BlockInput:
    """What the plan needs before the partition pass: bounds, count, CRS, an identity and a chunk iterator."""

    name: str
    lo: np.ndarray
    hi: np.ndarray
    count: int
    crs_wkt: str | None
    identity: dict
    path: Path | None = None
    array: np.ndarray | None = None
    files: tuple = ()
    """The survey files (:class:`pipelines.survey.read.SurveyFile`), rows numbered across them; () for an array."""

    def chunks(self, chunk_size: int, classes: tuple[int, ...] | None = None):
        """Yield (first_row, points (m, 3) float64, keep (m,) bool, classes (m,) uint8 or None) over the input,
        ``chunk_size`` at a time (classes: a LAS/LAZ file's ASPRS classification, None without one)."""
        if self.array is not None:
            for s in range(0, len(self.array), chunk_size):
                p = self.array[s:s + chunk_size]
                yield s, p, np.isfinite(p).all(axis=1), None
            return
        from pipelines.survey.read import file_pieces, read_piece

        for piece in file_pieces(self.files, chunk_size):
            f = self.files[piece.file]
            p, cls = read_piece(f, piece.start, piece.count)
            yield f.first_row + piece.start, p, kept_by_class(cls, classes, len(p)), cls


def kept_by_class(cls: np.ndarray | None, classes: tuple[int, ...] | None, m: int) -> np.ndarray:
    """Which of ``m`` points (m,) bool the class filter keeps: those of ``classes`` (None: all but noise, 7 and 18);
    all of them without classes (``cls`` None)."""
    from adafit.data.survey import NOISE_CLASSES

    if cls is None:
        return np.ones(m, dtype=bool)
    return np.isin(cls, classes) if classes is not None else ~np.isin(cls, NOISE_CLASSES)


def open_block(source) -> BlockInput:
    """A :class:`BlockInput` of a LAS/LAZ path, a folder, a glob or a list of them (headers only:
    :mod:`pipelines.survey.read`), an ``.npy`` path or an (n, 3) array."""
    from pipelines.survey.read import resolve_inputs

    if isinstance(source, BlockInput):
        return source
    if not isinstance(source, np.ndarray) and (paths := resolve_inputs(source)) is not None:
        parent = paths[0].parent
        return _survey_block(f"{len(paths)} files in {parent.name or parent}" if len(paths) > 1 else
                             paths[0].name.split(".")[0], paths)
    if isinstance(source, np.ndarray):
        arr = np.asarray(source, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"input cloud: expected an (n, 3) array, got shape {arr.shape}")
        fin = arr[np.isfinite(arr).all(axis=1)]
        if len(fin) < MIN_TILE_POINTS:
            raise ValueError(f"input cloud: expected at least {MIN_TILE_POINTS} finite points, got {len(fin)}")
        return BlockInput("array", fin.min(0), fin.max(0), len(arr), None, {"array": _digest(arr)}, array=arr)
    path = Path(source)
    if not path.is_file():
        raise ValueError(f"--shape {path}: expected an existing .las, .laz or .npy file")
    st = path.stat()
    identity = {"path": str(path.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
    suffix = path.name.lower()
    if suffix.endswith(".npy"):
        arr = np.load(path, mmap_mode="r")
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"{path}: expected an (n, 3) array, got shape {arr.shape}")
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for s in range(0, len(arr), 1_000_000):
            p = np.asarray(arr[s:s + 1_000_000], dtype=np.float64)
            p = p[np.isfinite(p).all(axis=1)]
            if len(p):
                lo, hi = np.minimum(lo, p.min(0)), np.maximum(hi, p.max(0))
        return BlockInput(path.stem, lo, hi, len(arr), None, identity, path=path, array=arr)
    if not suffix.endswith((".las", ".laz")):
        raise ValueError(f"--shape {path}: expected a .las, .laz or .npy file, got {path.suffix!r}")
    return _survey_block(path.name.split(".")[0], [path])


def _survey_block(name: str, paths: list[Path]) -> BlockInput:
    from pipelines.survey.read import survey_files

    files = survey_files(paths)
    count = sum(f.count for f in files)
    lo = np.min([f.lo for f in files], axis=0)
    hi = np.max([f.hi for f in files], axis=0)
    if count < MIN_TILE_POINTS:
        raise ValueError(f"--shape {name}: expected at least {MIN_TILE_POINTS} points, the headers give {count}")
    identity = files[0].identity if len(files) == 1 else {"files": [f.identity for f in files]}
    return BlockInput(name, lo, hi, count, files[0].crs_wkt, identity, path=files[0].path if len(files) == 1 else None,
                      files=files)


#: The spacing's windows: this many, each holding at most :data:`SPACING_WINDOW_POINTS` points.
SPACING_WINDOWS = 5
SPACING_WINDOW_POINTS = 60_000


def spacing_windows(lo_xy, hi_xy, count: int, *, windows: int = SPACING_WINDOWS,
                    target: int = SPACING_WINDOW_POINTS // 2) -> list[tuple[np.ndarray, float]]:
    """The (centre (2,), half side) of the square windows :func:`sample_spacing` reads: the bounds' centre and
    the centres of its four quarters (``windows`` of them), each sized to hold about ``target`` points at the
    header's mean density."""
    lo, hi = np.asarray(lo_xy, dtype=np.float64)[:2], np.asarray(hi_xy, dtype=np.float64)[:2]
    ext = np.maximum(hi - lo, 1e-12)
    half = 0.5 * math.sqrt(target * float(ext[0] * ext[1]) / max(count, 1))
    c = 0.5 * (lo + hi)
    centres = [c] + [c + 0.25 * ext * np.array(d) for d in ((-1, -1), (1, -1), (-1, 1), (1, 1))]
    return [(ctr, min(half, 0.5 * float(ext.max()))) for ctr in centres[:windows]]


def window_points(points: np.ndarray, wins: list, sizes: list[float], cap: int) -> tuple[list[np.ndarray], list[float]]:
    """Each window's points among ``points`` (m, 3) and its half side: a window that would hold more than ``cap`` is
    halved about its centre until it does not (the side it ends with is the largest whose points fit, whatever the
    order the points come in)."""
    held, out = [], []
    for (ctr, _), size in zip(wins, sizes):
        inside = points[(np.abs(points[:, :2] - ctr) <= size).all(axis=1)]
        while len(inside) > cap:
            size *= 0.5
            inside = inside[(np.abs(inside[:, :2] - ctr) <= size).all(axis=1)]
        held.append(inside)
        out.append(size)
    return held, out


def _refit(pts: list[np.ndarray], wins, sizes, cap):
    """Each window's ``pts`` cut to its half side ``sizes``, then halved while over ``cap``: two parts' windows as
    one (associative, so any grouping of the parts gives the same windows)."""
    held, out = [], []
    for p, win, size in zip(pts, wins, sizes):
        h, s = window_points(p, [win], [size], cap)
        held += h
        out += s
    return held, out


def window_piece(file_dict: dict, start: int, count: int, classes, wins: list, cap: int):
    """A Dask task: :func:`window_points` of one range of one survey file's kept points."""
    from pipelines.survey.read import SurveyFile, read_piece

    f = SurveyFile.from_dict(file_dict)
    try:
        p, cls = read_piece(f, start, count)
    except Exception as exc:  # noqa: BLE001  (any failure of the read: named once, with the file and range)
        raise RuntimeError(f"{f.path.name} rows {start:,}..{start + count:,}: {type(exc).__name__}: {exc}") from None
    q = p[kept_by_class(cls, classes, len(p)) & np.isfinite(p).all(axis=1)]
    return window_points(q, wins, [h for _, h in wins], cap)


def window_copc(file_dict: dict, classes, wins: list, cap: int):
    """A Dask task: :func:`window_points` of one COPC file's kept points inside the windows, read by bounds."""
    from pipelines.survey.copc import read_bounds
    from pipelines.survey.read import SurveyFile, check_unchanged

    f = SurveyFile.from_dict(file_dict)
    try:
        check_unchanged(f)
        held, sizes = [], []
        for ctr, half in wins:
            lo, hi = np.asarray(ctr) - half, np.nextafter(np.asarray(ctr) + half, np.inf)  # windows are closed
            q = np.zeros((0, 3))
            if not ((lo > np.asarray(f.hi[:2])).any() or (hi < np.asarray(f.lo[:2])).any()):
                got = read_bounds(f.path, lo, hi)
                q = got.points[kept_by_class(got.classes, classes, len(got.points)) & np.isfinite(got.points).all(axis=1)]
            h, s = window_points(q, [(ctr, half)], [half], cap)
            held += h
            sizes += s
    except Exception as exc:  # noqa: BLE001  (any failure of the read: named once, with the file)
        raise RuntimeError(f"{f.path.name} spacing windows: {type(exc).__name__}: {exc}") from None
    return held, sizes


def sample_spacing(block: BlockInput, chunk_size: int, classes, *, cap: int = SPACING_WINDOW_POINTS,
                   client=None, times: dict | None = None) -> float:
    """The data's spacing (median 8th-neighbour distance) from every kept point inside a few small xy windows
    (:func:`spacing_windows`), whatever order the file stores its points in; a window that would hold more than
    ``cap`` points is halved (:func:`window_points`). With a ``client`` and survey files each range of
    ``chunk_size`` points is read by a task on the cluster (:func:`window_piece`); else one streaming pass here.
    The median over the windows with at least 64 points."""
    from adafit.geometry.support import point_spacing

    wins = spacing_windows(block.lo, block.hi, block.count)
    acc = ([np.zeros((0, 3)) for _ in wins], [h for _, h in wins])
    if client is not None and block.files:
        from pipelines.survey.cluster import completed
        from pipelines.survey.read import file_pieces

        if all(f.copc for f in block.files):  # the windows read by bounds: a few small regions of each file
            futs = [client.submit(window_copc, f.to_dict(), classes, wins, cap, pure=False, retries=1)
                    for f in block.files]
        else:
            futs = [client.submit(window_piece, block.files[pc.file].to_dict(), pc.start, pc.count, classes, wins,
                                  cap, pure=False, retries=1) for pc in file_pieces(block.files, chunk_size)]
        for fut in completed(futs, times):
            acc = _refit([np.concatenate([p, q]) for p, q in zip(acc[0], fut.result()[0])], wins,
                         [min(x, y) for x, y in zip(acc[1], fut.result()[1])], cap)
    else:
        for _, p, keep, _ in block.chunks(chunk_size, classes):
            part = window_points(p[keep & np.isfinite(p).all(axis=1)], wins, acc[1], cap)
            acc = _refit([np.concatenate([a, b]) for a, b in zip(acc[0], part[0])], wins,
                         [min(x, y) for x, y in zip(acc[1], part[1])], cap)
    found = []
    for (ctr, _), pts, size in zip(wins, acc[0], acc[1]):
        pts = np.unique(pts, axis=0)
        if len(pts) >= 64:
            # queries away from the window's edge, whose neighbours the window cuts off
            inner = (np.abs(pts[:, :2] - ctr) <= 0.8 * size).all(axis=1)
            found.append(point_spacing(pts) if inner.sum() < 16 else _inner_spacing(pts, inner))
    if not found:
        raise ValueError(f"{block.name}: expected at least 64 distinct points in one of the spacing windows, got none")
    return float(np.median(found))


def _inner_spacing(pts: np.ndarray, inner: np.ndarray) -> float:
    from adafit.geometry.support import neighbour_distances

    rng = np.random.default_rng(0)
    idx = np.flatnonzero(inner)
    sel = rng.choice(idx, min(20_000, len(idx)), replace=False)
    return float(np.median(neighbour_distances(pts, query=np.sort(sel))))


# ---------------------------------------------------------------------------------------------------------------
# the tile store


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
    key = _digest(STORE_VERSION, block.identity, grid.to_dict(), key_parts)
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
    come from the tiles themselves (:func:`_run_tiles`)."""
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


def _manifest(store: Path) -> dict:
    return json.loads((Path(store) / "manifest.json").read_text())


def tile_arrays(store: Path, tile: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(points (m, 3), input rows (m,), ASPRS classes (m,) or None) a tile holds, sorted by x, then y, then z (then
    row): the tile's input is the same whatever order the files store their points in, or whether they are read by
    ranges or, as COPC, by bounds."""
    if (m := _manifest(store)).get("copc"):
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


# ---------------------------------------------------------------------------------------------------------------
# one tile (a Dask task)


def tile_settings(cfg: TileConfig, depth: int) -> dict:
    """The section overrides of :func:`pipelines.reconstruct.run` for one tile: thinning off, normals up
    (``orient.method: up``, walls from their neighbours), no density trims (per-tile quantiles would differ
    between neighbours), Poisson depth from the tile and ``cfg.poisson_threads`` threads."""
    s = {"clean": {"max_points": 0}, "orient": {"method": "up"}, "denoise": {"mode": cfg.denoise},
         "poisson": {"depth": int(depth), "trim_quantile": 0.0, "noisy_trim_quantile": 0.0,
                     "threads": int(cfg.poisson_threads), "support_trim": float(cfg.support_trim)},
         "eval": {"samples": 1000}}
    if cfg.normals:
        s["normals"] = {"method": cfg.normals}
    return s


#: Samples of each tile's own doubled-area figure (a sheet doubled inside one tile).
DOUBLED_TILE_SAMPLES = 10_000


def tile_doubled_share(v: np.ndarray, f: np.ndarray, spacing: float, samples: int) -> float:
    """Share of a tile's clipped mesh with another sheet of it within ``DOUBLED_SPACINGS * spacing``."""
    from adafit.geometry.weld import doubled_area

    return doubled_area(v, f, DOUBLED_SPACINGS * spacing, samples=samples)[0] if len(f) else 0.0


def tile_label(grid: TileGrid, tile: int) -> str:
    """How an error names a tile: ``tile 5 (column 1, row 1, core x 250.000..500.000, y 250.000..500.000)``."""
    ix, iy = grid.ij(tile)
    b = grid.core_bounds(tile)
    return f"tile {tile} (column {ix}, row {iy}, core x {b[0]:.3f}..{b[2]:.3f}, y {b[1]:.3f}..{b[3]:.3f})"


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
TILE_RESULT_VERSION = "tile-result-v4"
_ARRAYS = ("v", "f", "points", "normals", "rows", "cut_ids", "cut_v", "cut_f", "band_ids", "band_v", "band_f")
#: Settings of the join only: a tile's stored result is reused whatever they are.
JOIN_SETTINGS = ("weld_tol", "single_mesh")


def tile_result_path(store: Path, tile: int, cfg_dict: dict, spacing: float) -> Path:
    """Where a tile's result is kept: ``<store>/results/<settings digest>/t<tile>.npz``, keyed by the tile
    settings (all but :data:`JOIN_SETTINGS`), the spacing and :data:`TILE_RESULT_VERSION` (the store itself is
    keyed by input and grid)."""
    tile_keys = {k: v for k, v in cfg_dict.items() if k not in JOIN_SETTINGS}
    return Path(store) / "results" / _digest(TILE_RESULT_VERSION, tile_keys, float(spacing)) / f"t{tile:05d}.npz"


def _save_result(path: Path, r: dict) -> None:
    """Write a tile's result atomically (a rerun after a crash recomputes only the tiles without one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial.npz")
    meta = {k: v for k, v in r.items() if k not in _ARRAYS}
    np.savez(tmp, **{k: np.asarray(r[k]) for k in _ARRAYS}, meta=np.array(json.dumps(meta, default=_plain)))
    os.replace(tmp, path)


def _plain(o):
    return o.item() if hasattr(o, "item") else str(o)


def _load_result(path: Path) -> dict | None:
    """A stored tile result's figures (its arrays stay on disk), or None where there is no whole one."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            if not set(_ARRAYS) <= set(z.files):
                return None
            return json.loads(str(z["meta"]))
    except (OSError, ValueError, KeyError):
        return None


def _for_client(r: dict, path: Path, grid: TileGrid, cached: bool = False) -> dict:
    """What a tile task hands the client: the figures only (the mesh, its cut piece, its band and the core points
    stay in the stored result ``result``, which the join's and the outputs' tasks read)."""
    out = {k: v for k, v in r.items() if k not in _ARRAYS}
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
        return {**out, "skipped": True, "v": v0, "f": f0, **piece_arrays(v0, f0, grid, tile),
                **band_of(v0, f0, grid, spacing), "n_vertices": 0, "n_faces": 0,
                "points": np.zeros((0, 3)), "normals": np.zeros((0, 3)), "rows": np.zeros(0, dtype=np.int64),
                "area": 0.0, "invented_area": 0.0, "covered": 0, "core_kept": 0, "seconds": {}}
    ext = pts.max(0) - pts.min(0)
    depth = cfg.depth or poisson_depth(float(ext.max()) * 1.1, spacing, lo=cfg.depth_min, hi=cfg.depth_max)
    res = run(pts, cache=False, **tile_settings(cfg, depth))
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
            **piece_arrays(v, f, grid, tile), **band_of(v, f, grid, spacing),
            "n_vertices": len(v), "n_faces": len(f),
            "rows": rows[res.index[core]], "area": area, "invented_area": invented, "covered": covered,
            "doubled_share": doubled,
            "core_kept": int(core.sum()), "spacing": tile_spacing, "depth": int(depth), "seconds": secs,
            "bounds_held": [pts.min(0).tolist(), pts.max(0).tolist()], "denoised": bool(res.report.denoised),
            "orientation": res.report.orientation["method"]}


# ---------------------------------------------------------------------------------------------------------------
# the job


@dataclass
class TiledResult:
    """The tiled job's outcome: ``report`` (dict, as report.json), ``grid``, ``out`` (the run folder, or None).
    The mesh (float64, input coordinates) is ``out/mesh.ply`` when a folder was written (it is never held
    whole), else in memory: :meth:`mesh` gives it either way."""

    report: dict
    grid: TileGrid
    out: Path | None
    _mesh: tuple[np.ndarray, np.ndarray] | None = None

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (v, 3) float64 input coordinates, faces (f, 3) int64) of the joined mesh."""
        if self._mesh is not None:
            return self._mesh
        from adafit.data.io import read_ply_mesh

        if not (self.out / "mesh.ply").is_file():
            raise ValueError(f"{self.out}: expected a single mesh.ply, the run wrote the tiles' meshes only "
                             f"(tiles/*.ply; tile.single_mesh=always or --single-mesh writes one)")
        return read_ply_mesh(self.out / "mesh.ply")  # the exact file: no vertex merging


SCHEDULER_TIMEOUT_S = 10


def machine_cores() -> int:
    """The cores this process may run on (its CPU affinity): the default number of local workers."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # no sched_getaffinity on this platform
        return max(1, os.cpu_count() or 1)


def worker_memory_limit(value) -> str | int:
    """A local cluster worker's memory limit (``--worker-memory``): ``"auto"`` (Dask's: the machine's memory shared
    by the workers) or a size (``"4GB"``, ``"512MiB"``, bytes) of at least 256 MiB, as bytes. Over 95% of it the
    worker is restarted and its tile retried elsewhere (``distributed.worker.memory``)."""
    if value is None or str(value).strip().lower() == "auto":
        return "auto"
    from dask.utils import parse_bytes

    try:
        n = int(parse_bytes(value)) if isinstance(value, str) else int(value)
    except (ValueError, TypeError):
        raise ValueError(f"--worker-memory: expected auto or a size such as 4GB, got {value!r}") from None
    if n < 256 * 2**20:
        raise ValueError(f"--worker-memory: expected at least 256MiB for a worker, got {value!r}")
    return n


def _client(scheduler: str | None, workers: int | None, worker_memory="auto"):
    """A ``dask.distributed`` client: of the scheduler at ``scheduler`` or of a new local cluster."""
    from distributed import Client, LocalCluster

    memory = worker_memory_limit(worker_memory)
    if scheduler and memory != "auto":
        raise ValueError("--worker-memory: sets a local cluster's workers; those of --scheduler have their own "
                         "(dask worker --memory-limit)")

    if scheduler:
        try:
            return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s"), None
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"--scheduler {scheduler}: expected a Dask scheduler, none answered within "
                             f"{SCHEDULER_TIMEOUT_S} s ({type(exc).__name__})") from None
    import importlib.util

    # the dashboard needs bokeh (the ``dashboard`` extra): a free port on 127.0.0.1 where it is installed
    dashboard = "127.0.0.1:0" if importlib.util.find_spec("bokeh") is not None else None
    cluster = LocalCluster(n_workers=int(workers or machine_cores()), threads_per_worker=1, processes=True,
                           memory_limit=memory, dashboard_address=dashboard,
                           host="127.0.0.1", silence_logs=40)
    return Client(cluster), cluster


def dashboard_link(client) -> str | None:
    """The Dask dashboard's address of ``client``'s scheduler, where it serves one."""
    try:
        services = client.scheduler_info().get("services", {})
    except (OSError, TimeoutError):
        return None
    return client.dashboard_link if "dashboard" in services else None


def _prepare(source, cfg: TileConfig, store_root, say, *, halo: Callable[[float], float] | None = None, client=None):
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


#: What a tile task imports (the reconstruct chain, torch, Open3D): every worker imports them while the client
#: partitions, so that no worker's first tile waits for them.
TILE_MODULES = ("pipelines.reconstruct", "adafit.normals", "adafit.geometry.poisson", "open3d")


def _import_tile_modules() -> None:
    import importlib

    for name in TILE_MODULES:
        importlib.import_module(name)


@contextmanager
def job_client(scheduler: str | None, workers: int | None, client=None, say: Callable[[str], None] | None = None,
               worker_memory="auto"):
    """The ``distributed.Client`` a tiled job's tiles run on: ``client`` (left open), else one of the scheduler at
    ``scheduler`` or of a new local cluster of ``workers`` one-thread processes (None: one per core,
    :func:`machine_cores`; each with ``worker_memory``, :func:`worker_memory_limit`; closed on leaving). Each of its
    workers is given a first task that imports the tile chain (:data:`TILE_MODULES`), not waited for; the dashboard
    address is said where there is one."""
    import importlib.util

    say = say or (lambda s: None)
    own = None
    if client is None:
        client, cluster = _client(scheduler, workers, worker_memory)
        own = (client, cluster)
    try:
        from distributed import fire_and_forget

        workers_now = client.scheduler_info().get("workers", {})
        for w in workers_now:
            fire_and_forget(client.submit(_import_tile_modules, workers=[w], allow_other_workers=False, pure=False))
        # a local cluster's dashboard pages need bokeh here; a running scheduler's are its own business
        local = own is not None and own[1] is not None
        link = dashboard_link(client) if (not local or importlib.util.find_spec("bokeh") is not None) else None
        say(f"dask: {len(workers_now)} workers" +
            (f", dashboard {link}" if link else " (no dashboard: pip install 'adafit-normals[dashboard]' for one)"))
        yield client
    finally:
        if own is not None:
            own[0].close()
            if own[1] is not None:
                own[1].close()


def _duration(seconds: float) -> str:
    s = round(float(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s" if s % 60 else f"{s // 60} min"
    return f"{s // 3600} h {s % 3600 // 60} min"


def progress_bar(done: int, total: int, elapsed: float, width: int = 20) -> str:
    """``[#####               ] 25%, 30 s, about 1 min 30 s left``: ``done`` of ``total`` tiles after ``elapsed``
    seconds, the time left from the mean so far."""
    if total < 1 or not 0 <= done <= total:
        raise ValueError(f"progress_bar: expected 0 <= done <= total and total >= 1, got {done} of {total}")
    filled = int(width * done / total)
    text = f"[{'#' * filled}{' ' * (width - filled)}] {100 * done // total}%, {_duration(elapsed)}"
    if 0 < done < total:
        text += f", about {_duration(elapsed / done * (total - done))} left"
    return text


def _run_tiles(task, kind: str, grid: TileGrid, cfg: TileConfig, spacing: float, store: Path, manifest: dict,
               times: dict, say, line, client) -> dict[int, dict]:
    """Every tile with core points as a Dask task ``task(store, tile, grid, cfg, spacing)`` (keyed by ``kind``, tile
    and settings) on ``client``; progress one line per tile (``line(result)``). Returns {tile: result}; the first
    failing tile cancels the rest and is raised (named by the task)."""
    from distributed import KilledWorker

    from pipelines.survey.cluster import completed

    tiles = [t for t in range(grid.n_tiles) if manifest["core"][t] > 0]
    t0 = time.perf_counter()
    results: dict[int, dict] = {}
    futures = {client.submit(task, str(store), t, grid.to_dict(), cfg.to_dict(), spacing,
                             key=f"{kind}-{store.name}-{t}-{_digest(cfg.to_dict())}", pure=False, retries=0): t
               for t in tiles}
    for fut in completed(list(futures), times):
        t = futures[fut]
        try:
            r = fut.result()
        except (RuntimeError, KilledWorker) as exc:
            for other in futures:
                other.cancel()
            if isinstance(exc, KilledWorker):  # its workers died under it (killed, or over their memory limit)
                raise RuntimeError(f"{tile_label(grid, t)}: every worker that ran it died ({exc}); a larger "
                                   "--worker-memory or a smaller tile.budget may help") from None
            raise
        results[t] = r
        ix, iy = grid.ij(t)
        bar = progress_bar(len(results), len(tiles), time.perf_counter() - t0)
        say(f"{kind} {len(results)}/{len(tiles)} {bar} (column {ix}, row {iy}): {line(r)}")
    times["tiles"] = round(time.perf_counter() - t0, 2)
    if manifest.get("copc"):  # no partition pass: the counts are the tiles' own
        held = np.zeros(grid.n_tiles, dtype=np.int64)
        core = np.zeros(grid.n_tiles, dtype=np.int64)
        for t, r in results.items():
            held[t], core[t] = r["held"], r["core_rows_in"]
        manifest.update(held=held.tolist(), core=core.tolist(), kept_rows=int(core.sum()))
    return results


def run_tiled(source, out: str | Path | None = None, *, config: TileConfig | None = None, scheduler: str | None = None,
              workers: int | None = None, store_root: str | Path | None = None,
              progress: Callable[[str], None] | None = None, client=None, report_page: bool = True,
              worker_memory="auto") -> TiledResult:
    """Reconstruct a survey block in tiles (module notes). ``source``: a .las/.laz/.npy path, a folder, glob or list of
    LAS/LAZ files, or an (n, 3) array; ``out``: the output folder (None: nothing written, the mesh returned in
    memory); ``report_page``: write ``report.html`` too; ``scheduler``: a Dask scheduler address (else a local
    cluster of ``workers`` one-thread processes, default one per core, each limited to ``worker_memory``:
    :func:`worker_memory_limit`); ``client``: an existing ``distributed.Client`` (wins);
    ``store_root``: where tile stores live (default ``.cache/tiles``); ``progress``: called with one line per event."""
    import tempfile
    from contextlib import ExitStack

    from adafit.data.io import staged_dir

    cfg = config or TileConfig()
    say = progress or (lambda s: None)
    t_start = time.perf_counter()

    def line(r):
        return f"{r['core_kept']:,} core points, {r['n_faces']:,} faces, {r['seconds'].get('tile_total', 0.0):.1f} s"

    source = open_block(source)  # the headers checked before any worker starts
    with ExitStack() as stack:
        cl = stack.enter_context(job_client(scheduler, workers, client, say, worker_memory))
        block, grid, spacing, store, manifest, times = _prepare(source, cfg, store_root, say, client=cl)
        results = _run_tiles(process_tile, "tile", grid, cfg, spacing, store, manifest, times, say, line, cl)
        if out is None:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="adafit-tiled-")))
        else:
            tmp = stack.enter_context(staged_dir(Path(out)))
        joined = _join_and_write(cl, results, grid, cfg, spacing, tmp, times, say, block.crs_wkt,
                                 tileset=out is not None)
        single = out is None or cfg.single_mesh == "always" or (
            cfg.single_mesh == "auto" and joined.n_faces <= SINGLE_MESH_FACES)
        mem = None
        if single:
            from pipelines.survey.output import write_single_mesh

            t0 = time.perf_counter()
            parts = {t: o.part_file for t, o in joined.outputs.items()}
            if out is None:
                mem = _MeshCollector()
                write_single_mesh(tmp / "mesh.ply", parts, sink=mem)
            else:
                joined.face_ranges = write_single_mesh(tmp / "mesh.ply", parts)
            times["single_mesh"] = round(time.perf_counter() - t0, 2)
        report = _report(block, grid, cfg, spacing, manifest, results, joined, times)
        report["single_mesh"] = bool(single and out is not None)
        if out is None:
            report["wall_seconds"] = round(time.perf_counter() - t_start, 2)
            report["split"] = serial_share(times, report["wall_seconds"])
            return TiledResult(report, grid, None, mem.mesh())
        shutil.rmtree(tmp / WORK_DIR, ignore_errors=True)
        report["split"] = serial_share(times, time.perf_counter() - t_start)  # so far: report.md's
        write_tiled(tmp, joined, results, grid, report, block, report_page=report_page, progress=say)
        report["wall_seconds"] = round(time.perf_counter() - t_start, 2)
        report["split"] = serial_share(times, report["wall_seconds"])
        (tmp / "report.json").write_text(json.dumps(report, indent=1))
    return TiledResult(report, grid, Path(out))


class _MeshCollector:
    """The :class:`~adafit.data.io.PlyMeshWriter` interface, into memory (a block small enough to return)."""

    def __init__(self):
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []

    def add_vertices(self, v):
        self.v.append(np.asarray(v, dtype=np.float64))

    def add_faces(self, f):
        self.f.append(np.asarray(f, dtype=np.int64))

    def mesh(self):
        return (np.vstack(self.v) if self.v else np.zeros((0, 3)),
                np.vstack(self.f) if self.f else np.zeros((0, 3), dtype=np.int64))


#: Faces of the report page's mesh (each tile's mesh decimated to its share by vertex clustering).
PAGE_FACES = 500_000
#: Core points shown on the report page, spread over the tiles.
PAGE_POINTS = 200_000
#: The staging folder's scratch: the cut tasks' files and the tiles' keyed meshes (removed before the run folder
#: is moved into place).
WORK_DIR = ".work"


@dataclass
class Joined:
    """What the join's and the outputs' tasks measured: the mesh's sizes and area, the seam figures, each tile's
    :class:`~pipelines.survey.output.TileOutput`, the page's decimated mesh (input coordinates) and, where a single
    ``mesh.ply`` was written, each tile's faces' place in it."""

    n_vertices: int
    n_faces: int
    area: float
    seams: object
    seam: dict
    outputs: dict
    page_mesh: tuple
    page_how: str
    face_ranges: dict


def _join_and_write(client, results: dict, grid: TileGrid, cfg: TileConfig, spacing: float, tmp: Path, times: dict,
                    say, crs_wkt: str | None = None, tileset: bool = True) -> Joined:
    """The join and the tiles' outputs as tasks (:mod:`pipelines.survey.join`, :mod:`pipelines.survey.output`):
    one cut task per pair of columns reading its tiles' cut pieces from the store, then one task per tile writing
    its final mesh and points into ``tmp/tiles`` and measuring its part of the seam band. The client submits them and
    adds up small figures. With ``tileset``, each tile task also writes its 3D Tiles leaf and the parents are tasks
    of their own (each reads its four children's decimated meshes); the client writes ``3dtiles/tileset.json``."""
    from distributed import KilledWorker

    from pipelines.survey.cluster import completed
    from pipelines.survey.join import cut_task, cut_tasks, seam_figures, task_columns
    from pipelines.survey.output import write_tile_output

    t0 = time.perf_counter()
    done = {t: r for t, r in results.items() if not r["skipped"] and r["n_faces"]}
    work = tmp / WORK_DIR
    (work / "cuts").mkdir(parents=True, exist_ok=True)
    gd = grid.to_dict()
    tol = cfg.weld_tol * spacing
    cut_futs = {}
    for k in cut_tasks(grid):
        cols = task_columns(grid, k)
        mine = {t: r["result"] for t, r in done.items() if grid.ij(t)[0] in cols}
        cut_futs[k] = client.submit(cut_task, mine, gd, k, tol, spacing, str(work / "cuts" / f"cut{k:05d}.npz"),
                                    key=f"cut-{tmp.name}-{k}", pure=False)
    total_area = sum(r["area"] for r in done.values()) or 1.0
    voxel = float(np.sqrt(2.0 * total_area / PAGE_FACES) * 1.1)
    page_faces = PAGE_FACES // max(len(done), 1)
    page_points = max(1, PAGE_POINTS // max(len(done), 1))
    lod_voxel = None
    if tileset and done:
        # the level-1 voxel from the tile with the median face count (its area and faces: no mesh read here)
        med = sorted(done.values(), key=lambda r: r["n_faces"])[len(done) // 2]
        lod_voxel = float(np.sqrt(8.0 * med["area"] / med["n_faces"])) if med["area"] > 0 else spacing
    out_futs = {}
    leaf_futs = {}
    for t in done:
        ix, iy = grid.ij(t)
        around = {j * grid.nx + i: done[j * grid.nx + i]["result"] for j in range(iy - 1, iy + 2)
                  for i in range(ix - 1, ix + 2)
                  if 0 <= i < grid.nx and 0 <= j < grid.ny and (i, j) != (ix, iy) and j * grid.nx + i in done}
        out_futs[client.submit(write_tile_output, t, done[t]["result"], cut_futs, around, gd, spacing, str(tmp),
                               str(work / "parts"), voxel, page_faces, page_points, lod_voxel,
                               key=f"tile-output-{tmp.name}-{t}", pure=False)] = t
    for fut, t in out_futs.items():
        leaf_futs[grid.ij(t)] = fut
    root_fut = _submit_tileset(client, leaf_futs, grid, tmp, work, lod_voxel) if lod_voxel is not None else None
    outputs = {}
    try:
        for fut in completed(list(out_futs), times):
            t = out_futs[fut]
            outputs[t] = fut.result()
            if len(outputs) % max(1, len(done) // 10) == 0 or len(outputs) == len(done):
                say(f"outputs {len(outputs)}/{len(done)}: {tile_label(grid, t)} written")
    except (RuntimeError, KilledWorker) as exc:
        for other in list(out_futs) + list(cut_futs.values()):
            other.cancel()
        if isinstance(exc, KilledWorker):
            raise RuntimeError(f"the join: every worker that ran a task died ({exc})") from None
        raise
    figs = [cut_futs[k].result()[1] for k in cut_futs]  # finished: every output task waited for them
    if root_fut is not None:
        from pipelines.survey.tileset import write_root

        for fut in completed([root_fut], times):
            root = fut.result()
        write_root(tmp / TILESET_DIR, root[0], crs_wkt)
        say(f"3D Tiles: {TILESET_DIR}/tileset.json ({len(out_futs)} leaves)")
    seams = seam_figures(figs, grid, spacing)
    band = sum(o.seam_band_area for o in outputs.values())
    doubled = sum(o.seam_doubled_area for o in outputs.values())
    seam = {"seam_band_area": band, "doubled_share": doubled / band if band > 0 else 0.0, "doubled_area": doubled}
    pv = [o.page[0] for o in outputs.values()]
    pf, n = [], 0
    for o in outputs.values():
        pf.append(o.page[1] + n)
        n += len(o.page[0])
    decimated = any(o.faces > page_faces for o in outputs.values())
    how = (f"vertex clustering of each tile (voxel {voxel:.4g})" if decimated else "each tile's mesh")
    times["join"] = round(time.perf_counter() - t0, 2)
    say(f"join: {sum(o.faces for o in outputs.values()):,} faces in {len(outputs)} tiles; open on the cuts "
        f"{seams.open_length:.2f} of {seams.cut_length:.2f}")
    return Joined(sum(o.vertices for o in outputs.values()), sum(o.faces for o in outputs.values()),
                  sum(o.area for o in outputs.values()), seams, seam, outputs,
                  (np.vstack(pv) if pv else np.zeros((0, 3)), np.vstack(pf) if pf else np.zeros((0, 3), np.int64)),
                  how, {})


def _submit_tileset(client, leaves: dict, grid: TileGrid, tmp: Path, work: Path, voxel: float):
    """The tileset's parents as tasks, level by level up to one root (each on its up to four children's futures,
    :func:`pipelines.survey.output.tileset_parent`): the root's future."""
    from pipelines.survey.output import tileset_parent

    level, nodes = 0, dict(leaves)
    nx, ny = grid.nx, grid.ny
    while level == 0 or len(nodes) > 1:
        level += 1
        nx, ny = -(-nx // 2), -(-ny // 2)
        up = {}
        for i in range(nx):
            for j in range(ny):
                kids = [nodes[(2 * i + a, 2 * j + b)] for b in (0, 1) for a in (0, 1) if (2 * i + a, 2 * j + b) in nodes]
                if kids:
                    up[(i, j)] = client.submit(tileset_parent, str(tmp), str(work), level, i, j, kids, voxel,
                                               key=f"tileset-{tmp.name}-L{level}-{i}-{j}", pure=False)
        nodes = up
    return next(iter(nodes.values()))


def _report(block, grid, cfg, spacing, manifest, results, joined: Joined, times) -> dict:
    done = [r for r in results.values() if not r["skipped"]]
    tot_area = sum(r["area"] for r in done)
    stage_sum: dict[str, float] = {}
    for r in done:
        for k, s in r["seconds"].items():
            stage_sum[k] = round(stage_sum.get(k, 0.0) + s, 2)
    kept = sum(r["core_kept"] for r in done)
    seams = joined.seams
    return {
        "shape": block.name, "input_rows": block.count, "kept_rows": manifest["kept_rows"],
        "points_reconstructed": kept, "spacing": spacing, "crs_wkt": block.crs_wkt,
        "grid": grid.to_dict(), "tiles": len(results), "tiles_skipped": sum(r["skipped"] for r in results.values()),
        "tiles_cached": sum(bool(r.get("cached")) for r in results.values()),
        "halo_copies": int(sum(manifest["held"]) - sum(manifest["core"])),
        "config": cfg.to_dict(), "pipeline_settings": tile_settings(cfg, 0),
        "invented_area": (sum(r["invented_area"] * r["area"] for r in done) / tot_area) if tot_area else 0.0,
        "data_coverage": (sum(r["covered"] for r in done) / kept) if kept else 0.0,
        "seams": {**seams._asdict(), "open_share_of_cut_line": seams.open_length / seams.cut_line_length
                  if seams.cut_line_length else 0.0, **joined.seam},
        "mesh": {"vertices": joined.n_vertices, "faces": joined.n_faces, "area": joined.area},
        "stage_seconds": times, "tile_stage_seconds_sum": stage_sum,
        "depths": sorted({r["depth"] for r in done}),
        "doubled_share": (sum(r["doubled_share"] * r["area"] for r in done) / tot_area) if tot_area else 0.0,
    }


def write_tiled(tmp: Path, joined: Joined, results, grid: TileGrid, report: dict, block: BlockInput, *,
                report_page: bool = True, progress: Callable[[str], None] | None = None) -> None:
    """Write the rest of the run folder into the staging folder ``tmp`` (the tiles' files are already there, and
    ``mesh.ply`` where one was written): ``tiles.json``, ``report.md`` and, with ``report_page``, ``report.html``
    (the mesh in 3D coloured by height, decimated per tile, a sample of the core points and the tile grid, each
    tile's figures on hover). From the tasks' small figures: nothing here reads the block."""
    from pipelines.survey.output import tile_name

    t0 = time.perf_counter()
    tiles = []
    for t in sorted(results):
        r = results[t]
        ix, iy = grid.ij(t)
        name = tile_name(grid, t)
        entry = {"tile": t, "column": ix, "row": iy, "core_bounds": list(grid.core_bounds(t)),
                 "held_points": r["held"], "core_rows": r["core_rows_in"], "core_points_kept": r["core_kept"],
                 "faces": r["n_faces"], "skipped": r["skipped"], "crs_wkt": block.crs_wkt}
        if not r["skipped"]:
            entry.update({"depth": r["depth"], "spacing": r["spacing"], "held_bounds": r["bounds_held"],
                          "invented_area": r["invented_area"], "coverage": r["covered"] / max(r["core_kept"], 1),
                          "seconds": r["seconds"]})
        o = joined.outputs.get(t)
        if o is not None:
            entry.update({"faces": o.faces, "strip_faces": o.strip_faces, "mesh": f"tiles/{name}.ply",
                          "points": f"tiles/{name}_points.ply"})
            if t in joined.face_ranges:
                entry["faces_in_mesh_ply"] = list(joined.face_ranges[t])
        tiles.append(entry)
    (tmp / "tiles.json").write_text(json.dumps({"grid": grid.to_dict(), "crs_wkt": block.crs_wkt, "tiles": tiles},
                                               indent=1))
    report["stage_seconds"]["write"] = round(time.perf_counter() - t0, 2)
    if report_page:
        from pipelines.report_page import tiles_from_json, write_report_page

        t1 = time.perf_counter()
        pv, pf = joined.page_mesh
        z = pv[:, 2] - (pv[:, 2].min() if len(pv) else 0.0)
        sample = [o.sample for o in joined.outputs.values() if len(o.sample)]
        figures = {k: report[k] for k in ("input_rows", "kept_rows", "points_reconstructed", "spacing", "invented_area",
                                          "data_coverage", "doubled_share") if k in report}
        links = (["mesh.ply"] if report.get("single_mesh") else []) + ["tiles.json", "report.json", "report.md"]
        write_report_page(tmp, title=f"Tiled reconstruction of {report.get('shape', tmp.name)}", mesh_vertices=pv,
                          mesh_faces=pf, mesh_values=z, value_label="height above the lowest vertex",
                          value_unit="m", points=np.concatenate(sample) if sample else None,
                          figures={**figures, "seams": report.get("seams", {})}, stage_seconds=report["stage_seconds"],
                          links=links, tiles=tiles_from_json({"tiles": tiles}), shown_of=(joined.n_faces, joined.page_how))
        report["stage_seconds"]["report_page"] = round(time.perf_counter() - t1, 2)
    (tmp / "report.md").write_text("\n".join(report_markdown(report)))


def summary_line(res: TiledResult) -> str:
    """The command lines' one line on a tiled reconstruction."""
    r = res.report
    return (f"{r['shape']}: {r['tiles']} tiles, every point ({r['points_reconstructed']:,}); invented area "
            f"{100 * r['invented_area']:.2f}%, data coverage {100 * r['data_coverage']:.2f}%, open on the cuts "
            f"{100 * r['seams']['open_share']:.2f}%; wrote {res.out}")


def report_markdown(r: dict) -> list[str]:
    g, s = r["grid"], r["seams"]
    times = ", ".join(f"{k} {v:.1f} s" for k, v in r["stage_seconds"].items())
    per_tile = ", ".join(f"{k} {v:.1f} s" for k, v in r["tile_stage_seconds_sum"].items())
    return [f"# Tiled reconstruction of {r['shape']}", "",
            f"{r['input_rows']:,} input rows, {r['kept_rows']:,} kept by class, {r['points_reconstructed']:,} reconstructed "
            f"(every point, no thinning; spacing {r['spacing']:.4g}).", "",
            f"Grid {g['nx']} x {g['ny']} tiles of {g['size']:.2f}, halo {g['halo']:.2f} ({r['halo_copies']:,} halo copies); "
            f"Poisson depths {r['depths']}.", "",
            f"Invented area **{100 * r['invented_area']:.3f}%**, data coverage **{100 * r['data_coverage']:.3f}%**.", "",
            f"Seams: interior cuts {s['cut_line_length']:.1f} long (xy), the mesh's section with them {s['cut_length']:.1f}; "
            f"boundary edges left on them {s['open_length']:.2f} ({100 * s['open_share']:.3f}% of the section, "
            f"{100 * s['open_share_of_cut_line']:.3f}% of the cut length); the zipper added {s['strip_faces']:,} faces "
            f"({s['strip_area']:.2f} of area, widest gap closed {s['rung_max']:.3f}), largest vertex move "
            f"{s['moved_max']:.3f}. Doubled area (another sheet within {DOUBLED_SPACINGS} spacing): "
            f"{100 * s['doubled_share']:.4f}% of the band within one spacing of the cuts, "
            f"{100 * r['doubled_share']:.4f}% of the whole mesh.", "",
            f"{r['mesh']['faces']:,} faces. Time: {times}. Summed over tiles: {per_tile}.", "",
            *split_lines(r)]


def split_lines(r: dict) -> list[str]:
    """The report's line on the client/worker split (:func:`pipelines.survey.cluster.serial_share`), if measured."""
    sp = r.get("split")
    if not sp:
        return []
    return [f"Client/worker split: the client's own work {sp['client_seconds']:.1f} s (headers, plan, merging counts, "
            f"the join, writing), waiting on tasks {sp['waiting_on_tasks_seconds']:.1f} s: serial share "
            f"{100 * sp['serial_share']:.1f}%.", ""]


# ---------------------------------------------------------------------------------------------------------------
# command line


def main(argv: list[str] | None = None) -> int:
    return _main(argv)


def _cli():
    from adafit.cli import cli_main, make_parser

    @cli_main
    def entry(argv=None):
        ap = make_parser("python -m pipelines.tiled", __doc__, script="python -m pipelines.tiled", examples=[
            "python -m pipelines.tiled --shape block.laz --out out/block",
            "python -m pipelines.tiled --shape block.laz --out out/block --workers 4 --set budget=100000",
            "python -m pipelines.tiled --shape block.laz --out out/block --scheduler tcp://127.0.0.1:8786",
        ])
        ap.add_argument("--shape", required=True, nargs="+",
                        help="a .las, .laz or .npy (n, 3) file, a folder of LAS/LAZ files, a quoted glob or several files")
        ap.add_argument("--out", type=Path, required=True, help="output folder")
        ap.add_argument("--workers", type=int, default=None,
                        help="local cluster workers, one thread each (default: one per core of this machine)")
        ap.add_argument("--worker-memory", default="auto",
                        help="each local worker's memory limit, e.g. 4GB (default auto: the machine's shared by the workers)")
        ap.add_argument("--scheduler", default=None, help="address of a running Dask scheduler, e.g. tcp://127.0.0.1:8786")
        ap.add_argument("--store", type=Path, default=None, help="folder of tile stores (default .cache/tiles)")
        ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="tile settings, e.g. budget=100000 normals=pca")
        ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
        ap.add_argument("--no-report-page", action="store_true", help="do not write report.html")
        ap.add_argument("--denoise", action="store_true",
                        help="denoise instead (pipelines.tiled_denoise): denoised.las/.laz of every point, no mesh")
        args = ap.parse_args(argv)
        from pipelines.cli import check_out_dir, shape_input

        args.shape, surveys, shape = shape_input(args.shape)
        check_out_dir(args.out, surveys or [shape])  # an unwritable or wrong --out ends here, before any work
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers: expected at least 1, got {args.workers}")
        worker_memory_limit(args.worker_memory)
        raw = TileConfig().to_dict()
        from adafit.settings import apply_assignments

        cfg = TileConfig.from_dict(apply_assignments(raw, [a.removeprefix("tile.") for a in args.set]))
        say = None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
        if args.denoise:
            from pipelines.tiled_denoise import run_tiled_denoise as runner
            from pipelines.tiled_denoise import summary_line as line
        else:
            runner, line = run_tiled, summary_line
        res = runner(surveys or args.shape, args.out, config=cfg, scheduler=args.scheduler, workers=args.workers,
                     store_root=args.store, progress=say, report_page=not args.no_report_page,
                     worker_memory=args.worker_memory)
        print(line(res))
        return 0

    return entry


def _main(argv):
    return _cli()(argv)


if __name__ == "__main__":
    sys.exit(main())
