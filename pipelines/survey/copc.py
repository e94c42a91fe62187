"""COPC (Cloud Optimized Point Cloud) survey files read by xy bounds, and a COPC writer for tests and benchmarks.

A COPC file is a LAZ 1.4 file (point formats 6, 7 or 8) whose points are stored as one LAZ chunk per node of an
octree over a cube (the ``copc`` info VLR: center, halfsize, root spacing), with the node table (the hierarchy) in
EVLR pages. A survey tile task can therefore read the points of its core square plus halo straight from the file,
decompressing only the chunks of the nodes whose cubes overlap that box (:func:`read_bounds`), with no partition pass
over the survey.

Reading uses laspy (:class:`laspy.CopcReader` for the header, the info VLR and the root hierarchy page,
:func:`laspy.copc.load_octree_for_query` for the node table, ``lazrs`` for the chunks); writing uses ``copclib``
(the ``copc-lib`` Python bindings, installed with the ``test`` extra), which stores the nodes one gives it:
:func:`write_copc` builds the octree itself.
"""

from __future__ import annotations

import struct
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

#: The COPC point format (6, 7 or 8) a source point format is written as: the same where COPC allows it, else the
#: nearest one holding its fields (RGB -> 7, NIR -> 8; waveform packets are dropped).
COPC_FORMAT = {0: 6, 1: 6, 2: 7, 3: 7, 4: 6, 5: 7, 6: 6, 7: 7, 8: 8, 9: 6, 10: 8}

#: Cells per axis of the finest octree level's grid is capped at 2**21, so that three cell coordinates pack in an int64.
_CELL_BITS = 21

#: What the query box is widened by, in units of the file's scales, before the nodes are chosen (float rounding of
#: the node cubes); the points are then filtered exactly.
_PAD_UNITS = 4.0

#: The point extents copclib's extents VLR holds, by dimension name (those a point format lacks are skipped).
_EXTENT_DIMS = ("intensity", "return_number", "number_of_returns", "scanner_channel", "scan_direction_flag",
                "edge_of_flight_line", "classification", "user_data", "scan_angle", "point_source_id", "gps_time",
                "red", "green", "blue", "nir")


class CopcPoints(NamedTuple):
    """The points of one :func:`read_bounds` query.

    Attributes
    ----------
    points : (n, 3) float64
        Scaled coordinates (``X * scale + offset``, as laspy's ``x``, ``y``, ``z``).
    classes : (n,) uint8 or None
        ASPRS classes (every COPC point format has them, so never None for a valid COPC file; the field is optional
        to match :func:`pipelines.survey.read.read_piece`).
    keys : (n,) int64
        Each point's row in the file: its index in the file's point records, in file order (the order
        ``laspy.read(path)`` gives). It is the same whatever bounds are queried, unique within the file (duplicate
        points have different keys) and lies in ``0 .. point_count - 1``; it identifies a point within one file
        only, and only while the file is unchanged.
    """

    points: np.ndarray
    classes: np.ndarray | None
    keys: np.ndarray


def _read_las_header(path: Path):
    import laspy

    with open(path, "rb") as f:
        return laspy.LasHeader.read_from(f)


def is_copc(path) -> bool:
    """Whether ``path`` is a COPC LAZ file: its header's VLRs hold the COPC info VLR (user_id ``"copc"``, record_id 1).

    Only the header and its VLRs are read, never the points, so the name does not matter (``.copc.laz`` or a plain
    ``.laz`` holding COPC are both recognised).

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    bool
        True for a COPC file; False for any other file, including one that is not LAS/LAZ at all.

    Raises
    ------
    ValueError
        When ``path`` is not an existing file.
    """
    import laspy

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: expected an existing file, got no such file")
    try:
        header = _read_las_header(path)
    except (laspy.errors.LaspyException, OSError, EOFError, ValueError, struct.error):
        return False
    return any(getattr(v, "user_id", None) == "copc" and getattr(v, "record_id", None) == 1 for v in header.vlrs)


class _Hierarchy(NamedTuple):
    """A COPC file's node table, nodes sorted by chunk offset (file order): level, x, y, z (m,) int64 keys, offset
    and byte_size (m,) int64 of the LAZ chunk, count (m,) int64 points, start (m,) int64 row of the node's first
    point; cube_lo (3,) and side (float) of the root cube."""

    level: np.ndarray
    xyz: np.ndarray
    offset: np.ndarray
    byte_size: np.ndarray
    count: np.ndarray
    start: np.ndarray
    cube_lo: np.ndarray
    side: float


@lru_cache(maxsize=16)
def _hierarchy(path: str, size: int, mtime_ns: int) -> _Hierarchy:
    """The node table of the COPC file ``path`` (cached per file identity: path, size and modification time)."""
    import laspy
    from laspy.copc import load_octree_for_query

    with laspy.CopcReader.open(path) as reader:
        info = reader.copc_info
        nodes = [n for n in load_octree_for_query(reader.source, info, reader.root_page) if n.point_count > 0]
        total = int(reader.header.point_count)
    nodes.sort(key=lambda n: n.offset)
    m = len(nodes)
    level = np.fromiter((n.key.level for n in nodes), np.int64, m)
    xyz = np.array([(n.key.x, n.key.y, n.key.z) for n in nodes], dtype=np.int64).reshape(m, 3)
    offset = np.fromiter((n.offset for n in nodes), np.int64, m)
    byte_size = np.fromiter((n.byte_size for n in nodes), np.int64, m)
    count = np.fromiter((n.point_count for n in nodes), np.int64, m)
    if int(count.sum()) != total:
        raise ValueError(f"{path}: expected the COPC hierarchy's nodes to hold the header's {total} points, "
                         f"got {int(count.sum())}")
    start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    cube_lo = np.asarray(info.center, dtype=np.float64) - float(info.halfsize)
    for a in (level, xyz, offset, byte_size, count, start, cube_lo):
        a.setflags(write=False)
    return _Hierarchy(level, xyz, offset, byte_size, count, start, cube_lo, 2.0 * float(info.halfsize))


def _check_box(lo_xy, hi_xy) -> tuple[np.ndarray, np.ndarray]:
    boxes = []
    for name, v in (("lo_xy", lo_xy), ("hi_xy", hi_xy)):
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"read_bounds: expected {name} as 2 numbers (x, y), got {v!r}") from exc
        if a.shape != (2,):
            raise ValueError(f"read_bounds: expected {name} of shape (2,), got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"read_bounds: expected finite {name}, got {a.tolist()}")
        boxes.append(a)
    lo, hi = boxes
    if not (lo < hi).all():
        raise ValueError(f"read_bounds: expected lo_xy < hi_xy on both axes, got lo_xy {lo.tolist()} and hi_xy "
                         f"{hi.tolist()}")
    return lo, hi


def _check_classes(classes) -> np.ndarray | None:
    if classes is None:
        return None
    values = list(classes) if not isinstance(classes, (int, np.integer)) else [classes]
    if not values:
        raise ValueError("read_bounds: expected classes as None or at least one ASPRS class, got none")
    for c in values:
        if isinstance(c, (bool, np.bool_)) or not isinstance(c, (int, np.integer)) or not 0 <= int(c) <= 255:
            raise ValueError(f"read_bounds: expected classes as integers 0..255, got {c!r}")
    return np.unique(np.asarray(values, dtype=np.int64)).astype(np.uint8)


def read_bounds(path, lo_xy, hi_xy, *, classes=None) -> CopcPoints:
    """The points of a COPC file with ``lo_xy <= (x, y) < hi_xy`` (half-open, so that adjacent tiles sharing an edge
    never both take a point on it), optionally only those of some ASPRS classes.

    The nodes read are those whose octree cubes overlap the box widened by a few scale units (the same overlap test
    and node cubes as :meth:`laspy.CopcReader.query`; z is not bounded: every level of detail and the whole z range
    are read), then the points are filtered exactly on their scaled coordinates. Only the chunks of those nodes are
    decompressed, and only their xy, z and classification fields. Works whatever order the points are stored in.

    laspy's ``CopcReader.query`` itself is not used: its result does not say which node each point came from, which
    :attr:`CopcPoints.keys` needs; this does the same two steps (laspy's node walk, ``lazrs`` decompression of the
    chosen chunks).

    Parameters
    ----------
    path : str or os.PathLike
        A COPC LAZ file (any name; see :func:`is_copc`).
    lo_xy, hi_xy : (2,) float
        The box's lower (included) and upper (excluded) x and y, in the file's CRS units; ``lo_xy < hi_xy``.
    classes : iterable of int, optional
        Only points of these ASPRS classes (0..255); None (default) for every class.

    Returns
    -------
    CopcPoints
        ``points`` (n, 3) float64, ``classes`` (n,) uint8, ``keys`` (n,) int64 (each point's row in the file), in
        file order (ascending keys).

    Raises
    ------
    ValueError
        Naming the file when it does not exist, is not a COPC file, or its hierarchy does not hold the header's point
        count; naming the argument for a box that is not two finite numbers each, or not ``lo_xy < hi_xy`` on both
        axes, and for classes that are not integers 0..255.
    """
    import laspy
    import lazrs
    from laspy.point.record import PackedPointRecord, scale_dimension

    path = Path(path)
    lo, hi = _check_box(lo_xy, hi_xy)
    wanted = _check_classes(classes)
    if not is_copc(path):
        raise ValueError(f"{path}: expected a COPC LAZ file (a 'copc' info VLR, user_id 'copc' record_id 1), "
                         f"got a file without one")
    st = path.stat()
    selection = (laspy.DecompressionSelection.XY_RETURNS_CHANNEL | laspy.DecompressionSelection.Z
                 | laspy.DecompressionSelection.CLASSIFICATION)
    try:
        tree = _hierarchy(str(path.resolve()), int(st.st_size), int(st.st_mtime_ns))
        reader = laspy.CopcReader.open(path, decompression_selection=selection)
    except laspy.errors.LaspyException as exc:
        raise ValueError(f"{path}: expected a valid COPC file, got {type(exc).__name__}: {exc}") from exc
    with reader:
        header = reader.header
        scales = np.asarray(header.scales, dtype=np.float64)
        offsets = np.asarray(header.offsets, dtype=np.float64)
        pad = _PAD_UNITS * scales[:2]
        q_lo, q_hi = lo - pad, hi + pad
        side = tree.side / 2.0 ** tree.level  # laspy's VoxelKey.bounds: root mins + key * side, closed on both ends
        n_lo = tree.cube_lo[None, :2] + tree.xyz[:, :2] * side[:, None]
        n_hi = tree.cube_lo[None, :2] + (tree.xyz[:, :2] + 1) * side[:, None]
        hit = np.flatnonzero(((n_lo <= q_hi) & (n_hi >= q_lo)).all(axis=1))
        fmt = header.point_format
        if hit.size == 0:
            empty = np.zeros(0, dtype=np.int64)
            return CopcPoints(np.zeros((0, 3)), np.zeros(0, dtype=np.uint8), empty)
        sizes = tree.byte_size[hit]
        compressed = bytearray(int(sizes.sum()))
        view = memoryview(compressed)
        at = 0
        for o, s in zip(tree.offset[hit].tolist(), sizes.tolist(), strict=True):  # chunks in file order
            reader.source.seek(o)
            got = reader.source.readinto(view[at:at + s])
            if got != s:
                raise ValueError(f"{path}: expected {s} bytes of a node's LAZ chunk at offset {o}, got {got}")
            at += s
        counts = tree.count[hit]
        raw = np.zeros(int(counts.sum()) * fmt.size, dtype=np.uint8)
        chunk_table = list(zip(counts.tolist(), sizes.tolist(), strict=True))
        lazrs.decompress_points_with_chunk_table(compressed, reader.laszip_vlr.record_data, raw, chunk_table,
                                                 reader.decompression_selection)
    rec = PackedPointRecord.from_buffer(raw, fmt).array
    rows = np.repeat(tree.start[hit] - np.cumsum(np.concatenate([[0], counts[:-1]])), counts) \
        + np.arange(int(counts.sum()), dtype=np.int64)
    x = scale_dimension(rec["X"], scales[0], offsets[0])
    y = scale_dimension(rec["Y"], scales[1], offsets[1])
    keep = (x >= lo[0]) & (x < hi[0]) & (y >= lo[1]) & (y < hi[1])
    cls = np.asarray(rec["classification"]).astype(np.uint8)
    if wanted is not None:
        keep &= np.isin(cls, wanted)
    idx = np.flatnonzero(keep)
    pts = np.empty((idx.size, 3))
    pts[:, 0], pts[:, 1] = x[idx], y[idx]
    pts[:, 2] = scale_dimension(rec["Z"][idx], scales[2], offsets[2])
    return CopcPoints(pts, cls[idx], rows[idx].astype(np.int64))


# --------------------------------------------------------------------------------------------------
# Writing (tests and benchmarks)


def _octree(u: np.ndarray, grid: int, max_node_points: int, max_depth: int) -> tuple[np.ndarray, np.ndarray]:
    """Octree node of each point.

    Parameters
    ----------
    u : (n, 3) float64
        Point positions in the root cube, scaled to [0, 1].
    grid, max_node_points, max_depth : int
        See :func:`write_copc`.

    Returns
    -------
    level : (n,) int64
        The depth of each point's node.
    xyz : (n, 3) int64
        The node's key coordinates at that depth.
    """
    n = len(u)
    level = np.full(n, -1, dtype=np.int64)
    xyz = np.zeros((n, 3), dtype=np.int64)
    rest = np.arange(n)  # ascending: "first point" means lowest source row, whatever order the source holds
    for d in range(max_depth + 1):
        cells = grid << d
        c = np.minimum((u[rest] * cells).astype(np.int64), cells - 1)
        node = c // grid
        node_id = (node[:, 0] << (2 * _CELL_BITS)) | (node[:, 1] << _CELL_BITS) | node[:, 2]
        _, inverse, per_node = np.unique(node_id, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        if d == max_depth:
            take = np.ones(len(rest), dtype=bool)
        else:
            cell_id = (c[:, 0] << (2 * _CELL_BITS)) | (c[:, 1] << _CELL_BITS) | c[:, 2]
            _, first = np.unique(cell_id, return_index=True)
            take = per_node[inverse] <= max_node_points  # a node whose points all fit holds them all: a leaf
            take[first] = True  # else the first point of each of its grid cells, the rest go down a level
        level[rest[take]] = d
        xyz[rest[take]] = node[take]
        rest = rest[~take]
        if rest.size == 0:
            break
    return level, xyz


def _copc_record(las, fmt: int) -> np.ndarray:
    """The points of ``las`` as a structured array of the standard COPC point format ``fmt`` (extra bytes dropped)."""
    import laspy

    target = laspy.PointFormat(fmt)
    src = las if las.header.point_format.id == fmt else laspy.convert(las, point_format_id=fmt)
    out = np.zeros(len(las.points), dtype=target.dtype())
    for name in out.dtype.names:
        out[name] = src.points.array[name]
    return out


def write_copc(src_path, dst_path, *, grid: int = 128, max_node_points: int = 100_000) -> Path:
    """Write the points of a LAS/LAZ file as a COPC file, with copclib (``pip install copclib``, the ``test`` extra).

    Every point is kept, with its raw integer X, Y, Z, the same scales and offsets, and the source's CRS as a WKT
    EVLR. Point formats 6, 7 and 8 are kept; others are converted to the nearest COPC format (:data:`COPC_FORMAT`,
    by ``laspy.convert``: x, y, z, intensity, return numbers, classification, flags, gps_time, RGB are carried);
    extra-bytes dimensions and waveform packets are dropped.

    The octree is built here (copclib writes the nodes it is given): the root cube starts at the points' minimum and
    its side is their largest extent. Going down from the root, a node whose remaining points number at most
    ``max_node_points`` holds them all (a leaf); otherwise it holds the first point (lowest source row) of each cell of
    a ``grid`` ** 3 grid over its cube, and the other points go to its eight children. The depth is capped where the
    finest grid reaches 2**21 cells per axis (14 levels for ``grid`` 128); nodes at the cap hold all their points.
    Every node holding points thus has a parent holding points, nodes hold points inside their cubes, and the root
    spacing is side / ``grid``. All nodes are in the root hierarchy page; the chunks are written by level, then key.

    Parameters
    ----------
    src_path : str or os.PathLike
        A LAS/LAZ file laspy reads, holding at least one point; read whole.
    dst_path : str or os.PathLike
        The COPC file to write (overwritten); conventionally named ``*.copc.laz``.
    grid : int, optional
        Grid cells per axis of a node (1 .. 2**21; default 128, as untwine and PDAL).
    max_node_points : int, optional
        The most points a node may hold and still take all the points under it (default 100 000).

    Returns
    -------
    Path
        ``dst_path``.

    Raises
    ------
    ValueError
        For a source laspy cannot read or without points, or ``grid`` / ``max_node_points`` out of range.
    """
    import copclib as copc
    import laspy

    from adafit.data.survey import _crs_wkt

    src_path, dst_path = Path(src_path), Path(dst_path)
    if isinstance(grid, bool) or not isinstance(grid, (int, np.integer)) or not 1 <= grid <= 2**_CELL_BITS:
        raise ValueError(f"write_copc: expected grid as an integer 1..{2**_CELL_BITS}, got {grid!r}")
    if isinstance(max_node_points, bool) or not isinstance(max_node_points, (int, np.integer)) or max_node_points < 1:
        raise ValueError(f"write_copc: expected max_node_points as a positive integer, got {max_node_points!r}")
    try:
        las = laspy.read(src_path)
    except (laspy.errors.LaspyException, OSError) as exc:
        raise ValueError(f"{src_path}: expected a LAS/LAZ file laspy can read, got {type(exc).__name__}: {exc}") from exc
    n = len(las.points)
    if n == 0:
        raise ValueError(f"{src_path}: expected a LAS/LAZ file with points, got none")
    src_fmt = int(las.header.point_format.id)
    if src_fmt not in COPC_FORMAT:
        raise ValueError(f"{src_path}: expected a point format 0..10, got {src_fmt}")
    fmt = COPC_FORMAT[src_fmt]
    rec = _copc_record(las, fmt)
    scales = np.asarray(las.header.scales, dtype=np.float64)
    offsets = np.asarray(las.header.offsets, dtype=np.float64)
    p = np.stack([rec[a] * scales[j] + offsets[j] for j, a in enumerate("XYZ")], axis=1)
    mins, maxs = p.min(axis=0), p.max(axis=0)
    span = float((maxs - mins).max())
    if span <= 0:
        span = float(scales.max())  # every point at one place: a cube of one scale unit
    max_depth = max(0, _CELL_BITS - int(np.ceil(np.log2(grid))))
    level, xyz = _octree((p - mins) / span, int(grid), int(max_node_points), max_depth)

    cfg = copc.CopcConfigWriter(fmt, scale=copc.Vector3(*scales.tolist()), offset=copc.Vector3(*offsets.tolist()),
                                wkt=_crs_wkt(las.header) or "", has_extended_stats=False)
    h = cfg.las_header
    h.min, h.max = copc.Vector3(*mins.tolist()), copc.Vector3(*maxs.tolist())
    dims = laspy.ScaleAwarePointRecord(rec, laspy.PointFormat(fmt), scales, offsets)
    ret = np.asarray(dims["return_number"])
    h.points_by_return = [int((ret == r).sum()) for r in range(1, 16)]
    h.global_encoding = int(las.header.global_encoding.value) & 1  # the GPS time type bit; copclib sets the WKT bit
    h.file_source_id = int(las.header.file_source_id)
    h.generating_software = "pipelines.survey.copc"
    info = cfg.copc_info
    info.center_x, info.center_y, info.center_z = (mins + span / 2.0).tolist()
    info.halfsize = span / 2.0
    info.spacing = span / grid
    extents = cfg.copc_extents
    for name in _EXTENT_DIMS:
        if name in dims.point_format.dimension_names:
            v = np.asarray(dims[name])
            e = getattr(extents, name)
            e.minimum, e.maximum = float(v.min()), float(v.max())

    order = np.lexsort((np.arange(n), xyz[:, 2], xyz[:, 1], xyz[:, 0], level))
    lv, kx = level[order], xyz[order]
    cut = np.flatnonzero((np.diff(lv) != 0) | (np.diff(kx, axis=0) != 0).any(axis=1)) + 1
    bounds = np.concatenate([[0], cut, [n]])
    dst_path.parent.mkdir(parents=True, exist_ok=True)
    writer = copc.FileWriter(str(dst_path), cfg)
    try:
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
            key = copc.VoxelKey(int(lv[a]), *(int(k) for k in kx[a]))
            data = np.ascontiguousarray(rec[order[a:b]]).view(np.uint8).reshape(-1).view(np.int8)
            writer.AddNode(key, copc.VectorChar(data))
    finally:
        writer.Close()
    return dst_path
