"""Survey formats: LAS/LAZ/COPC and E57 in, LAS/LAZ out, every point attribute kept.

Survey users' files carry far more than x, y, z: classification, intensity, returns, GPS time, RGB,
extra bytes, a coordinate reference system, and coordinates stored as scaled integers around an
offset (UTM-sized values are the norm). This module reads all of it into a :class:`SurveyCloud` and
writes it back after the points were filtered, re-ordered or moved, so that a pipeline can work on
``cloud.points`` and hand every other attribute through untouched.

Reading
    :func:`read_las` (LAS 1.0-1.4, LAZ through the lazrs backend, COPC read as plain LAZ),
    :func:`read_e57` (every scan, each moved into world coordinates by its pose), and
    :func:`read_survey`, which dispatches on the suffix (:data:`SURVEY_SUFFIXES`).
Writing
    :func:`write_las` writes LAS or LAZ (by suffix) with the source's point format, version, scale,
    offset and VLRs; optional normals go into float32 extra bytes ``NormalX``/``NormalY``/``NormalZ``
    (the names PDAL's ``filters.normal`` uses).
Classes
    :data:`ASPRS_CLASSES`, :func:`parse_classes` and :func:`class_filter` (the ``classes`` setting:
    by default every class except the noise classes 7 and 18).

Every boundary check raises ``ValueError`` naming the file and what was expected against what came.
laspy, lazrs and pye57 are imported inside the functions, so importing this module is cheap.

Decisions worth knowing

- **CRS**: ``crs_wkt`` is the text of the OGC WKT VLR/EVLR (``LASF_Projection``, record 2112) when the
  file has one. A file with only GeoTIFF keys gets its WKT through ``header.parse_crs()`` when pyproj
  is installed; without pyproj ``crs_wkt`` stays None. Either way the GeoTIFF/WKT VLRs themselves are
  kept in ``header`` and written back unchanged, so no CRS is lost on a round trip.
- **Colours**: LAS stores RGB as 16-bit. Many files (PDAL's autzen among them) hold 8-bit values in
  those fields; when no channel exceeds 255 the values are taken as 8-bit, otherwise the top 8 bits
  are kept (``value >> 8``).
- **Extra bytes** are kept raw (their stored integer or float type); a scaled extra dimension's scale
  and offset stay in the header's ExtraBytes VLR, so writing reproduces the stored values exactly.
- **Size checks before allocating**: an uncompressed file must hold
  ``offset_to_point_data + count * point_record_length`` bytes. A compressed file must not claim
  more than :data:`LAZ_MAX_POINTS_PER_BYTE` (100) points per byte of point data: LAZ reaches about
  10-20x on real lidar (2-4 bytes a point), so 100 points a byte (0.08 bits a point) is far beyond
  any real file while still stopping a corrupt count from allocating terabytes.
- **Bounds check**: points outside the header's bounding box by more than one scale step raise
  (``check_bounds=True``): this catches a corrupt LAZ chunk that decodes to garbage without an
  error. Files whose header bounds are stale can be read with ``check_bounds=False``; a header
  with all-zero bounds is taken as "bounds unknown" and not checked.
- **E57**: rows whose ``cartesianInvalidState`` (or ``sphericalInvalidState``) is not 0 are dropped
  and counted in ``invalid_rows``. Spherical scans are converted to cartesian (pye57's convention).
  Colours are scaled from the file's colour limits to 0-255; intensity is kept as the file's float
  (``dims["intensity"]``, float32); row and column indices as ``row_index``/``column_index``
  (uint32); ``timeStamp`` as ``time_stamp`` (float64) when present.
"""

from __future__ import annotations

import contextlib
import os
import re
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Iterable, Iterator

__all__ = [
    "ASPRS_CLASSES",
    "LAZ_MAX_POINTS_PER_BYTE",
    "NOISE_CLASSES",
    "SURVEY_SUFFIXES",
    "VEGETATION_CLASSES",
    "WIRE_CLASSES",
    "SurveyCloud",
    "class_filter",
    "parse_classes",
    "read_e57",
    "read_las",
    "read_survey",
    "rewrite_las",
    "survey_suffix",
    "write_las",
]

#: File suffixes the survey readers take (``.copc.laz`` is read as LAZ).
SURVEY_SUFFIXES: tuple[str, ...] = (".las", ".laz", ".copc.laz", ".e57")

#: ASPRS LAS 1.4 (R15) standard point classes, name -> code.
ASPRS_CLASSES: dict[str, int] = {
    "never_classified": 0,
    "unclassified": 1,
    "ground": 2,
    "low_vegetation": 3,
    "medium_vegetation": 4,
    "high_vegetation": 5,
    "building": 6,
    "low_noise": 7,
    "water": 9,
    "rail": 10,
    "road_surface": 11,
    "wire_guard": 13,
    "wire_conductor": 14,
    "transmission_tower": 15,
    "bridge_deck": 17,
    "high_noise": 18,
}

#: Classes dropped by default (low noise 7, high noise 18).
NOISE_CLASSES: tuple[int, ...] = (7, 18)
#: ASPRS vegetation (low, medium, high): returns from inside crowns and bushes, never denoised by default.
VEGETATION_CLASSES: tuple[int, ...] = (3, 4, 5)
#: ASPRS wires and towers (guard, conductor, transmission tower): lines and lattices, no surface to denoise against.
WIRE_CLASSES: tuple[int, ...] = (13, 14, 15)

#: Upper bound on points per byte of compressed point data accepted from a LAZ header (see module notes).
LAZ_MAX_POINTS_PER_BYTE = 100

_XYZ = ("X", "Y", "Z")
_NORMAL_DIMS = ("NormalX", "NormalY", "NormalZ")
_RGB = ("red", "green", "blue")


@dataclass(frozen=True, eq=False)
class SurveyCloud:
    """A survey point cloud with every attribute its file holds.

    Attributes
    ----------
    points : (n, 3) float64
        Coordinates with the file's scale and offset applied (``X * scale + offset``, as laspy
        computes them); for E57, world coordinates (each scan moved by its pose).
    dims : dict of str -> (n,) or (n, k) ndarray
        Every other point dimension, named as laspy names them (``intensity``, ``return_number``,
        ``number_of_returns``, ``classification``, ``scan_angle_rank`` or ``scan_angle``, ``gps_time``,
        ``red``/``green``/``blue``, ``point_source_id``, ``user_data``, extra bytes ...), each in its
        native dtype. E57: ``intensity`` (float32), ``row_index``/``column_index`` (uint32),
        ``time_stamp`` (float64) where the file has them.
    colors : (n, 3) uint8 or None
        RGB scaled to 8 bits (see the module notes), None when the file has no colour.
    viewpoint : (n, 3) float64 or None
        Per-point sensor position (E57: the translation of the point's scan pose); None for LAS.
    crs_wkt : str or None
        The coordinate reference system as WKT (see the module notes), None when unknown.
    header : laspy.LasHeader or None
        The source header (point format, version, scales, offsets, VLRs, EVLRs); None for E57.
    invalid_rows : int
        E57 rows flagged invalid and dropped (0 for LAS).
    format : str
        ``'las'``, ``'laz'``, ``'copc'`` or ``'e57'`` (from the file's content, not its name).
    path : str or None
        The file the cloud was read from (for messages).
    """

    points: np.ndarray
    dims: dict[str, np.ndarray]
    colors: np.ndarray | None
    viewpoint: np.ndarray | None
    crs_wkt: str | None
    header: Any
    invalid_rows: int
    format: str
    path: str | None = None

    def __len__(self) -> int:
        return int(self.points.shape[0])


# --------------------------------------------------------------------------------------------------
# suffixes and dispatch


def survey_suffix(path: str | os.PathLike) -> str | None:
    """The survey suffix of ``path`` (lower case, ``'.copc.laz'`` before ``'.laz'``), or None."""
    name = Path(path).name.lower()
    for suf in sorted(SURVEY_SUFFIXES, key=len, reverse=True):
        if name.endswith(suf):
            return suf
    return None


def read_survey(path: str | os.PathLike, **kwargs: Any) -> SurveyCloud:
    """Read a survey file, dispatching on its suffix.

    Parameters
    ----------
    path : path-like
        A ``.las``, ``.laz``, ``.copc.laz`` (-> :func:`read_las`) or ``.e57`` (-> :func:`read_e57`) file.
    **kwargs
        Passed to the reader (e.g. ``chunk_size``, ``check_bounds``).

    Returns
    -------
    SurveyCloud
    """
    suf = survey_suffix(path)
    if suf is None:
        raise ValueError(f"{path}: expected a survey file ({', '.join(SURVEY_SUFFIXES)}), got suffix {Path(path).suffix!r}")
    if suf == ".e57":
        return read_e57(path, **kwargs)
    return read_las(path, **kwargs)


# --------------------------------------------------------------------------------------------------
# LAS / LAZ / COPC


def _las_errors() -> tuple[type[BaseException], ...]:
    """Exception types laspy and lazrs raise on bad files (numpy's ValueError on short buffers included)."""
    import laspy

    errors: list[type[BaseException]] = [laspy.errors.LaspyException, OSError, EOFError]
    try:
        import lazrs

        errors.append(lazrs.LazrsError)
    except ImportError:  # lazrs is a dependency, but laspy can run without it on LAS
        pass
    return tuple(errors)


def _crs_wkt(header: Any) -> str | None:
    """WKT of the header's CRS: the WKT (E)VLR text, else the GeoTIFF keys' CRS (laspy's ``parse_crs``, through
    pyproj), else None."""
    from laspy.vlrs.known import GeoKeyDirectoryVlr, WktCoordinateSystemVlr

    records = list(header.vlrs) + list(header.evlrs or [])
    for rec in records:
        if isinstance(rec, WktCoordinateSystemVlr) and rec.string.strip():
            return rec.string.strip()
    if any(isinstance(rec, GeoKeyDirectoryVlr) for rec in records):
        import pyproj

        try:
            crs = header.parse_crs()
        except pyproj.exceptions.CRSError:
            return None  # keys pyproj cannot resolve (a user-defined CRS): the file has no CRS we can state
        return None if crs is None else crs.to_wkt()
    return None


def _las_content_format(header: Any) -> str:
    if any(getattr(v, "user_id", "") == "copc" for v in header.vlrs):
        return "copc"
    return "laz" if header.are_points_compressed else "las"


def _check_las_size(path: Path, header: Any, file_size: int) -> None:
    """Check the header's point count against what the file can hold (before anything is allocated)."""
    n = int(header.point_count)
    rec = int(header.point_format.size)
    start = int(header.offset_to_point_data)
    if n == 0:
        raise ValueError(f"{path}: expected at least one point record, the header says 0")
    if start > file_size:
        raise ValueError(f"{path}: expected point data at byte {start} (header), the file has {file_size} bytes")
    if header.are_points_compressed:
        room = file_size - start
        bound = LAZ_MAX_POINTS_PER_BYTE * room
        if n > bound:
            raise ValueError(
                f"{path}: expected at most {bound} point records in {room} bytes of compressed point data "
                f"({LAZ_MAX_POINTS_PER_BYTE} a byte), the header says {n}"
            )
    else:
        holds = (file_size - start) // rec
        if start + n * rec > file_size:
            raise ValueError(f"{path}: expected {n} point records (header), the file holds {holds}")


def _raw_bounds(header: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """Header bounds as raw integer coordinates (one step of slack), or None if the bounds are unset."""
    mins = np.asarray(header.mins, dtype=np.float64)
    maxs = np.asarray(header.maxs, dtype=np.float64)
    if not (np.all(np.isfinite(mins)) and np.all(np.isfinite(maxs))) or np.any(mins > maxs):
        return None
    if not np.any(mins) and not np.any(maxs):
        return None
    scales = np.asarray(header.scales, dtype=np.float64)
    offsets = np.asarray(header.offsets, dtype=np.float64)
    lo = np.floor((mins - offsets) / scales) - 1
    hi = np.ceil((maxs - offsets) / scales) + 1
    return lo, hi


def _iter_chunks(reader: Any, chunk_size: int, path: Path) -> Iterator[Any]:
    """laspy's chunk iterator with the libraries' errors turned into ValueError."""
    errors = (*_las_errors(), ValueError)
    it = iter(reader.chunk_iterator(chunk_size))
    while True:
        try:
            chunk = next(it)
        except StopIteration:
            return
        except errors as exc:
            raise ValueError(f"{path}: expected readable point data, got {type(exc).__name__}: {exc}") from exc
        if len(chunk) == 0:
            return
        yield chunk


def _colors_from_rgb(dims: dict[str, np.ndarray]) -> np.ndarray | None:
    if not all(c in dims for c in _RGB):
        return None
    n = dims["red"].shape[0]
    colors = np.empty((n, 3), dtype=np.uint8)
    eight_bit = max(int(dims[c].max()) for c in _RGB) <= 255
    for j, c in enumerate(_RGB):
        colors[:, j] = dims[c] if eight_bit else dims[c] >> 8
    return colors


def read_las(path: str | os.PathLike, *, chunk_size: int = 1_000_000, check_bounds: bool = True) -> SurveyCloud:
    """Read a LAS (1.0-1.4), LAZ or COPC file with every point dimension.

    The header is validated before anything is allocated (point count against the file size, point
    format, zero points); the points are then read ``chunk_size`` at a time into preallocated arrays,
    so the peak memory is the output arrays plus one chunk.

    Parameters
    ----------
    path : path-like
        The file (the format is taken from its content; the suffix is not checked).
    chunk_size : int
        Most points decoded per read (reads are also capped at a quarter of the file, 100,000 points at least).
    check_bounds : bool
        Raise when a point lies outside the header's bounding box (a corrupt chunk or a wrong header).

    Returns
    -------
    SurveyCloud
        ``points`` (n, 3) float64, ``dims`` every other dimension (n,), ``colors`` (n, 3) uint8 or None,
        ``viewpoint`` None, ``crs_wkt``, ``header`` (the laspy header), ``format`` 'las'|'laz'|'copc'.

    Raises
    ------
    ValueError
        Unreadable or inconsistent file; the message names the path, what was expected and what came.
    """
    import laspy

    path = Path(path)
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size: expected a positive number of points, got {chunk_size}")
    try:
        file_size = path.stat().st_size
    except OSError as exc:
        raise ValueError(f"{path}: expected a readable LAS/LAZ file, got {exc.strerror or exc}") from exc
    errors = _las_errors()
    try:
        reader = laspy.open(path)
    except errors as exc:
        raise ValueError(f"{path}: expected a LAS/LAZ file laspy can read, got {type(exc).__name__}: {exc}") from exc
    with reader:
        header = reader.header
        _check_las_size(path, header, file_size)
        n = int(header.point_count)
        fmt = header.point_format
        extra = set(fmt.extra_dimension_names)
        names = [d for d in fmt.dimension_names if d not in _XYZ]
        scales = np.asarray(header.scales, dtype=np.float64)
        offsets = np.asarray(header.offsets, dtype=np.float64)
        bounds = _raw_bounds(header) if check_bounds else None

        points = np.empty((n, 3), dtype=np.float64)
        dims: dict[str, np.ndarray] = {}
        done = 0
        # at most chunk_size points a read, and at most about a quarter of the file (>= 100k points), so that
        # the transient buffers (decoded records, lazrs' compressed input) stay a fraction of the output
        step = min(int(chunk_size), max(100_000, -(-n // 4)))
        for chunk in _iter_chunks(reader, step, path):
            k = len(chunk)
            if done + k > n:
                raise ValueError(f"{path}: expected {n} point records (header), the file yields more")
            sl = slice(done, done + k)
            for j, axis in enumerate(_XYZ):
                raw = np.asarray(chunk.array[axis])
                if bounds is not None:
                    lo, hi = int(raw.min()), int(raw.max())
                    if lo < bounds[0][j] or hi > bounds[1][j]:
                        bad = lo if lo < bounds[0][j] else hi
                        raise ValueError(
                            f"{path}: expected {axis.lower()} inside the header's bounds "
                            f"[{header.mins[j]!r}, {header.maxs[j]!r}], got {bad * scales[j] + offsets[j]!r} "
                            f"in points {done}-{done + k - 1} (corrupt point data or stale header bounds; "
                            "check_bounds=False reads it anyway)"
                        )
                col = points[sl, j]
                np.multiply(raw, scales[j], out=col)
                col += offsets[j]
            for name in names:
                vals = np.asarray(chunk.array[name]) if name in extra else np.asarray(chunk[name])
                if name not in dims:
                    dims[name] = np.empty((n, *vals.shape[1:]), dtype=vals.dtype)
                dims[name][sl] = vals
            done += k
        if done != n:
            raise ValueError(f"{path}: expected {n} point records (header), the file holds {done}")
        try:
            crs_wkt = _crs_wkt(header)
        except errors as exc:  # a malformed projection VLR
            raise ValueError(f"{path}: expected a readable CRS record, got {type(exc).__name__}: {exc}") from exc
    return SurveyCloud(
        points=points,
        dims=dims,
        colors=_colors_from_rgb(dims),
        viewpoint=None,
        crs_wkt=crs_wkt,
        header=header,
        invalid_rows=0,
        format=_las_content_format(header),
        path=str(path),
    )


# --------------------------------------------------------------------------------------------------
# E57


def _quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of the quaternion ``q = (w, x, y, z)`` (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"expected a non-zero rotation quaternion (w, x, y, z), got {q.tolist()}")
    w, x, y, z = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _first_line(exc: BaseException) -> str:
    """The first non-empty line of an exception's text (libE57's messages carry pages of debug info)."""
    return next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), repr(exc))


def _e57_value(node: Any) -> float:
    return float(node.scaledValue() if hasattr(node, "scaledValue") else node.value())


def _e57_pose(scan: Any) -> tuple[np.ndarray, np.ndarray]:
    """(rotation (3, 3), translation (3,)) of a scan node; identity and zero where the file has none."""
    rot, trans = np.eye(3), np.zeros(3)
    if scan.isDefined("pose"):
        pose = scan["pose"]
        if pose.isDefined("rotation"):
            r = pose["rotation"]
            rot = _quaternion_matrix(np.array([_e57_value(r[c]) for c in "wxyz"]))
        if pose.isDefined("translation"):
            t = pose["translation"]
            trans = np.array([_e57_value(t[c]) for c in "xyz"], dtype=np.float64)
    return rot, trans


def _e57_color_limits(scan: Any, proto: Any, field: str) -> tuple[float, float]:
    """(min, max) of a colour channel: the scan's colorLimits, else the prototype's bounds."""
    chan = field[len("color"):]
    if scan.isDefined("colorLimits"):
        lim = scan["colorLimits"]
        lo_name, hi_name = f"color{chan}Minimum", f"color{chan}Maximum"
        if lim.isDefined(lo_name) and lim.isDefined(hi_name):
            return _e57_value(lim[lo_name]), _e57_value(lim[hi_name])
    node = proto[field]
    if hasattr(node, "scaledMinimum"):
        return float(node.scaledMinimum()), float(node.scaledMaximum())
    return float(node.minimum()), float(node.maximum())


# field in the file -> (read dtype code accepted by libe57's buffers, dims name or None, stored dtype)
_E57_EXTRA_FIELDS = {
    "intensity": ("f", "intensity", np.float32),
    "rowIndex": ("q", "row_index", np.uint32),
    "columnIndex": ("q", "column_index", np.uint32),
    "timeStamp": ("d", "time_stamp", np.float64),
}
_E57_COLORS = ("colorRed", "colorGreen", "colorBlue")


def read_e57(path: str | os.PathLike, *, chunk_size: int = 1_000_000) -> SurveyCloud:
    """Read every scan of an E57 file into world coordinates.

    Each scan's points are rotated by its pose quaternion and moved by its translation; the
    per-point viewpoint is that translation (the scanner's position). Rows flagged invalid
    (``cartesianInvalidState`` or ``sphericalInvalidState`` not 0) are dropped and counted.

    Parameters
    ----------
    path : path-like
        The E57 file.
    chunk_size : int
        Points decoded per read of a scan.

    Returns
    -------
    SurveyCloud
        ``points`` (n, 3) float64 world coordinates, ``viewpoint`` (n, 3) float64, ``dims``
        (``intensity``, ``row_index``, ``column_index``, ``time_stamp`` where present), ``colors``
        (n, 3) uint8 or None, ``header`` None, ``invalid_rows``, ``format`` 'e57'.

    Raises
    ------
    ValueError
        Unreadable file, no scans, no points, or a scan without cartesian or spherical coordinates.
    """
    import pye57
    from pye57 import libe57

    path = Path(path)
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size: expected a positive number of points, got {chunk_size}")
    if not path.is_file():
        raise ValueError(f"{path}: expected an E57 file, got {'a directory' if path.is_dir() else 'nothing there'}")
    try:
        e57 = pye57.E57(str(path))
    except (libe57.E57Exception, OSError) as exc:
        raise ValueError(f"{path}: expected an E57 file pye57 can read, got {type(exc).__name__}: {_first_line(exc)}") from exc
    try:
        return _read_e57_scans(path, e57, int(chunk_size))
    except libe57.E57Exception as exc:
        raise ValueError(f"{path}: expected readable E57 scans, got {type(exc).__name__}: {_first_line(exc)}") from exc
    finally:
        e57.close()


def _read_e57_scans(path: Path, e57: Any, chunk_size: int) -> SurveyCloud:
    from pye57 import libe57

    data3d = e57.data3d
    n_scans = len(data3d)
    if n_scans == 0:
        raise ValueError(f"{path}: expected at least one scan (data3D), the file has none")
    scans = []
    for i in range(n_scans):
        scan = data3d[i]
        proto = libe57.StructureNode(scan["points"].prototype())
        fields = [proto.get(j).elementName() for j in range(proto.childCount())]
        if all(f in fields for f in ("cartesianX", "cartesianY", "cartesianZ")):
            coords, invalid = ("cartesianX", "cartesianY", "cartesianZ"), "cartesianInvalidState"
        elif all(f in fields for f in ("sphericalRange", "sphericalAzimuth", "sphericalElevation")):
            coords, invalid = ("sphericalRange", "sphericalAzimuth", "sphericalElevation"), "sphericalInvalidState"
        else:
            raise ValueError(f"{path}: scan {i}: expected cartesian or spherical coordinates, got fields {fields}")
        scans.append((scan, proto, fields, coords, invalid, int(scan["points"].childCount())))
    total = sum(s[-1] for s in scans)
    if total == 0:
        raise ValueError(f"{path}: expected points in the scans, the file's {n_scans} scan(s) hold none")
    has_color = all(all(c in s[2] for c in _E57_COLORS) for s in scans)
    extras = [f for f in _E57_EXTRA_FIELDS if all(f in s[2] for s in scans)]

    points = np.empty((total, 3), dtype=np.float64)
    viewpoint = np.empty((total, 3), dtype=np.float64)
    colors = np.empty((total, 3), dtype=np.uint8) if has_color else None
    dims = {_E57_EXTRA_FIELDS[f][1]: np.empty(total, dtype=_E57_EXTRA_FIELDS[f][2]) for f in extras}
    kept = 0
    dropped = 0
    for scan, proto, fields, coords, invalid, count in scans:
        if count == 0:
            continue
        rot, trans = _e57_pose(scan)
        cap = min(count, chunk_size, max(100_000, -(-total // 4)))  # as in read_las: at most ~a quarter of the file a read
        wanted = [(c, "d") for c in coords] + [(f, _E57_EXTRA_FIELDS[f][0]) for f in extras]
        if has_color:
            wanted += [(c, "d") for c in _E57_COLORS]
            limits = [_e57_color_limits(scan, proto, c) for c in _E57_COLORS]
        if invalid in fields:
            wanted.append((invalid, "b"))
        bufs = {name: np.empty(cap, dtype=code) for name, code in wanted}
        vec = libe57.VectorSourceDestBuffer()
        for name, arr in bufs.items():
            vec.append(libe57.SourceDestBuffer(e57.image_file, name, arr, cap, True, True))
        reader = scan["points"].reader(vec)
        try:
            while True:
                got = int(reader.read())
                if got == 0:
                    break
                ok = bufs[invalid][:got] == 0 if invalid in bufs else np.ones(got, dtype=bool)
                m = int(ok.sum())
                dropped += got - m
                local = np.column_stack([bufs[c][:got][ok] for c in coords])
                if coords[0] == "sphericalRange":
                    rng, az, el = local[:, 0], local[:, 1], local[:, 2]
                    local = np.column_stack((rng * np.cos(el) * np.cos(az), rng * np.cos(el) * np.sin(az), rng * np.sin(el)))
                sl = slice(kept, kept + m)
                points[sl] = local @ rot.T + trans
                viewpoint[sl] = trans
                for f in extras:
                    dims[_E57_EXTRA_FIELDS[f][1]][sl] = bufs[f][:got][ok]
                if colors is not None:
                    for j, (c, (lo, hi)) in enumerate(zip(_E57_COLORS, limits, strict=True)):
                        v = bufs[c][:got][ok]
                        if (lo, hi) != (0.0, 255.0) and hi > lo:
                            v = (v - lo) * (255.0 / (hi - lo))
                        colors[sl, j] = np.clip(np.rint(v), 0, 255)
                kept += m
        finally:
            reader.close()
    if kept == 0:
        raise ValueError(f"{path}: expected valid points, all {dropped} rows are flagged invalid")
    if kept < total:  # shrink to the valid rows
        points, viewpoint = points[:kept].copy(), viewpoint[:kept].copy()
        colors = None if colors is None else colors[:kept].copy()
        dims = {k: v[:kept].copy() for k, v in dims.items()}
    return SurveyCloud(
        points=points,
        dims=dims,
        colors=colors,
        viewpoint=viewpoint,
        crs_wkt=None,
        header=None,
        invalid_rows=dropped,
        format="e57",
        path=str(path),
    )


# --------------------------------------------------------------------------------------------------
# writing


def _atomic_target(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")


def _intensity_u16(values: np.ndarray, full: np.ndarray) -> np.ndarray:
    """LAS uint16 intensity from an E57 float intensity: [0, 1] -> [0, 65535], else the cloud's min..max."""
    if values.dtype.kind in "ui":
        return np.clip(values, 0, 65535).astype(np.uint16)
    lo, hi = float(np.min(full)), float(np.max(full))
    if lo >= 0.0 and hi <= 1.0:
        scaled = values * 65535.0
    elif hi > lo:
        scaled = (values - lo) * (65535.0 / (hi - lo))
    else:
        scaled = np.zeros(values.shape)
    return np.clip(np.rint(scaled), 0, 65535).astype(np.uint16)


def _las_copy_header(header: Any) -> Any:
    """A copy of a LAS header for a written file: COPC's octree records and the laszip VLR dropped (the file
    written has no octree; laspy writes its own laszip VLR)."""
    from laspy.vlrs.vlrlist import VLRList

    hdr = header.copy()
    hdr.vlrs = [v for v in hdr.vlrs if getattr(v, "user_id", "") not in ("copc", "laszip encoded")]
    if hdr.evlrs is not None:
        hdr.evlrs = VLRList([v for v in hdr.evlrs if getattr(v, "user_id", "") != "copc"])
    return hdr


def _add_normal_dims(hdr: Any) -> None:
    import laspy

    have = set(hdr.point_format.extra_dimension_names)
    missing = [n for n in _NORMAL_DIMS if n not in have]
    if missing:
        hdr.add_extra_dims([laspy.ExtraBytesParams(name=n, type=np.float32, description="surface normal") for n in missing])


def _output_header(cloud: SurveyCloud, points: np.ndarray, normals: bool) -> Any:
    """A laspy header for the output: a copy of the source's, or LAS 1.4 format 7/6 for E57."""
    import laspy

    if cloud.header is not None:
        hdr = _las_copy_header(cloud.header)
    else:
        hdr = laspy.LasHeader(version="1.4", point_format=7 if cloud.colors is not None else 6)
        lo = np.floor(points.min(axis=0))
        extent = float((points.max(axis=0) - lo).max())
        scale = 0.001  # 1 mm; coarser by tens only where 32-bit integers cannot span the extent at 1 mm
        while extent / scale > np.iinfo(np.int32).max - 1:
            scale *= 10.0
        hdr.scales = np.full(3, scale)
        hdr.offsets = lo
        hdr.global_encoding.wkt = True
    # dimensions the format lacks (E57's row/column indices, or ones a caller added) become extra bytes
    have = set(hdr.point_format.dimension_names)
    params = [
        laspy.ExtraBytesParams(name=name, type=arr.dtype, description=name[:31])
        for name, arr in cloud.dims.items()
        if name not in have and arr.ndim == 1 and arr.dtype.kind in "uif"
    ]
    if params:
        hdr.add_extra_dims(params)
    if normals:
        _add_normal_dims(hdr)
    return hdr


def write_las(
    path: str | os.PathLike,
    cloud: SurveyCloud,
    points: np.ndarray,
    index: np.ndarray,
    *,
    normals: np.ndarray | None = None,
) -> Path:
    """Write points (possibly moved, filtered or re-ordered) with the attributes of their source rows.

    The output keeps the source header's point format, version, scales, offsets, global encoding and
    every VLR/EVLR (CRS WKT and GeoTIFF keys included; COPC's octree records are dropped, the output
    is plain LAS/LAZ). Output row ``i`` gets ``dims[name][index[i]]`` for every dimension and
    ``points[i]`` as its coordinates. An E57 source (``header`` None) is written as LAS 1.4 point
    format 7 (with colour) or 6, scale 0.001 (coarser by tens only if the extent needs it), offset
    ``floor(min(points))``, E57 intensity mapped to
    uint16, colours to 16-bit (``c * 257``) and the other E57 dimensions as extra bytes. The file is
    written to a temporary name in the same folder and moved into place (``os.replace``), with the
    permissions the umask gives a new file.

    Parameters
    ----------
    path : path-like
        ``.las`` (uncompressed) or ``.laz`` (compressed) output.
    cloud : SurveyCloud
        The source cloud (``read_las``/``read_e57``).
    points : (m, 3) float
        Output coordinates.
    index : (m,) int
        Row of ``cloud`` each output row came from.
    normals : (m, 3) float or None
        Written as float32 extra bytes ``NormalX``, ``NormalY``, ``NormalZ``.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    ValueError
        Bad suffix, shapes, indices, non-finite values, coordinates the scale/offset cannot store,
        or a laspy write error.
    """
    import laspy

    path = Path(path)
    suf = survey_suffix(path)
    if suf not in (".las", ".laz"):
        raise ValueError(f"{path}: expected an output ending in .las or .laz (COPC and E57 are not written), got {path.name!r}")
    n = len(cloud)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"points: expected an (m, 3) array with m >= 1, got shape {points.shape}")
    m = points.shape[0]
    if not np.all(np.isfinite(points)):
        raise ValueError(f"points: expected finite coordinates, got {int((~np.isfinite(points).all(axis=1)).sum())} non-finite rows")
    index = np.asarray(index)
    if index.shape != (m,) or index.dtype.kind not in "iu":
        raise ValueError(f"index: expected ({m},) integer rows of the cloud, got shape {index.shape} dtype {index.dtype}")
    if m and (int(index.min()) < 0 or int(index.max()) >= n):
        raise ValueError(f"index: expected rows in [0, {n}) of {cloud.path or 'the cloud'}, got [{int(index.min())}, {int(index.max())}]")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != (m, 3) or not np.all(np.isfinite(normals)):
            raise ValueError(f"normals: expected a finite ({m}, 3) array, got shape {normals.shape}")

    hdr = _output_header(cloud, points, normals is not None)
    scales = np.asarray(hdr.scales, dtype=np.float64)
    offsets = np.asarray(hdr.offsets, dtype=np.float64)
    raw = np.rint((points - offsets) / scales)
    i32 = np.iinfo(np.int32)
    if raw.min() < i32.min or raw.max() > i32.max:
        raise ValueError(
            f"{path}: expected coordinates the scale {scales.tolist()} and offset {offsets.tolist()} can store "
            f"(32-bit integers), got a range [{points.min(axis=0).tolist()}, {points.max(axis=0).tolist()}]"
        )

    fmt = hdr.point_format
    rec = laspy.ScaleAwarePointRecord.zeros(m, header=hdr)
    for j, axis in enumerate(_XYZ):
        rec.array[axis] = raw[:, j].astype(np.int32)
    names = set(fmt.dimension_names)
    extra = set(fmt.extra_dimension_names)
    e57_source = cloud.header is None
    for name, arr in cloud.dims.items():
        if name not in names:
            continue
        vals = arr[index]
        if e57_source and name == "intensity":
            vals = _intensity_u16(vals, arr)
        if name in extra:
            rec.array[name] = vals
        else:
            rec[name] = vals
    if e57_source and cloud.colors is not None and "red" in names:
        rgb = cloud.colors[index].astype(np.uint16) * 257
        for j, c in enumerate(_RGB):
            rec[c] = rgb[:, j]
    if normals is not None:
        for j, name in enumerate(_NORMAL_DIMS):
            rec.array[name] = normals[:, j].astype(np.float32)

    with _las_writer(path, hdr) as writer:
        writer.write_points(rec)
    return path


@contextlib.contextmanager
def _las_writer(path: Path, hdr: Any):
    """A ``laspy.LasWriter`` (compressed for ``.laz``) into a temporary file beside ``path``, moved onto ``path``
    with the mode the umask gives when the block ends (the header's EVLRs written last); laspy's errors as one
    ``ValueError``, and nothing left behind on any failure."""
    import laspy

    tmp = _atomic_target(path)
    errors = _las_errors()
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # mode & ~umask, like open()
        with os.fdopen(fd, "wb") as fh, laspy.LasWriter(fh, header=hdr, do_compress=survey_suffix(path) == ".laz",
                                                       closefd=False) as writer:
            yield writer
            if hdr.evlrs:
                writer.write_evlrs(hdr.evlrs)
        os.replace(tmp, path)
    except errors as exc:
        tmp.unlink(missing_ok=True)
        raise ValueError(f"{path}: expected a writable LAS/LAZ output, got {type(exc).__name__}: {exc}") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def rewrite_las(path: str | os.PathLike, source: str | os.PathLike, rows_of_chunk, *, chunk_size: int = 1_000_000) -> int:
    """Write a LAS/LAZ whose rows are some of ``source``'s rows, moved, with normals, streaming: chunk by chunk
    through the source (laspy's chunk iterator), so that no process holds the cloud. ``rows_of_chunk(first, m)``
    says, for the source rows ``first .. first + m``, which are written (``keep`` (m,) bool) and their coordinates
    (k, 3) and normals (k, 3) (k = keep.sum()). Every other dimension is the source row's as stored; the header is
    the source's (point format, version, scales, offsets, VLRs and EVLRs, COPC's octree records dropped) with
    ``NormalX/Y/Z`` float32 extra bytes, as :func:`write_las`. Atomic, as :func:`write_las`. Returns the rows written.
    """
    import laspy

    path, source = Path(path), Path(source)
    suf = survey_suffix(path)
    if suf not in (".las", ".laz"):
        raise ValueError(f"{path}: expected an output ending in .las or .laz (COPC and E57 are not written), got {path.name!r}")
    written = 0
    with laspy.open(source) as reader:
        hdr = _las_copy_header(reader.header)
        _add_normal_dims(hdr)
        scales = np.asarray(hdr.scales, dtype=np.float64)
        offsets = np.asarray(hdr.offsets, dtype=np.float64)
        names = list(reader.header.point_format.dimension_names)
        extra = set(reader.header.point_format.extra_dimension_names)
        with _las_writer(path, hdr) as writer:
            first = 0
            for chunk in reader.chunk_iterator(chunk_size):
                m = len(chunk)
                if m == 0:
                    break
                keep, pts, nrm = rows_of_chunk(first, m)
                keep = np.asarray(keep, dtype=bool)
                k = int(keep.sum())
                pts, nrm = np.asarray(pts, dtype=np.float64).reshape(-1, 3), np.asarray(nrm).reshape(-1, 3)
                if keep.shape != (m,) or len(pts) != k or len(nrm) != k or not np.isfinite(pts).all():
                    raise ValueError(f"rows_of_chunk({first}, {m}): expected ({m},) keep and ({k}, 3) finite "
                                     f"points and normals, got {keep.shape}, {pts.shape}, {nrm.shape}")
                first += m
                if k == 0:
                    continue
                raw = np.rint((pts - offsets) / scales)
                i32 = np.iinfo(np.int32)
                if raw.min() < i32.min or raw.max() > i32.max:
                    raise ValueError(f"{path}: expected coordinates the scale {scales.tolist()} and offset "
                                     f"{offsets.tolist()} can store (32-bit integers)")
                rec = laspy.ScaleAwarePointRecord.zeros(k, header=hdr)
                for name in names:
                    if name in _XYZ:
                        continue
                    if name in extra:  # raw, as stored (a scaled extra dimension keeps its integers)
                        rec.array[name] = np.asarray(chunk.array[name])[keep]
                    else:  # bit fields (classification in formats 0-5, return numbers ...) through laspy
                        rec[name] = np.asarray(chunk[name])[keep]
                for j, axis in enumerate(_XYZ):
                    rec.array[axis] = raw[:, j].astype(np.int32)
                for j, name in enumerate(_NORMAL_DIMS):
                    rec.array[name] = nrm[:, j].astype(np.float32)
                writer.write_points(rec)
                written += k
    return written


# --------------------------------------------------------------------------------------------------
# classes


def parse_classes(text: str | int | Iterable[str | int]) -> tuple[int, ...]:
    """Parse a ``classes`` setting into sorted, unique ASPRS class codes.

    Parameters
    ----------
    text : str, int or iterable of str/int
        ``"2,6"``, ``"ground,building"``, ``"ground 6"``, ``[2, "building"]`` ... (names from
        :data:`ASPRS_CLASSES`, case- and dash-insensitive; numbers 0-255).

    Returns
    -------
    tuple of int
    """
    if isinstance(text, (int, np.integer)):
        items: list[str] = [str(int(text))]
    elif isinstance(text, str):
        items = [t for t in re.split(r"[,\s]+", text.strip()) if t]
    else:
        items = [str(t).strip() for t in text]
    if not items:
        raise ValueError(f"classes: expected class names or codes like '2,6' or 'ground,building', got {text!r}")
    codes = set()
    for item in items:
        if re.fullmatch(r"\d+", item):
            code = int(item)
            if code > 255:
                raise ValueError(f"classes: expected class codes 0-255, got {code}")
            codes.add(code)
            continue
        key = item.lower().replace("-", "_")
        if key not in ASPRS_CLASSES:
            valid = ", ".join(f"{k} ({v})" for k, v in ASPRS_CLASSES.items())
            raise ValueError(f"classes: expected a class name or code, got unknown name {item!r}; valid names: {valid}")
        codes.add(ASPRS_CLASSES[key])
    return tuple(sorted(codes))


def _counts(values: np.ndarray) -> dict[int, int]:
    codes, counts = np.unique(values, return_counts=True)
    return {int(c): int(k) for c, k in zip(codes, counts, strict=True)}


def class_filter(classification: np.ndarray, classes: tuple[int, ...] | None = None) -> tuple[np.ndarray, dict[str, dict[int, int]]]:
    """Select points by ASPRS class (the ``classes`` setting).

    Parameters
    ----------
    classification : (n,) int array
        Per-point class codes (``cloud.dims["classification"]``).
    classes : tuple of int or None
        Classes to keep; None keeps every class except the noise classes 7 and 18.

    Returns
    -------
    mask : (n,) bool
        Points to keep.
    counts : dict
        ``{"kept": {code: count}, "dropped": {code: count}}`` over the classes present.

    Raises
    ------
    ValueError
        When nothing is left.
    """
    cls = np.asarray(classification)
    if cls.ndim != 1:
        raise ValueError(f"classification: expected a (n,) array, got shape {cls.shape}")
    drop_mode = classes is None
    chosen = NOISE_CLASSES if drop_mode else tuple(int(c) for c in classes)
    mask = np.isin(cls, chosen, invert=drop_mode)
    present = _counts(cls)
    counts = {
        "kept": {c: k for c, k in present.items() if (c in chosen) != drop_mode},
        "dropped": {c: k for c, k in present.items() if (c in chosen) == drop_mode},
    }
    if not mask.any():
        setting = "classes (default: every class but noise 7, 18)" if drop_mode else f"classes {','.join(map(str, chosen))}"
        raise ValueError(f"{setting}: expected classes that leave points, the file has classes {present}")
    return mask, counts
