"""Reading and writing point clouds and meshes: PCPNet's text formats (``.xyz``, ``.normals``,
``.curv``, ``.pidx``) and common files (PLY, PCD, OBJ, OFF, STL) through Open3D and trimesh.
Writes are atomic: a temporary file in the same directory, then a rename."""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

MESH_SUFFIXES = (".obj", ".off", ".stl", ".ply", ".glb", ".gltf")
CLOUD_SUFFIXES = (".xyz", ".ply", ".pcd", ".pts", ".npy")


def require_regular_file(path: str | os.PathLike, what: str = "file") -> Path:
    """``path`` as a ``Path`` if it names a regular file (symbolic links followed), else a ``ValueError`` saying
    whether nothing is there or something that is not a regular file (a directory, a FIFO, a device)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ValueError(f"{path}: expected an existing {what}, got no such file") from None
    except NotADirectoryError:
        raise ValueError(f"{path}: expected an existing {what}, got no such file (a parent is not a directory)") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a socket" if stat.S_ISSOCK(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode) or
                stat.S_ISBLK(st.st_mode) else "something else")
        raise ValueError(f"{path}: expected a {what}, got {kind} (not a regular file)")
    return path


def current_umask() -> int:
    """The process's umask, read without changing it where the system allows (Linux's ``/proc/self/status``),
    else by the ``os.umask`` round trip."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _follow_umask(path: str | os.PathLike, *, folder: bool = False) -> None:
    """Give ``path`` the mode a plain ``open``/``mkdir`` would (``mkstemp``/``mkdtemp`` make 0600/0700)."""
    os.chmod(path, (0o777 if folder else 0o666) & ~current_umask())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path`` with the mode the umask gives."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        _follow_umask(tmp)
        yield Path(tmp)
        _follow_umask(tmp)  # the writer may have replaced the file
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_lines(path: str | os.PathLike, lines: list[str]) -> Path:
    """Write text lines (a Markdown report) to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n")
    return Path(path)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def staging_prefix(path: str | os.PathLike) -> str:
    """The name prefix of :func:`staged_dir`'s staging folders for ``path``: ``.NAME-staging-``, then the pid."""
    return f".{Path(path).name}-staging-"


def sweep_stale_staging(path: str | os.PathLike) -> list[Path]:
    """Remove the staging folders of ``path`` (``.NAME-staging-<pid>-xxxx`` beside it) whose process is no longer
    alive (killed before it could clean up); returns those removed. A reused pid keeps its folder."""
    import shutil

    path = Path(path)
    prefix = staging_prefix(path)
    removed = []
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        if not entry.name.startswith(prefix):
            continue
        pid_text, sep, _ = entry.name[len(prefix):].partition("-")
        if not sep or not pid_text.isdigit() or int(pid_text) == os.getpid() or _pid_alive(int(pid_text)):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


@contextlib.contextmanager
def staged_dir(path: str | os.PathLike):
    """Yield a temporary folder beside ``path`` (``.NAME-staging-<pid>-xxxx``); on success its files are moved
    into ``path`` (created), so a failure leaves nothing half-written there. Staging folders of ``path`` left by
    processes that are gone (``kill -9``) are removed first. Folders and files get the mode the umask gives."""
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_staging(path)
    tmp = Path(tempfile.mkdtemp(prefix=f"{staging_prefix(path)}{os.getpid()}-", dir=path.parent))
    try:
        _follow_umask(tmp, folder=True)
        yield tmp
        path.mkdir(parents=True, exist_ok=True)
        for f in list(tmp.iterdir()):
            dest = path / f.name
            if f.is_dir() and dest.is_dir():  # an earlier run's subfolder: replaced whole (moved aside, removed below)
                os.replace(dest, tmp / f".replaced-{f.name}")
            os.replace(f, dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _read_table(path: str | os.PathLike, ncols: int, dtype=np.float64, what: str = "values", *,
                allow_nonfinite: bool = False) -> np.ndarray:
    path = require_regular_file(path, "readable file")
    with open(path, "rb") as fh:
        if not any(line.strip() and not line.lstrip().startswith(b"#") for line in fh):
            raise ValueError(f"{path}: expected at least one line of {what}, got an empty file")
    try:
        arr = np.loadtxt(path, dtype=dtype, ndmin=2, comments="#")
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: expected {ncols} {what} per line, could not parse it ({exc})") from None
    if arr.size == 0:
        raise ValueError(f"{path}: expected at least one line of {what}, got an empty file")
    if arr.shape[1] != ncols:
        raise ValueError(f"{path}: expected {ncols} {what} per line, got {arr.shape[1]}")
    if not allow_nonfinite and np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        raise ValueError(f"{path}: expected finite numbers, got {int((~np.isfinite(arr)).any(axis=1).sum())} bad lines")
    return arr


def read_xyz(path, *, allow_nonfinite: bool = False) -> np.ndarray:
    """PCPNet ``.xyz``: (n, 3) float64 points (NaN rows an error unless ``allow_nonfinite``)."""
    return _read_table(path, 3, what="coordinates", allow_nonfinite=allow_nonfinite)


def read_normals(path) -> np.ndarray:
    """PCPNet ``.normals``: (n, 3) float64, one normal per point."""
    return _read_table(path, 3, what="normal components")


def read_curv(path) -> np.ndarray:
    """PCPNet ``.curv``: (n, 2) float64 principal curvatures."""
    return _read_table(path, 2, what="curvatures")


def read_pidx(path) -> np.ndarray:
    """PCPNet ``.pidx``: (m,) int64 indices of the test points."""
    arr = _read_table(path, 1, dtype=np.float64, what="index")[:, 0]
    if (arr != np.round(arr)).any() or (arr < 0).any():
        raise ValueError(f"{path}: expected non-negative integer indices, got other values")
    return arr.astype(np.int64)


def _write_table(path, arr: np.ndarray, fmt: str) -> None:
    with atomic_path(path) as tmp:
        np.savetxt(tmp, arr, fmt=fmt)


def write_xyz(path, points: np.ndarray) -> None:
    """Write (n, 3) points as PCPNet ``.xyz``."""
    _write_table(path, np.asarray(points).reshape(-1, 3), "%.6f")


def write_normals(path, normals: np.ndarray) -> None:
    """Write (n, 3) normals as PCPNet ``.normals``."""
    _write_table(path, np.asarray(normals).reshape(-1, 3), "%.6f")


def write_curv(path, curv: np.ndarray) -> None:
    """Write (n, 2) curvatures as PCPNet ``.curv``."""
    _write_table(path, np.asarray(curv).reshape(-1, 2), "%.6f")


def write_pidx(path, idx: np.ndarray) -> None:
    """Write (m,) indices as PCPNet ``.pidx``."""
    _write_table(path, np.asarray(idx, dtype=np.int64).reshape(-1, 1), "%d")


#: A file's sensor position farther than this many bounding-box diagonals from its points is not used.
MAX_VIEWPOINT_DIAGONALS = 100.0


class Scan(NamedTuple):
    """A cloud file as read, before cleaning.

    points : (n, 3) float64, every row (non-finite rows kept: cleaning drops them)
    normals : (n, 3) float64 or None; colors : (n, 3) uint8 or None
    viewpoint : (3,) sensor position the file gives, where it is meaningful (an organised PCD cloud, or a
        PCD VIEWPOINT other than PCL's default, within ``MAX_VIEWPOINT_DIAGONALS`` of the points), else None
    notes : what was read but not used, for the report (e.g. a non-finite PCD VIEWPOINT)
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    viewpoint: np.ndarray | None = None
    notes: tuple = ()


#: PLY property types -> numpy dtype (without byte order).
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2", "ushort": "u2",
              "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4",
              "double": "f8", "float64": "f8"}
_MAX_PLY_HEADER = 1 << 20


class PLYElement(NamedTuple):
    """name, count; properties: (name, dtype) for scalars, (name, (count dtype, item dtype)) for lists."""

    name: str
    count: int
    properties: tuple


class PLYVertices(NamedTuple):
    """points : (n, 3) float64 (non-finite rows kept); normals : (n, 3) float64 or None; colors : (n, 3) uint8 or None;
    elements : the header's elements (a ``face`` element: the file is a mesh)."""

    points: np.ndarray
    normals: np.ndarray | None
    colors: np.ndarray | None
    elements: tuple


def _ply_header(data: bytes, path: Path) -> tuple[str, tuple, int]:
    """(format, elements, offset of the data) of a PLY file's bytes."""
    m = re.search(rb"^end_header[ \t]*\r?\n", data[:_MAX_PLY_HEADER], re.MULTILINE)
    if not re.match(rb"ply[ \t]*\r?\n", data) or m is None:
        raise ValueError(f"{path}: expected a PLY header ('ply' ... 'end_header' lines within {_MAX_PLY_HEADER} bytes), got "
                         f"{'none' if not data.startswith(b'ply') else 'no end_header line'}")
    lines = data[:m.start()].decode("ascii", errors="replace").splitlines()
    fmt, elements, current = None, [], None
    for ln in lines[1:]:
        words = ln.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) != 3 or words[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise ValueError(f"{path}: expected 'format ascii|binary_little_endian|binary_big_endian 1.0', got {ln!r}")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise ValueError(f"{path}: expected 'element NAME COUNT' with a count of at least 0, got {ln!r}")
            current = [words[1], int(words[2]), []]
            elements.append(current)
        elif words[0] == "property":
            if current is None:
                raise ValueError(f"{path}: expected an element line before {ln!r}, got none")
            if len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
                if _PLY_TYPES[words[2]][0] == "f":
                    raise ValueError(f"{path}: expected an integer list count type, got {ln!r}")
                current[2].append((words[4], (_PLY_TYPES[words[2]], _PLY_TYPES[words[3]])))
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                current[2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise ValueError(f"{path}: expected 'property TYPE NAME' or 'property list TYPE TYPE NAME' with TYPE one "
                                 f"of {', '.join(_PLY_TYPES)}, got {ln!r}")
        else:
            raise ValueError(f"{path}: expected format, element, property or comment lines in the PLY header, got {ln!r}")
    if fmt is None:
        raise ValueError(f"{path}: expected a format line in the PLY header, got none")
    return fmt, tuple(PLYElement(n, c, tuple(p)) for n, c, p in elements), m.end()


def _skip_binary_element(data: bytes, off: int, el: PLYElement, order: str, path: Path) -> int:
    """The offset after ``el``'s rows, checked against the file's length."""
    scalar = [np.dtype(order + t).itemsize for _, t in el.properties if isinstance(t, str)]
    if len(scalar) == len(el.properties):
        end = off + el.count * sum(scalar)
        if end > len(data):
            raise ValueError(f"{path}: expected {el.count} {el.name} rows of {sum(scalar)} bytes, got {len(data) - off} "
                             "bytes (truncated file?)")
        return end
    if el.count > len(data) - off:  # every row with a list holds at least its one-byte count
        raise ValueError(f"{path}: expected {el.count} {el.name} rows, got {len(data) - off} bytes (truncated file?)")
    lists = [p for p in el.properties if not isinstance(p[1], str)]
    if len(el.properties) == 1 and el.count:  # faces: try the common case of equal-length lists, vectorised
        ct, it = (np.dtype(order + t) for t in lists[0][1])
        if off + ct.itemsize <= len(data):
            k = int(np.frombuffer(data, ct, 1, off)[0])
            rowsize = ct.itemsize + k * it.itemsize
            if k >= 0 and off + el.count * rowsize <= len(data):
                rows = np.frombuffer(data, np.uint8, el.count * rowsize, off).reshape(el.count, rowsize)
                if (rows[:, :ct.itemsize].copy().view(ct)[:, 0] == k).all():
                    return off + el.count * rowsize
    for _ in range(el.count):
        for name, t in el.properties:
            if isinstance(t, str):
                off += np.dtype(t).itemsize
                continue
            ct, it = (np.dtype(order + x) for x in t)
            if off + ct.itemsize > len(data):
                raise ValueError(f"{path}: expected {el.count} {el.name} rows, got end of file (truncated file?)")
            k = int(np.frombuffer(data, ct, 1, off)[0])
            if k < 0:
                raise ValueError(f"{path}: {el.name} property {name!r}: expected a list length of at least 0, got {k}")
            off += ct.itemsize + k * it.itemsize
        if off > len(data):
            raise ValueError(f"{path}: expected {el.count} {el.name} rows, got end of file (truncated file?)")
    return off


def read_ply_vertices(path) -> PLYVertices:
    """The vertices of a PLY file (ascii or binary), strictly: the header's counts and properties are checked
    against the file's length before anything is allocated, a file shorter than its header says is refused,
    and the vertex element must have ``x``, ``y`` and ``z``. Normals from ``nx ny nz``, colours from
    ``red green blue`` (uchar; ushort scaled by 1/257; float or double in 0..1 scaled by 255)."""
    path = require_regular_file(path, "PLY file")
    data = path.read_bytes()
    fmt, elements, off = _ply_header(data, path)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise ValueError(f"{path}: expected a vertex element in the PLY header, got {', '.join(names) or 'none'}")
    vi = names.index("vertex")
    vert = elements[vi]
    props = [p for p, _ in vert.properties]
    if len(set(props)) != len(props):
        raise ValueError(f"{path}: expected distinct vertex property names, got {' '.join(props)}")
    if not all(c in props for c in "xyz"):
        raise ValueError(f"{path}: expected vertex properties x, y and z, got {' '.join(props) or 'none'}")
    lists = [p for p, t in vert.properties if not isinstance(t, str)]
    if lists:
        raise ValueError(f"{path}: expected scalar vertex properties, got list properties {' '.join(lists)}")
    for group in (("nx", "ny", "nz"), ("red", "green", "blue")):
        have = [g for g in group if g in props]
        if have and len(have) != 3:
            raise ValueError(f"{path}: expected vertex properties {', '.join(group)} together or none, got {' '.join(have)}")
    if fmt == "ascii":
        cols = _ply_ascii_vertices(data, off, elements, vi, path)
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        for el in elements[:vi]:
            off = _skip_binary_element(data, off, el, order, path)
        rec = np.dtype([(p, order + t) for p, t in vert.properties])
        if vert.count * rec.itemsize > len(data) - off:
            raise ValueError(f"{path}: expected {vert.count} vertices of {rec.itemsize} bytes ({vert.count * rec.itemsize} "
                             f"bytes), got {len(data) - off} (truncated file?)")
        arr = np.frombuffer(data, rec, vert.count, off)
        end = off + vert.count * rec.itemsize
        for el in elements[vi + 1:]:
            end = _skip_binary_element(data, end, el, order, path)
        cols = {p: arr[p] for p in props}
    with np.errstate(invalid="ignore"):  # a signalling NaN in float32 data sets the invalid flag as it is widened
        pts = np.stack([np.asarray(cols[c], dtype=np.float64) for c in "xyz"], axis=1)
        nrm = np.stack([np.asarray(cols[c], dtype=np.float64) for c in ("nx", "ny", "nz")], axis=1) if "nx" in cols else None
    col = _ply_colors(cols, dict(vert.properties), path) if "red" in cols else None
    return PLYVertices(pts, nrm, col, elements)


def _ply_ascii_vertices(data: bytes, off: int, elements: tuple, vi: int, path: Path) -> dict[str, np.ndarray]:
    vert = elements[vi]
    total = sum(e.count for e in elements)
    if total > len(data) - off:  # every row is at least a value and a line break
        raise ValueError(f"{path}: expected {total} rows of ascii data, got {len(data) - off} bytes (truncated file?)")
    lines = [ln for ln in data[off:].split(b"\n") if ln.strip()]
    if len(lines) < total:
        raise ValueError(f"{path}: expected {total} rows of ascii data ({', '.join(f'{e.count} {e.name}' for e in elements)}), "
                         f"got {len(lines)} (truncated file?)")
    start = sum(e.count for e in elements[:vi])
    nprop = len(vert.properties)
    rows = lines[start:start + vert.count]
    try:
        text = [ln.decode("ascii") for ln in rows]
        table = np.loadtxt(text, dtype=np.float64, ndmin=2, comments=None) if rows else np.empty((0, nprop))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: expected {nprop} numbers on each vertex line, could not parse them ({exc})") from None
    if table.shape[1] != nprop:
        raise ValueError(f"{path}: expected {nprop} numbers on each vertex line, got {table.shape[1]}")
    cols = {}
    for j, (p, t) in enumerate(vert.properties):
        col = table[:, j]
        if t[0] != "f":
            info = np.iinfo(t)
            if not (np.isfinite(col).all() and (col == np.round(col)).all() and (col >= info.min).all()
                    and (col <= info.max).all()):
                raise ValueError(f"{path}: vertex property {p!r}: expected integers in {info.min}..{info.max}, got other values")
            col = col.astype(t)
        cols[p] = col
    return cols


def _ply_colors(cols: dict, types: dict, path: Path) -> np.ndarray:
    c = np.stack([np.asarray(cols[k]) for k in ("red", "green", "blue")], axis=1)
    kinds = {np.dtype(types[k]).str.lstrip("<>|") for k in ("red", "green", "blue")}
    if kinds == {"u1"}:
        return c.astype(np.uint8)
    if kinds == {"u2"}:
        return np.round(c.astype(np.float64) / 257.0).astype(np.uint8)
    if kinds <= {"f4", "f8"}:
        with np.errstate(invalid="ignore"):
            c = c.astype(np.float64)
        if not (np.isfinite(c).all() and (c >= 0).all() and (c <= 1).all()):
            raise ValueError(f"{path}: expected float vertex colours in 0..1, got values outside it")
        return np.round(c * 255).astype(np.uint8)
    raise ValueError(f"{path}: expected red, green and blue as uchar, ushort or float, got {', '.join(sorted(kinds))}")


def _read_npy(path: Path) -> np.ndarray:
    """A numeric (n, 3) or (n, 6) ``.npy`` array, its header's shape checked against the file's length first."""
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        try:
            fmt = np.lib.format
            version = fmt.read_magic(fh)
            read_header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read_header(fh)
        except (ValueError, EOFError, OSError, SyntaxError) as exc:
            raise ValueError(f"{path}: expected a .npy file (NumPy's format), could not read its header "
                             f"({type(exc).__name__}: {exc})") from None
        if dtype.kind not in "iuf" or dtype.hasobject or dtype.fields is not None:
            raise ValueError(f"{path}: expected a real-valued numeric array (int or float), got dtype {dtype}")
        if len(shape) != 2 or shape[1] not in (3, 6):
            raise ValueError(f"{path}: expected an (N, 3) or (N, 6) array, got shape {shape}")
        need = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if need > size - fh.tell():
            raise ValueError(f"{path}: expected {need} bytes of data for shape {shape} {dtype}, got {size - fh.tell()} "
                             "(truncated file?)")
        fh.seek(0)
        try:
            arr = np.lib.format.read_array(fh, allow_pickle=False)
        except (ValueError, EOFError, OSError) as exc:
            raise ValueError(f"{path}: expected a numeric .npy array, could not read it ({exc})") from None
    return arr


def read_scan(path) -> Scan:
    """Points, and where the file carries them normals, colours and the sensor position, from
    ``.pcd`` (:func:`adafit.data.pcd.read_pcd`), ``.ply`` (:func:`read_ply_vertices`: a mesh's vertices too),
    ``.pts`` (Open3D), ``.xyz`` (with a sibling ``.normals``), ``.npy`` or a mesh file (its vertices). NaN rows
    are kept. Every malformed file is a ``ValueError`` naming it."""
    path = require_regular_file(path, "point-cloud file")
    suffix = path.suffix.lower()
    if suffix == ".pcd":
        from adafit.data.pcd import read_pcd

        c = read_pcd(path)
        if len(c.points) == 0:
            raise ValueError(f"{path}: expected points, got an empty cloud (POINTS 0)")
        h = c.header
        vp = np.asarray(h.viewpoint[:3], dtype=np.float64) if h.organised or not h.has_default_viewpoint else None
        finite = c.points[np.isfinite(c.points).all(axis=1)]
        if vp is not None and len(finite):
            lo, hi = finite.min(0), finite.max(0)
            if np.linalg.norm(vp - 0.5 * (lo + hi)) > MAX_VIEWPOINT_DIAGONALS * max(float(np.linalg.norm(hi - lo)), 1e-12):
                vp = None  # a pose that far from the data is not the sensor's (e.g. a default origin under UTM data)
        notes = () if h.ignored_viewpoint is None else (f"the PCD VIEWPOINT ({h.ignored_viewpoint}) is not finite: ignored",)
        return Scan(c.points, c.normals, c.colors, vp, notes)
    if suffix == ".xyz":
        pts = read_xyz(path, allow_nonfinite=True)
        nfile = path.with_suffix(".normals")
        nrm = read_normals(nfile) if os.path.lexists(nfile) else None  # a sibling that is not a file: an error
        if nrm is not None and len(nrm) != len(pts):
            raise ValueError(f"{nfile}: expected {len(pts)} normals (one per point of {path.name}), got {len(nrm)}")
        return Scan(pts, nrm)
    if suffix == ".npy":
        arr = _read_npy(path)
        if len(arr) == 0:
            raise ValueError(f"{path}: expected points, got an empty array (shape {arr.shape})")
        return Scan(arr[:, :3].astype(np.float64), arr[:, 3:].astype(np.float64) if arr.shape[1] == 6 else None)
    if suffix == ".ply":
        v = read_ply_vertices(path)
        if len(v.points) == 0:
            raise ValueError(f"{path}: expected points, got none (element vertex 0)")
        return Scan(v.points, v.normals, v.colors)
    if suffix == ".pts":
        import open3d as o3d

        pcd = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
        if len(pcd.points) == 0:
            raise ValueError(f"{path}: expected points, got none (empty or malformed file)")
        nrm = np.asarray(pcd.normals, dtype=np.float64) if pcd.has_normals() else None
        col = np.round(np.asarray(pcd.colors) * 255).astype(np.uint8) if pcd.has_colors() else None
        return Scan(np.asarray(pcd.points, dtype=np.float64), nrm, col)
    if suffix in MESH_SUFFIXES:
        mesh = read_mesh(path)
        return Scan(np.asarray(mesh.vertices, dtype=np.float64))
    raise ValueError(f"{path}: expected a cloud file ({', '.join(CLOUD_SUFFIXES)}) or a mesh, got suffix {suffix!r}")


def read_cloud(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (n, 3) float64 and normals (n, 3) or None of a cloud file (:func:`read_scan`)."""
    scan = read_scan(path)
    return scan.points, scan.normals


def read_mesh(path):
    """A triangle mesh (``trimesh.Trimesh``) from OBJ/OFF/STL/PLY/...; ``ValueError`` if it has no faces."""
    import trimesh

    path = require_regular_file(path, "mesh file")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for malformed files
        raise ValueError(f"{path}: expected a readable mesh, trimesh could not load it ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: expected a triangle mesh with faces, got none")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"{path}: expected finite vertex coordinates, got non-finite ones")
    return mesh


_PLY_WRITE_TYPES = {"<f8": "double", "<f4": "float", "u1": "uchar"}
#: Largest vertex index a PLY face list holds (``int`` indices).
PLY_MAX_INDEX = 2**31 - 1


def _ply_header_bytes(n_vertices: int, cols, n_faces: int | None) -> bytes:
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {n_vertices}"]
    head += [f"property {_PLY_WRITE_TYPES[t]} {c}" for c, t in cols]
    if n_faces is not None:
        head += [f"element face {n_faces}", "property list uchar int vertex_indices"]
    head.append("end_header")
    return ("\n".join(head) + "\n").encode("ascii")


def _face_bytes(faces: np.ndarray) -> bytes:
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    frec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    frec["n"], frec["i"] = 3, f
    return frec.tobytes()


def write_ply(path, points: np.ndarray, *, normals: np.ndarray | None = None, colors: np.ndarray | None = None,
              faces: np.ndarray | None = None) -> None:
    """Binary PLY with float64 vertices (coordinates far from the origin keep their precision), float32
    normals, uint8 colours and triangle faces where given; atomic."""
    v = np.ascontiguousarray(points, dtype="<f8").reshape(-1, 3)
    n = len(v)
    cols = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if normals is not None:
        cols += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if colors is not None:
        cols += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.empty(n, dtype=cols)
    rec["x"], rec["y"], rec["z"] = v[:, 0], v[:, 1], v[:, 2]
    if normals is not None:
        nr = np.asarray(normals, dtype=np.float32).reshape(n, 3)
        rec["nx"], rec["ny"], rec["nz"] = nr[:, 0], nr[:, 1], nr[:, 2]
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint8).reshape(n, 3)
        rec["red"], rec["green"], rec["blue"] = c[:, 0], c[:, 1], c[:, 2]
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(_ply_header_bytes(n, cols, None if faces is None else len(np.asarray(faces).reshape(-1, 3))))
        fh.write(rec.tobytes())
        if faces is not None:
            fh.write(_face_bytes(faces))


class PlyMeshWriter:
    """A triangle mesh written to a binary PLY piece by piece (float64 vertices, the layout of :func:`write_ply`),
    for meshes no process holds whole: the sizes are given first (they go in the header), then every vertex
    block in order, then every face block. Atomic: the file appears at ``path`` only when :meth:`close` finds
    exactly the announced sizes written; otherwise (an exception, a short write) nothing is left.

    Example::

        with PlyMeshWriter(path, n_vertices, n_faces) as out:
            for v in vertex_blocks:
                out.add_vertices(v)
            for f in face_blocks:
                out.add_faces(f)
    """

    def __init__(self, path, n_vertices: int, n_faces: int):
        if n_vertices < 0 or n_faces < 0:
            raise ValueError(f"PlyMeshWriter: expected sizes >= 0, got {n_vertices} vertices, {n_faces} faces")
        if n_vertices > PLY_MAX_INDEX + 1:
            raise ValueError(f"PlyMeshWriter: expected at most {PLY_MAX_INDEX + 1:,} vertices (a PLY face's int "
                             f"indices), got {n_vertices:,}; write the tiles' meshes instead")
        self.path = Path(path)
        self.n_vertices, self.n_faces = int(n_vertices), int(n_faces)
        self._v = self._f = 0
        self._ctx = atomic_path(self.path)
        self._fh = open(self._ctx.__enter__(), "wb")  # noqa: SIM115  (closed by close(), which also places the file)
        self._fh.write(_ply_header_bytes(self.n_vertices, [("x", "<f8"), ("y", "<f8"), ("z", "<f8")], self.n_faces))

    def add_vertices(self, vertices: np.ndarray) -> None:
        if self._f:
            raise ValueError("PlyMeshWriter: expected every vertex before the first face")
        v = np.ascontiguousarray(vertices, dtype="<f8").reshape(-1, 3)
        if self._v + len(v) > self.n_vertices:
            raise ValueError(f"PlyMeshWriter: expected {self.n_vertices:,} vertices, got more")
        self._fh.write(v.tobytes())
        self._v += len(v)

    def add_faces(self, faces: np.ndarray) -> None:
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if self._v != self.n_vertices:
            raise ValueError(f"PlyMeshWriter: expected {self.n_vertices:,} vertices before the faces, got {self._v:,}")
        if len(f) and (f.min() < 0 or f.max() >= self.n_vertices):
            raise ValueError(f"PlyMeshWriter: expected vertex indices in [0, {self.n_vertices}), got {f.min()} .. {f.max()}")
        if self._f + len(f) > self.n_faces:
            raise ValueError(f"PlyMeshWriter: expected {self.n_faces:,} faces, got more")
        self._fh.write(_face_bytes(f))
        self._f += len(f)

    def close(self, failed: BaseException | None = None) -> None:
        if self._fh is None:
            return
        fh, self._fh = self._fh, None
        fh.close()
        short = failed is None and (self._v, self._f) != (self.n_vertices, self.n_faces)
        err = failed or (ValueError(f"PlyMeshWriter: expected {self.n_vertices:,} vertices and {self.n_faces:,} faces, "
                                    f"got {self._v:,} and {self._f:,}") if short else None)
        if err is None:
            self._ctx.__exit__(None, None, None)
            return
        self._ctx.__exit__(type(err), err, err.__traceback__)  # removes the temporary file
        if short:
            raise err

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(exc)


def read_ply_mesh(path, *, mmap: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (v, 3) float64, faces (f, 3) int32) of a binary PLY mesh in the layout :class:`PlyMeshWriter` and
    :func:`write_ply` (without normals or colours) write; with ``mmap`` the arrays are read-only views of the file
    (a mesh larger than memory). Any other layout: ``ValueError`` (use :func:`read_mesh`)."""
    path = require_regular_file(path, "mesh file")
    with open(path, "rb") as fh:
        head = fh.read(4096)
    end = head.find(b"end_header\n")
    lines = head[:end].decode("ascii", "replace").split("\n") if end > 0 else []
    nv = nf = None
    props = []
    for line in lines:
        w = line.split()
        if w[:2] == ["element", "vertex"]:
            nv = int(w[2])
        elif w[:2] == ["element", "face"]:
            nf = int(w[2])
        elif w[:1] == ["property"]:
            props.append(" ".join(w[1:]))
    want = ["double x", "double y", "double z", "list uchar int vertex_indices"]
    if lines[:2] != ["ply", "format binary_little_endian 1.0"] or props != want or nv is None or nf is None:
        raise ValueError(f"{path}: expected a binary PLY mesh of double x, y, z and int faces, got header {lines}")
    off = end + len("end_header\n")
    size = off + 24 * nv + 13 * nf
    if os.path.getsize(path) != size:
        raise ValueError(f"{path}: expected {size:,} bytes for {nv:,} vertices and {nf:,} faces, got "
                         f"{os.path.getsize(path):,}")
    vrec = np.memmap(path, dtype="<f8", mode="r", offset=off, shape=(nv, 3)) if nv else np.zeros((0, 3))
    frec = (np.memmap(path, dtype=[("n", "u1"), ("i", "<i4", (3,))], mode="r", offset=off + 24 * nv, shape=(nf,))
            if nf else np.zeros(0, dtype=[("n", "u1"), ("i", "<i4", (3,))]))
    if mmap:
        return vrec, frec["i"]
    return np.array(vrec), np.array(frec["i"])


def write_cloud(path, points: np.ndarray, normals: np.ndarray | None = None, colors: np.ndarray | None = None) -> None:
    """Write points (and normals, colours) as PLY (float64, :func:`write_ply`), PCD (Open3D) or PCPNet
    ``.xyz`` (+ ``.normals``), atomically."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".xyz":
        write_xyz(path, points)
        if normals is not None:
            write_normals(path.with_suffix(".normals"), normals)
        return
    if suffix == ".ply":
        write_ply(path, points, normals=normals, colors=colors)
        return
    if suffix != ".pcd":
        raise ValueError(f"{path}: expected a .ply, .pcd or .xyz output path, got suffix {suffix!r}")
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64) / 255.0)
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), pcd):
            raise ValueError(f"{path}: Open3D could not write the cloud")


def save_figure(fig, path: str | os.PathLike) -> None:
    """Write a matplotlib figure as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
