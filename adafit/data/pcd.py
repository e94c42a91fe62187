"""The Point Cloud Library's PCD format (v0.5-0.7): ``ascii``, ``binary`` and ``binary_compressed``
(LZF) data, any fields, organised clouds and the sensor viewpoint.

Read here rather than through Open3D so that a truncated or malformed file is one clear
``ValueError`` (Open3D logs a warning and returns an empty cloud) and so that what the file says
about its sensor (``VIEWPOINT``, ``WIDTH`` x ``HEIGHT``) reaches the pipelines.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

#: PCD ``TYPE`` letter and ``SIZE`` -> numpy dtype.
_DTYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8",
           ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8"}

#: The identity viewpoint PCL writes when it knows nothing of the sensor.
DEFAULT_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


class PCDHeader(NamedTuple):
    """fields, sizes, types, counts : per field; width, height : organised layout (height 1: unorganised);
    viewpoint : (tx, ty, tz, qw, qx, qy, qz); points : number of rows; data : ascii, binary or binary_compressed."""

    fields: tuple
    sizes: tuple
    types: tuple
    counts: tuple
    width: int
    height: int
    viewpoint: tuple
    points: int
    data: str
    ignored_viewpoint: str | None = None
    """The header's VIEWPOINT text when it was not finite (then ``viewpoint`` is PCL's default), else None."""

    @property
    def organised(self) -> bool:
        return self.height > 1

    @property
    def has_default_viewpoint(self) -> bool:
        return tuple(self.viewpoint) == DEFAULT_VIEWPOINT


class PCDCloud(NamedTuple):
    """points : (n, 3) float64 (all rows, non-finite ones included); colors : (n, 3) uint8 or None;
    normals : (n, 3) float64 or None; header : what the file said."""

    points: np.ndarray
    colors: np.ndarray | None
    normals: np.ndarray | None
    header: PCDHeader


#: The most bytes LZF can make of one input byte. liblzf's stream is a sequence of literal runs (a control
#: byte 0-31 then ctrl + 1 bytes: n + 1 input bytes give n bytes) and back-references (a control byte
#: whose top 3 bits are the length L - 2, plus one offset byte: 2 bytes give at most 8; with L - 2 = 7 a
#: length byte follows: 3 bytes give at most 7 + 255 + 2 = 264). So ``out_len <= 88 * len(data)``.
LZF_MAX_EXPANSION = 88


def lzf_max_output(compressed_size: int) -> int:
    """The most bytes a ``compressed_size``-byte LZF stream can decompress to (:data:`LZF_MAX_EXPANSION`)."""
    return LZF_MAX_EXPANSION * compressed_size


def lzf_decompress(data: bytes, out_len: int, *, name: str = "LZF data") -> bytes:
    """LZF (liblzf) decompression of ``data`` into exactly ``out_len`` bytes; ``out_len`` is checked against
    what ``len(data)`` bytes can hold (:func:`lzf_max_output`) before anything is allocated."""
    if out_len < 0 or out_len > lzf_max_output(len(data)):
        raise ValueError(f"{name}: expected at most {lzf_max_output(len(data))} decompressed bytes from {len(data)} LZF "
                         f"bytes (LZF expands at most {LZF_MAX_EXPANSION}x), the header claims {out_len}")
    out = bytearray(out_len)
    ip = op = 0
    n = len(data)
    while ip < n:
        ctrl = data[ip]
        ip += 1
        if ctrl < 32:  # a run of ctrl + 1 literal bytes
            ln = ctrl + 1
            if ip + ln > n or op + ln > out_len:
                raise ValueError(f"{name}: expected a complete LZF stream, got one that ends inside a literal run")
            out[op:op + ln] = data[ip:ip + ln]
            ip += ln
            op += ln
            continue
        ln = ctrl >> 5
        ref = op - ((ctrl & 0x1F) << 8) - 1
        if ln == 7:
            if ip >= n:
                raise ValueError(f"{name}: expected a complete LZF stream, got one that ends inside a back-reference")
            ln += data[ip]
            ip += 1
        if ip >= n:
            raise ValueError(f"{name}: expected a complete LZF stream, got one that ends inside a back-reference")
        ref -= data[ip]
        ip += 1
        ln += 2
        if ref < 0 or op + ln > out_len:
            raise ValueError(f"{name}: expected a valid LZF stream, got a back-reference outside the data")
        if ref + ln <= op:
            out[op:op + ln] = out[ref:ref + ln]
        else:  # overlapping copy: a repeated pattern of period op - ref
            period = out[ref:op]
            out[op:op + ln] = (period * (ln // len(period) + 1))[:ln]
        op += ln
    if op != out_len:
        raise ValueError(f"{name}: expected {out_len} bytes after decompression, got {op} (truncated file?)")
    return bytes(out)


#: The longest PCD header line read, and the most header lines (a header is a dozen short lines).
_MAX_HEADER_LINE = 1 << 16
_MAX_HEADER_LINES = 1000
#: PCL keeps WIDTH, HEIGHT and POINTS in 32-bit unsigned integers.
MAX_POINTS = 2**32 - 1


def _parse_header(fh, path: Path) -> PCDHeader:
    raw: dict[str, list[str]] = {}
    for _ in range(_MAX_HEADER_LINES):
        line = fh.readline(_MAX_HEADER_LINE)
        if not line:
            raise ValueError(f"{path}: expected a PCD header ending in a DATA line, got end of file")
        if len(line) == _MAX_HEADER_LINE and not line.endswith(b"\n"):
            raise ValueError(f"{path}: expected PCD header lines shorter than {_MAX_HEADER_LINE} bytes, got a longer one "
                             "(not a PCD file?)")
        text = line.decode("ascii", errors="replace").strip()
        if not text or text.startswith("#"):
            continue
        key, *vals = text.split()
        raw[key.upper()] = vals
        if key.upper() == "DATA":
            break
    else:
        raise ValueError(f"{path}: expected a PCD header of at most {_MAX_HEADER_LINES} lines ending in DATA, got no DATA "
                         "line (not a PCD file?)")
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT", "DATA"):
        if key not in raw:
            raise ValueError(f"{path}: expected a {key} line in the PCD header, got none")
    fields = tuple(raw["FIELDS"])
    try:
        sizes = tuple(int(v) for v in raw["SIZE"])
        counts = tuple(int(v) for v in raw.get("COUNT", ["1"] * len(fields)))
        width, height = int(raw["WIDTH"][0]), int(raw["HEIGHT"][0])
        points = int(raw["POINTS"][0]) if "POINTS" in raw else width * height
        viewpoint = tuple(float(v) for v in raw.get("VIEWPOINT", DEFAULT_VIEWPOINT))
    except (ValueError, IndexError) as exc:
        raise ValueError(f"{path}: expected numbers in the PCD header's SIZE/COUNT/WIDTH/HEIGHT/POINTS/VIEWPOINT, "
                         f"could not parse them ({exc})") from None
    types = tuple(t.upper() for t in raw["TYPE"])
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise ValueError(f"{path}: expected as many SIZE, TYPE and COUNT entries as FIELDS ({len(fields)}), got "
                         f"{len(sizes)}, {len(types)} and {len(counts)}")
    for f, t, s, c in zip(fields, types, sizes, counts):
        if (t, s) not in _DTYPES:
            raise ValueError(f"{path}: field {f!r}: expected TYPE F/U/I with SIZE 1/2/4/8, got TYPE {t} SIZE {s}")
        if c < 1 or c > MAX_POINTS:
            raise ValueError(f"{path}: field {f!r}: expected a COUNT from 1 to {MAX_POINTS}, got COUNT {c}")
        if c != 1 and f in ("x", "y", "z", "rgb", "rgba", "normal_x", "normal_y", "normal_z"):
            raise ValueError(f"{path}: field {f!r}: expected COUNT 1, got COUNT {c}")
    if len(viewpoint) != 7:
        raise ValueError(f"{path}: expected 7 VIEWPOINT numbers (tx ty tz qw qx qy qz), got {len(viewpoint)}")
    ignored = None
    if not all(np.isfinite(viewpoint)):  # a pose nobody measured: the points are still good
        ignored, viewpoint = " ".join(raw["VIEWPOINT"]), DEFAULT_VIEWPOINT
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise ValueError(f"{path}: expected fields x, y and z, got FIELDS {' '.join(fields)}")
    if width < 0 or height < 1 or points != width * height:
        raise ValueError(f"{path}: expected POINTS = WIDTH x HEIGHT, got {points} = {width} x {height}")
    if points > MAX_POINTS:
        raise ValueError(f"{path}: expected at most {MAX_POINTS} POINTS (PCL's limit), got {points}")
    data = raw["DATA"][0].lower() if raw["DATA"] else ""
    if data not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"{path}: expected DATA ascii, binary or binary_compressed, got {data or 'nothing'!r}")
    return PCDHeader(fields, sizes, types, counts, width, height, viewpoint, points, data, ignored)


def row_bytes(header: PCDHeader) -> int:
    """Bytes of one point in the binary layouts: the sum of SIZE x COUNT."""
    return sum(s * c for s, c in zip(header.sizes, header.counts))


def _read_body(fh, header: PCDHeader, body_len: int, path: Path) -> bytes:
    """The data section, after checking what the header promises against the ``body_len`` bytes the file has left,
    so that no size read from the header is allocated before it is known to fit."""
    n, row = header.points, row_bytes(header)
    if header.data == "ascii":
        per_row = sum(header.counts)
        if n and 2 * n * per_row - 1 > body_len:  # every value is at least one character and a separator
            raise ValueError(f"{path}: expected {n} rows of {per_row} ascii values (at least {2 * n * per_row - 1} bytes), "
                             f"got {body_len} bytes (truncated file?)")
        return fh.read()
    if header.data == "binary":
        if n * row > body_len:
            raise ValueError(f"{path}: expected {n * row} bytes of binary data ({n} rows of {row}), got {body_len} "
                             "(truncated file?)")
        return fh.read(n * row)
    if body_len < 8:
        raise ValueError(f"{path}: expected the compressed and uncompressed sizes (8 bytes) after DATA, got {body_len} bytes")
    csize, usize = (int(v) for v in np.frombuffer(fh.read(8), dtype="<u4"))
    if usize != n * row:
        raise ValueError(f"{path}: expected {n * row} uncompressed bytes ({n} rows of {row}), the file says {usize}")
    if csize > body_len - 8:
        raise ValueError(f"{path}: expected {csize} compressed bytes, got {body_len - 8} (truncated file?)")
    if usize > lzf_max_output(csize):
        raise ValueError(f"{path}: expected at most {lzf_max_output(csize)} uncompressed bytes from {csize} compressed ones "
                         f"(LZF expands at most {LZF_MAX_EXPANSION}x), the file says {usize}")
    return fh.read(csize)  # the LZF stream; it decompresses to n x row bytes (checked above)


def _columns(header: PCDHeader, body: bytes, path: Path) -> dict[str, np.ndarray]:
    """Each field's values, (n,) or (n, count), from the data section as :func:`_read_body` returns it (for
    ``binary_compressed``: the LZF stream alone)."""
    n = header.points
    dts = [np.dtype(_DTYPES[(t, s)]) for t, s in zip(header.types, header.sizes)]
    row = row_bytes(header)
    cols: dict[str, np.ndarray] = {}
    if header.data == "ascii":
        text = body.decode("ascii", errors="replace").split()
        per_row = sum(header.counts)
        if len(text) < n * per_row:
            raise ValueError(f"{path}: expected {n} rows of {per_row} values, got {len(text)} values (truncated file?)")
        try:
            table = np.array(text[: n * per_row], dtype=np.float64).reshape(n, per_row)
        except ValueError as exc:
            raise ValueError(f"{path}: expected numbers in the ascii data, could not parse them ({exc})") from None
        j = 0
        for f, t, dt, c in zip(header.fields, header.types, dts, header.counts):
            col = table[:, j:j + c]
            if f in ("rgb", "rgba"):  # ascii PCL writes the packed colour as a float or an integer
                col = _ascii_packed(col, dt, f, path)
            elif t != "F":
                col = _ascii_integers(col, dt, f, path)
            cols[f] = col[:, 0] if c == 1 else col
            j += c
        return cols
    if header.data == "binary":
        if len(body) < n * row:
            raise ValueError(f"{path}: expected {n * row} bytes of binary data ({n} rows of {row}), got {len(body)} "
                             "(truncated file?)")
        rec = np.dtype([(f"f{i}", dt, (c,)) for i, (dt, c) in enumerate(zip(dts, header.counts))])
        arr = np.frombuffer(body, dtype=rec, count=n)
        for i, (f, c) in enumerate(zip(header.fields, header.counts)):
            cols[f] = arr[f"f{i}"][:, 0] if c == 1 else arr[f"f{i}"]
        return cols
    flat = lzf_decompress(body, n * row, name=str(path)) if n * row else b""
    off = 0
    for f, dt, s, c in zip(header.fields, dts, header.sizes, header.counts):  # column-major: a field's values together
        col = np.frombuffer(flat, dtype=dt, count=n * c, offset=off)
        cols[f] = col if c == 1 else col.reshape(n, c)
        off += n * s * c
    return cols


def _ascii_integers(col: np.ndarray, dt: np.dtype, field: str, path: Path) -> np.ndarray:
    info = np.iinfo(dt)
    if not (np.isfinite(col).all() and (col == np.round(col)).all() and (col >= info.min).all() and (col <= info.max).all()):
        raise ValueError(f"{path}: field {field!r}: expected integers in {info.min}..{info.max} (TYPE {dt.kind.upper()} "
                         f"SIZE {dt.itemsize}), got other values")
    return col.astype(dt)


def _ascii_packed(col: np.ndarray, dt: np.dtype, field: str, path: Path) -> np.ndarray:
    if dt.kind == "f":
        return np.ascontiguousarray(col, dtype=np.float32).view(np.uint32)
    return _ascii_integers(col, np.dtype(np.uint32) if dt.itemsize <= 4 else dt, field, path).astype(np.uint32)


def _unpack_rgb(values: np.ndarray) -> np.ndarray:
    """Packed PCL colours (float32 bit patterns or uint32 0xAARRGGBB) -> (n, 3) uint8."""
    v = np.ascontiguousarray(values)
    if v.dtype.kind == "f":
        v = v.astype(np.float32).view(np.uint32)
    v = v.astype(np.uint32)
    return np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=1).astype(np.uint8)


def read_pcd(path) -> PCDCloud:
    """All rows of a PCD file: points (float64, NaN rows kept), colours and normals where present."""
    from adafit.data.io import require_regular_file

    path = require_regular_file(path, "PCD file")
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        header = _parse_header(fh, path)
        body = _read_body(fh, header, size - fh.tell(), path)
    cols = _columns(header, body, path)
    with np.errstate(invalid="ignore"):  # a signalling NaN in float32 data sets the invalid flag as it is widened
        pts = np.stack([np.asarray(cols[c], dtype=np.float64) for c in "xyz"], axis=1)
    colors = None
    for key in ("rgb", "rgba"):
        if key in cols:
            colors = _unpack_rgb(cols[key])
            break
    normals = None
    if all(f"normal_{c}" in cols for c in "xyz"):
        with np.errstate(invalid="ignore"):
            normals = np.stack([np.asarray(cols[f"normal_{c}"], dtype=np.float64) for c in "xyz"], axis=1)
    return PCDCloud(pts, colors, normals, header)


def write_pcd(path, points: np.ndarray, *, colors: np.ndarray | None = None, data: str = "binary",
              width: int | None = None, height: int = 1, viewpoint: tuple = DEFAULT_VIEWPOINT) -> None:
    """Write float32 x y z (and packed rgb) as PCD ``ascii`` or ``binary`` (tests and tools; not atomic)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    n = len(pts)
    width = n // height if width is None else width
    fields = ["x", "y", "z"] + (["rgb"] if colors is not None else [])
    cols = [pts[:, 0], pts[:, 1], pts[:, 2]]
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint32)
        cols.append(((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).astype(np.uint32).view(np.float32))
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
            f"FIELDS {' '.join(fields)}\nSIZE {' '.join('4' * len(fields))}\nTYPE {' '.join('F' * len(fields))}\n"
            f"COUNT {' '.join('1' * len(fields))}\nWIDTH {width}\nHEIGHT {height}\n"
            f"VIEWPOINT {' '.join(repr(float(v)) for v in viewpoint)}\nPOINTS {n}\nDATA {data}\n")
    table = np.stack(cols, axis=1).astype(np.float32)
    with open(path, "wb") as fh:
        fh.write(head.encode())
        if data == "binary":
            fh.write(table.tobytes())
        elif data == "ascii":
            for r in range(n):
                vals = [repr(float(v)) for v in table[r]]
                fh.write((" ".join(vals) + "\n").encode())
        else:
            raise ValueError(f"write_pcd: expected data ascii or binary, got {data!r}")
