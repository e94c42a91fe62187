"""Survey inputs as delivered: one LAS/LAZ/COPC file, a folder of them, a glob or a list, read by point ranges.

The client reads headers only (:func:`survey_files`: bounds, counts, scales, offsets, CRS, each checked before the
plan trusts it); the points are read by workers, a range at a time (:func:`read_piece`, laspy's seek: LAZ files
are read from the chunk holding the range's first point), so that no process reads every point of the survey.
Rows are numbered across the files in the order :func:`resolve_inputs` gives (sorted paths): a file's rows start at
the sum of the earlier files' counts.
"""

from __future__ import annotations

import glob
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

#: What a survey file's name ends with (lower case).
SURVEY_SUFFIXES = (".las", ".laz")  # a COPC file is a .laz (often .copc.laz)
GLOB_CHARS = set("*?[")


def _is_survey(path: Path) -> bool:
    return path.name.lower().endswith(SURVEY_SUFFIXES)


def resolve_inputs(spec) -> list[Path] | None:
    """The survey files ``spec`` names when it names several or a set: a folder (its ``*.las``/``*.laz``, not
    recursive), a glob, or a list of paths (two or more). None for one plain path (the jobs' one-file route).

    Raises ``ValueError`` naming the value for a folder without LAS/LAZ files, a glob that matches none, or a list
    entry that is not an existing LAS/LAZ file.
    """
    items = [spec] if isinstance(spec, (str, os.PathLike)) else list(spec)
    if len(items) == 1:
        s = str(items[0])
        if Path(s).is_dir():
            found = sorted(p for p in Path(s).iterdir() if p.is_file() and _is_survey(p))
            if not found:
                raise ValueError(f"--shape {s}: expected a folder holding .las or .laz files, got none there")
            return found
        if GLOB_CHARS & set(s) and not Path(s).exists():
            found = sorted(Path(p) for p in glob.glob(s) if Path(p).is_file() and _is_survey(Path(p)))
            if not found:
                raise ValueError(f"--shape {s}: expected a glob matching .las or .laz files, it matches none")
            return found
        return None
    paths = [Path(str(p)) for p in items]
    for p in paths:
        if not (p.is_file() and _is_survey(p)):
            why = "not a .las or .laz file" if p.is_file() else "no such file"
            raise ValueError(f"--shape {p}: expected a list of existing .las or .laz files, this one is {why}")
    if len({p.resolve() for p in paths}) != len(paths):
        raise ValueError("--shape: expected each survey file once, got a file twice in the list")
    return sorted(paths)


@dataclass(frozen=True)
class SurveyFile:
    """One survey file's header, as the plan uses it (laspy's ``LasHeader`` fields, checked).

    path, count (points), first_row (its rows' number in the survey), lo / hi (3,) bounds, scales / offsets (3,),
    point_format (id), crs_wkt (None without a CRS), size and mtime_ns (its identity: a changed file is a new input),
    copc (a COPC file: its octree lets a task read a region by bounds, :mod:`pipelines.survey.copc`)
    """

    path: Path
    count: int
    first_row: int
    lo: tuple
    hi: tuple
    scales: tuple
    offsets: tuple
    point_format: int
    crs_wkt: str | None
    size: int
    mtime_ns: int
    copc: bool = False

    def to_dict(self) -> dict:
        d = asdict(self)
        d["path"] = str(self.path)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SurveyFile:
        return cls(**{**d, "path": Path(d["path"])})

    @property
    def identity(self) -> dict:
        return {"path": str(self.path.resolve()), "size": self.size, "mtime_ns": self.mtime_ns}


def read_header(path: Path, first_row: int = 0) -> SurveyFile:
    """The checked header of a LAS/LAZ file. Raises ``ValueError`` naming the file and the field for a header the
    plan cannot trust: non-positive or non-finite scales, non-finite offsets, a negative count, non-finite or
    inverted bounds, or bounds outside what its scales and offsets can store."""
    import laspy

    from adafit.data.survey import _crs_wkt

    path = Path(path)
    try:
        st = path.stat()
        with laspy.open(path) as reader:
            h = reader.header
            scales = np.asarray(h.scales, dtype=np.float64)
            offsets = np.asarray(h.offsets, dtype=np.float64)
            lo, hi = np.asarray(h.mins, dtype=np.float64), np.asarray(h.maxs, dtype=np.float64)
            count, fmt, crs = int(h.point_count), int(h.point_format.id), _crs_wkt(h)
    except (laspy.errors.LaspyException, OSError) as exc:
        raise ValueError(f"{path}: expected a LAS/LAZ file laspy can read, got {type(exc).__name__}: {exc}") from exc
    if not (np.isfinite(scales).all() and (scales > 0).all()):
        raise ValueError(f"{path}: expected positive finite scales in the header, got {scales.tolist()}")
    if not np.isfinite(offsets).all():
        raise ValueError(f"{path}: expected finite offsets in the header, got {offsets.tolist()}")
    if count < 0:
        raise ValueError(f"{path}: expected a point count >= 0 in the header, got {count}")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi >= lo).all()):
        raise ValueError(f"{path}: expected finite header bounds with min <= max, got {lo.tolist()} .. {hi.tolist()}")
    limit = scales * 2.0**31  # a stored coordinate is offset + scale * int32
    if ((np.abs(lo - offsets) > limit) | (np.abs(hi - offsets) > limit)).any():
        raise ValueError(f"{path}: expected header bounds its scales and offsets can store, got {lo.tolist()} .. "
                         f"{hi.tolist()} with scales {scales.tolist()} and offsets {offsets.tolist()}")
    from pipelines.survey.copc import is_copc

    return SurveyFile(path, count, int(first_row), tuple(lo.tolist()), tuple(hi.tolist()), tuple(scales.tolist()),
                      tuple(offsets.tolist()), fmt, crs, int(st.st_size), int(st.st_mtime_ns), bool(is_copc(path)))


def check_unchanged(f: SurveyFile) -> None:
    """Raise ``ValueError`` when ``f`` is no longer the file the plan read (its size or modification time changed)."""
    st = f.path.stat()
    if (st.st_size, st.st_mtime_ns) != (f.size, f.mtime_ns):
        raise ValueError(f"{f.path}: changed since the plan read its header (size or modification time); run again")


def survey_files(paths: list[Path]) -> tuple[SurveyFile, ...]:
    """The checked headers of ``paths``, rows numbered across them; raises ``ValueError`` naming the first file whose
    CRS differs from the first file's (a file without a CRS among files with one counts as different)."""
    files, row = [], 0
    for p in paths:
        f = read_header(p, row)
        files.append(f)
        row += f.count
    for f in files[1:]:
        if f.crs_wkt != files[0].crs_wkt:
            got = "no CRS" if f.crs_wkt is None else f"another CRS ({f.crs_wkt[:60]}...)"
            raise ValueError(f"--shape: expected survey files sharing one CRS, {f.path.name} has {got} than "
                             f"{files[0].path.name}")
    return tuple(files)


@dataclass(frozen=True)
class Piece:
    """A range of one file's points that one task reads: ``file`` (index), ``start`` and ``count`` (its rows)."""

    file: int
    start: int
    count: int


def file_pieces(files: tuple[SurveyFile, ...], size: int) -> list[Piece]:
    """Every file cut into ranges of at most ``size`` points."""
    if size < 1:
        raise ValueError(f"file_pieces: expected a positive piece size, got {size}")
    return [Piece(i, s, min(size, f.count - s)) for i, f in enumerate(files) for s in range(0, f.count, size)]


def read_piece(f: SurveyFile, start: int, count: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (m, 3) float64, ASPRS classes (m,) uint8 or None) of the rows ``start``..``start + count`` of ``f``.
    Raises ``ValueError`` when the file is no longer the one planned (its size or modification time changed), or
    holds fewer points than its header said."""
    import laspy

    check_unchanged(f)
    with laspy.open(f.path) as reader:
        reader.seek(start)
        chunk = reader.read_points(count)
    if len(chunk) != count:
        raise ValueError(f"{f.path}: expected {count} points from row {start} as its header says, got {len(chunk)}")
    p = np.empty((count, 3))
    for j, axis in enumerate("XYZ"):
        p[:, j] = np.asarray(chunk.array[axis]) * f.scales[j] + f.offsets[j]
    cls = np.asarray(chunk.classification).astype(np.uint8) if "classification" in chunk.point_format.dimension_names \
        else None
    return p, cls
