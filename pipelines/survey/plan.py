"""The plan of a survey block: its inputs (:class:`BlockInput`: one file, a folder, a glob, a list, an array), the
class filter, the spacing from every kept point inside five small xy windows (:func:`sample_spacing`, the same in any
point order: read by point ranges, or by bounds from COPC files)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipelines.cache import fingerprint

MIN_TILE_POINTS = 64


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
        return BlockInput("array", fin.min(0), fin.max(0), len(arr), None, {"array": fingerprint(arr)}, array=arr)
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
