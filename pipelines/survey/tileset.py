"""A tiled survey mesh as OGC 3D Tiles 1.1: ``tileset.json`` and one binary glTF 2.0 file (GLB) a tile.

Layout of the folder :func:`write_tileset` writes (content uris are relative to ``tileset.json``)::

    tileset.json
    tiles/leaf_c{ix:03d}_r{iy:03d}.glb    the job's tile in column ix, row iy at full detail (geometricError 0)
    tiles/L{level}_c{i:03d}_r{j:03d}.glb  a parent on level ``level`` >= 1, column i, row j of that level's grid

**Tree**: a quadtree over the job's tile grid (the grid's lowest column and row are its origin). A level-L node
covers the leaves ``(i * 2**L .. (i + 1) * 2**L - 1, j * 2**L ..)``; each parent's content is its (up to 2 x 2)
children's contents merged and decimated by vertex clustering at the level's voxel ``v_L = v_1 * 2**(L - 1)``, so
a parent holds about as many faces as one leaf; the root (the one node of the top level) covers everything, and
there are always at least two levels (one tile: a decimated root over the full tile). ``refine`` is
``"REPLACE"``. Building a parent needs only its children's contents (already decimated), never the block:
:func:`write_tileset` visits the tree depth first, loads one leaf at a time and keeps only the decimated copies
still waiting for their parent (at most four a level).

**Scale**: the first leaf loaded sets ``v_1 = sqrt(8 S / F)`` (``S`` its surface area, ``F`` ``leaf_faces_hint``
or its face count). A triangulated surface of spacing ``h`` has ``F = 2 S / h**2`` faces, so ``v_1 = 2 h``: four
leaves like it clustered at ``v_1`` hold about ``F`` faces, and each level up the same again.

**Geometric error** of a level-L parent: ``sqrt(3) * v_L``, the voxel's diagonal. The clustering is on the
lattice of multiples of the voxel in CRS coordinates (:func:`decimate`), and a level's voxels are unions of 2 x 2 x 2
of the level below's, so every vertex of a parent's content lies in the same level-L voxel as each full-detail
vertex it stands for: none is farther from them than the diagonal. Leaves have 0. The tileset's own error is the
block's bounding-box diagonal (at least twice the root's). The same lattice makes the children's borders fuse in
their parent's content (decimated apart, merged, clustered again at the parent's voxel).

**Frames**: every GLB's vertices are relative to its node's centre (the middle of the node's bounds in x and y,
the mean height of the leaves' vertices under it in z), so float32 keeps them to 0.1 mm or better in tiles up to
2 km across. Each node's ``transform`` is the translation from its parent's centre to its own; the
root's centre is the block's centre, and the root's ``transform`` (:func:`enu_transform`) maps that block frame
(CRS coordinates minus the block centre) to ECEF (EPSG:4978) metres, an affine map from the finite-difference
Jacobian of the CRS at the centre (so feet and grid convergence are handled). Being affine, it leaves out the
earth's curvature across the block: ``d**2 / (2 R)``, 3 mm at 200 m, 8 cm at 1 km from the centre. Without a CRS
there is no root transform and the tileset is in block-local coordinates (``extras.adafit.center`` says where
their origin is). Bounding volumes are ``box`` es (centre and three half-axes) in each node's frame; a child's box
lies inside its parent's.

glTF is y-up and 3D Tiles turns glTF content y-up to z-up, so positions (and normals) are stored as
``(x, z, -y)`` of the z-up local frame.

Files are written atomically (a temporary name, then ``os.replace``), ``tileset.json`` last.
"""

from __future__ import annotations

import json
import math
import operator
import os
import struct
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from pipelines.report_page import cluster_vertices

GENERATOR = "adafit-normals"
TILESET_VERSION = "1.1"
ERROR_PER_VOXEL = math.sqrt(3.0)  # a level's geometricError is this times its voxel (see the module notes)
MIN_HALF_EXTENT = 0.005  # CRS units: a flat tile's box still has this half-thickness (1 cm boxes at least)

_GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A  # "JSON"
_CHUNK_BIN = 0x004E4942  # "BIN\0"
_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_DTYPES = {_FLOAT: np.float32, _UBYTE: np.uint8, _USHORT: np.uint16, _UINT: np.uint32}


# ---------------------------------------------------------------------------------------------------------------
# input checks


def _points(name: str, a, *, allow_empty: bool = False) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"expected {name} of shape (n, 3), got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"expected {name} as numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if len(arr) == 0 and not allow_empty:
        raise ValueError(f"expected at least one of {name}, got none (an empty mesh)")
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).any(1).sum())
        raise ValueError(f"expected finite {name}, got {bad} rows with NaN or infinity")
    return arr


def _faces(f, n_vertices: int, *, allow_empty: bool = False) -> np.ndarray:
    arr = np.asarray(f)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"expected faces of shape (f, 3), got shape {arr.shape}")
    if len(arr) == 0:
        if not allow_empty:
            raise ValueError("expected at least one face, got none (an empty mesh)")
        return np.zeros((0, 3), np.int64)
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"expected integer vertex indices in faces, got dtype {arr.dtype}")
    arr = arr.astype(np.int64, copy=False)
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0 or hi >= n_vertices:
        raise ValueError(f"expected face indices in 0..{n_vertices - 1} (the vertices given), got {lo}..{hi}")
    return arr


def _positive(name: str, x) -> float:
    try:
        val = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"expected {name} as a positive number, got {x!r}") from None
    if not (math.isfinite(val) and val > 0):
        raise ValueError(f"expected {name} as a positive finite number, got {x!r}")
    return val


# ---------------------------------------------------------------------------------------------------------------
# glTF


def _to_gltf(a: np.ndarray) -> np.ndarray:
    """z-up (x, y, z) as glTF's y-up (x, z, -y)."""
    return np.stack([a[:, 0], a[:, 2], -a[:, 1]], 1)


def _pad(b: bytes, fill: bytes) -> bytes:
    return b + fill * (-len(b) % 4)


def glb_bytes(vertices, faces, *, normals=None, colors=None) -> bytes:
    """One triangle mesh as a binary glTF 2.0 file (GLB).

    Parameters
    ----------
    vertices : (v, 3) float array
        Positions in the tile's local z-up frame (already relative to the tile's centre, so float32 keeps them to
        well under a millimetre); stored as float32 ``(x, z, -y)`` (glTF is y-up) with the accessor's min and max.
    faces : (f, 3) int array
        Vertex indices, counter-clockwise seen from the front; stored as uint32.
    normals : (v, 3) float array, optional
        Per-vertex normals in the same z-up frame; normalised here (a zero or non-finite one is an error).
    colors : (v, 3) or (v, 4) uint8 array, optional
        sRGB(A) per vertex; stored as normalised unsigned bytes (``COLOR_0``), RGB with a 4-byte stride.

    Returns
    -------
    bytes
        The GLB: one scene, one node, one mesh with one triangle primitive and one PBR material (metallic 0,
        roughness 1, double sided); buffer views 4-byte aligned, the JSON chunk padded with spaces and the BIN
        chunk with zeros.
    """
    v = _points("vertices", vertices)
    f = _faces(faces, len(v))
    if len(v) > 2**32 - 1:
        raise ValueError(f"expected fewer than 2**32 - 1 vertices (uint32 indices), got {len(v)}")
    pos = _to_gltf(v).astype(np.float32)
    if not np.isfinite(pos).all():
        raise ValueError("expected vertices within float32's range (relative to the tile's centre), got overflow")
    blobs: list[tuple[bytes, int, int | None]] = []  # (data, target, byteStride)
    accessors: list[dict] = []
    attributes: dict[str, int] = {}

    def add(data: np.ndarray, target: int, accessor: dict, stride: int | None = None) -> int:
        accessor["bufferView"] = len(blobs)
        accessor["byteOffset"] = 0
        blobs.append((np.ascontiguousarray(data).tobytes(), target, stride))
        accessors.append(accessor)
        return len(accessors) - 1

    attributes["POSITION"] = add(pos, _ARRAY_BUFFER, {
        "componentType": _FLOAT, "count": len(pos), "type": "VEC3",
        "min": [float(x) for x in pos.min(0)], "max": [float(x) for x in pos.max(0)]})
    if normals is not None:
        n = _points("normals", normals)
        if n.shape != v.shape:
            raise ValueError(f"expected one normal per vertex, shape {v.shape}, got shape {n.shape}")
        length = np.linalg.norm(n, axis=1)
        if (length < 1e-12).any():
            raise ValueError(f"expected non-zero normals, got {int((length < 1e-12).sum())} of length zero")
        attributes["NORMAL"] = add(_to_gltf(n / length[:, None]).astype(np.float32), _ARRAY_BUFFER,
                                   {"componentType": _FLOAT, "count": len(n), "type": "VEC3"})
    if colors is not None:
        c = np.asarray(colors)
        if c.ndim != 2 or c.shape[0] != len(v) or c.shape[1] not in (3, 4):
            raise ValueError(f"expected colors of shape ({len(v)}, 3) or ({len(v)}, 4), got shape {c.shape}")
        if not np.issubdtype(c.dtype, np.integer):
            raise ValueError(f"expected colors as integers 0..255 (uint8), got dtype {c.dtype}")
        if len(c) and (c.min() < 0 or c.max() > 255):
            raise ValueError(f"expected colors in 0..255, got {int(c.min())}..{int(c.max())}")
        packed = np.zeros((len(c), 4), np.uint8)  # 4-byte elements: the spec's alignment for vertex attributes
        packed[:, : c.shape[1]] = c
        attributes["COLOR_0"] = add(packed, _ARRAY_BUFFER, {"componentType": _UBYTE, "normalized": True,
                                                            "count": len(c), "type": f"VEC{c.shape[1]}"}, 4)
    indices = add(f.astype(np.uint32).ravel(), _ELEMENT_ARRAY_BUFFER,
                  {"componentType": _UINT, "count": int(f.size), "type": "SCALAR"})

    views, body = [], bytearray()
    for data, target, stride in blobs:
        view = {"buffer": 0, "byteOffset": len(body), "byteLength": len(data), "target": target}
        if stride is not None:
            view["byteStride"] = stride
        views.append(view)
        body += _pad(data, b"\0")
    base = 1.0 if colors is not None else 0.8
    doc = {
        "asset": {"version": "2.0", "generator": GENERATOR},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": indices, "material": 0, "mode": 4}]}],
        "materials": [{"name": "default", "doubleSided": True, "pbrMetallicRoughness": {
            "baseColorFactor": [base, base, base, 1.0], "metallicFactor": 0.0, "roughnessFactor": 1.0}}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(body)}],
    }
    js = _pad(json.dumps(doc, separators=(",", ":")).encode(), b" ")
    bin_chunk = bytes(body)
    total = 12 + 8 + len(js) + 8 + len(bin_chunk)
    return b"".join([struct.pack("<III", _GLB_MAGIC, 2, total), struct.pack("<II", len(js), _CHUNK_JSON), js,
                     struct.pack("<II", len(bin_chunk), _CHUNK_BIN), bin_chunk])


def _accessor_array(doc: dict, bin_chunk: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(_DTYPES[acc["componentType"]])
    comps, count = _COMPONENTS[acc["type"]], acc["count"]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = view.get("byteStride") or dtype.itemsize * comps
    if count == 0:
        return np.zeros((0, comps), dtype)
    need = stride * (count - 1) + dtype.itemsize * comps
    if start + need > len(bin_chunk):
        raise ValueError(f"expected accessor {index}'s {need} bytes at {start} inside the {len(bin_chunk)}-byte BIN chunk")
    raw = np.frombuffer(bin_chunk, np.uint8, count=need, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(count, dtype.itemsize * comps), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, comps)


def read_glb(data: bytes) -> tuple[dict, np.ndarray, np.ndarray]:
    """The inverse of :func:`glb_bytes` (for tests and checks): the first primitive of the first mesh.

    Parameters
    ----------
    data : bytes
        A GLB file's contents.

    Returns
    -------
    doc : dict
        The glTF JSON.
    positions : (v, 3) float32 array
        ``POSITION`` turned back to the z-up frame (``(x, -z, y)`` of glTF's).
    faces : (f, 3) int64 array
        The triangle indices.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ValueError(f"expected the GLB as bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < 20:
        raise ValueError(f"expected a GLB of at least 20 bytes, got {len(data)}")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2:
        raise ValueError(f"expected a glTF 2 binary (magic 'glTF', version 2), got magic {magic:#x}, version {version}")
    if length != len(data):
        raise ValueError(f"expected {length} bytes (the GLB header's length), got {len(data)}")
    chunks, at = {}, 12
    while at + 8 <= length:
        size, kind = struct.unpack_from("<II", data, at)
        chunks.setdefault(kind, data[at + 8: at + 8 + size])
        at += 8 + size
    if _CHUNK_JSON not in chunks:
        raise ValueError("expected a JSON chunk in the GLB, got none")
    doc = json.loads(chunks[_CHUNK_JSON].decode())
    prim = doc["meshes"][0]["primitives"][0]
    bin_chunk = chunks.get(_CHUNK_BIN, b"")
    pos = _accessor_array(doc, bin_chunk, prim["attributes"]["POSITION"]).astype(np.float32)
    idx = _accessor_array(doc, bin_chunk, prim["indices"]).astype(np.int64).reshape(-1, 3)
    return doc, np.stack([pos[:, 0], -pos[:, 2], pos[:, 1]], 1), idx


# ---------------------------------------------------------------------------------------------------------------
# meshes


def _compact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drops the vertices no face uses."""
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    if used.all():
        return v, f
    new = np.cumsum(used) - 1
    return v[used], new[f]


def decimate(vertices, faces, voxel) -> tuple[np.ndarray, np.ndarray]:
    """A mesh simplified by vertex clustering (:func:`pipelines.report_page.cluster_vertices`) on the lattice of
    multiples of ``voxel`` (in the vertices' own coordinates, not from their minimum): neighbouring tiles decimated
    apart and merged again at the same voxel (:func:`parent_mesh`) fuse along their shared border, decimating
    again at the same voxel changes nothing, and voxels of ``2 * voxel`` are unions of 2 x 2 x 2 of these, so the
    levels of a tileset nest.

    Parameters
    ----------
    vertices : (v, 3) float array
    faces : (f, 3) int array
        May be empty (then so is the result).
    voxel : float
        The cluster size, in the vertices' units: every vertex stays in its voxel, so it moves at most
        ``sqrt(3) * voxel``.

    Returns
    -------
    vertices : (v', 3) float64 array
        The clusters' means that some face still uses.
    faces : (f', 3) int64 array
        The faces that did not collapse, each once.
    """
    v = _points("vertices", vertices, allow_empty=True)
    f = _faces(faces, len(v), allow_empty=True)
    size = _positive("voxel", voxel)
    if len(f) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    v, f = _compact(v, f)
    # cluster_vertices starts its grid at the vertices' minimum: an unused vertex one voxel below the lattice point
    # under it puts the grid on the lattice of multiples of ``voxel`` (alone in its voxel, it is dropped after)
    lattice = (np.floor(v.min(0) / size) - 1.0) * size
    nv, nf, _, _ = cluster_vertices(np.vstack([lattice, v]), f + 1, size)
    if len(nf) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return _compact(np.asarray(nv, np.float64), np.asarray(nf, np.int64))


def parent_mesh(children: Sequence[tuple[np.ndarray, np.ndarray]], voxel) -> tuple[np.ndarray, np.ndarray]:
    """A parent tile's content: its children's meshes merged and decimated at the parent's voxel (on the lattice
    of :func:`decimate`, so the children's borders along their cuts fuse, decimated apart as they were).

    Parameters
    ----------
    children : list of 1 to 4 (vertices (v_i, 3), faces (f_i, 3))
        The children's contents (leaves: full or already decimated; parents: their contents), in one frame.
    voxel : float
        The parent level's clustering voxel.

    Returns
    -------
    vertices : (v, 3) float64 array
    faces : (f, 3) int64 array
        Possibly empty where every face collapsed.
    """
    if not isinstance(children, Sequence) or not 1 <= len(children) <= 4:
        got = len(children) if isinstance(children, Sequence) else type(children).__name__
        raise ValueError(f"expected a list of 1 to 4 children's (vertices, faces), got {got}")
    vs, fs, offset = [], [], 0
    for k, child in enumerate(children):
        if not isinstance(child, (tuple, list)) or len(child) != 2:
            raise ValueError(f"expected child {k} as (vertices, faces), got {type(child).__name__}")
        v = _points(f"child {k}'s vertices", child[0], allow_empty=True)
        f = _faces(child[1], len(v), allow_empty=True)
        vs.append(v)
        fs.append(f + offset)
        offset += len(v)
    return decimate(np.concatenate(vs), np.concatenate(fs), voxel)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, (v, 3), of a mesh ((v, 3) vertices, (f, 3) faces); a vertex without a
    face of non-zero area gets +z. At a tile's cut they see that tile's faces only."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    length = np.linalg.norm(n, axis=1)
    out = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    ok = length > 1e-300
    out[ok] = n[ok] / length[ok, None]
    return out


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """The summed area of the (f, 3) faces over the (v, 3) vertices, in square units."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    return float(0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())


# ---------------------------------------------------------------------------------------------------------------
# georeference


def _crs(crs_wkt):
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    try:
        crs = CRS.from_user_input(crs_wkt)
    except (CRSError, TypeError) as e:
        raise ValueError(f"expected a CRS pyproj can read (WKT, EPSG:n, PROJ string), got {str(crs_wkt)[:80]!r}: {e}") from None
    if not crs.is_projected:
        raise ValueError(f"expected a projected CRS (or a compound one with a projected part), got {crs.type_name} "
                         f"{crs.name!r}")
    return crs


def enu_transform(center, crs_wkt) -> np.ndarray | None:
    """The 3D Tiles root transform: the block's local frame (CRS coordinates minus ``center``) to ECEF metres.

    Parameters
    ----------
    center : (3,) float array
        The local frame's origin in the CRS (x, y and height in the CRS's units).
    crs_wkt : str or None
        The CRS (WKT, or anything ``pyproj.CRS.from_user_input`` reads: ``"EPSG:32610"``); projected, optionally
        compound with a vertical CRS. Empty or None: no georeference.

    Returns
    -------
    (4, 4) float64 array or None
        ``[J | t]``: ``t`` the centre in EPSG:4978; J's first two columns the ECEF change per unit of x and y
        (central differences of pyproj's transform over ±10 m, so the projection's scale, its units and the grid
        convergence are in them); the third the ellipsoid's up at the centre times the vertical unit in metres
        (the vertical CRS's axis, or the horizontal axes' unit where there is no vertical CRS). None without a
        CRS. The map is affine: it leaves out the earth's curvature, ``d**2 / (2 R)`` at a distance d.
    """
    if crs_wkt is None or (isinstance(crs_wkt, str) and not crs_wkt.strip()):
        return None
    c = np.asarray(center, dtype=np.float64) if not isinstance(center, str) else None
    if c is None or c.shape != (3,) or not np.isfinite(c).all():
        raise ValueError(f"expected center as 3 finite numbers (x, y, z in the CRS), got {center!r}")
    from pyproj import Transformer

    crs = _crs(crs_wkt)
    axes = crs.axis_info
    horiz = [a.unit_conversion_factor for a in axes if a.direction.lower() in ("east", "north", "west", "south")]
    up = [a.unit_conversion_factor for a in axes if a.direction.lower() == "up"]
    h_factor = horiz[0] if horiz else 1.0
    v_factor = up[0] if up else h_factor
    three_d = bool(up)  # a 3D CRS: pyproj reads z in its vertical unit; a 2D one: z goes in as metres
    to_ecef = Transformer.from_crs(crs, "EPSG:4978", always_xy=True)

    def ecef(x, y, z):
        p = np.array(to_ecef.transform(x, y, z if three_d else z * v_factor), dtype=np.float64)
        if not np.isfinite(p).all():
            raise ValueError(f"expected pyproj to place ({x}, {y}, {z}) of {crs.name!r} on the earth, got {p}")
        return p

    d = 10.0 / h_factor  # 10 m in the CRS's units
    t = ecef(*c)
    jx = (ecef(c[0] + d, c[1], c[2]) - ecef(c[0] - d, c[1], c[2])) / (2 * d)
    jy = (ecef(c[0], c[1] + d, c[2]) - ecef(c[0], c[1] - d, c[2])) / (2 * d)
    lon, lat = np.radians(Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(*t)[:2])
    jz = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)]) * v_factor
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = jx, jy, jz, t
    return m


# ---------------------------------------------------------------------------------------------------------------
# the tileset


class TilesetNode(NamedTuple):
    """One tile of the tree, in CRS coordinates (tileset_json turns them into each node's frame).

    level: 0 for the job's tiles (leaves), the root's is the highest. ix, iy: the column and row on the level's
    grid (leaves: the job's own). uri: its content relative to tileset.json, None for none. center: (3,) its frame's
    origin; its GLB's vertices are relative to it. lo, hi: (3,) the bounds of its content and every descendant's
    (flat extents widened to ``2 * MIN_HALF_EXTENT``). geometric_error: 0 for a leaf. faces: its content's face
    count. children: its child nodes."""

    level: int
    ix: int
    iy: int
    uri: str | None
    center: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    geometric_error: float
    faces: int
    children: tuple[TilesetNode, ...] = ()


def _column_major(m: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(m, np.float64).flatten(order="F")]


def _box(node: TilesetNode) -> list[float]:
    mid = (node.lo + node.hi) / 2 - node.center
    half = (node.hi - node.lo) / 2
    return [float(mid[0]), float(mid[1]), float(mid[2]),
            float(half[0]), 0.0, 0.0, 0.0, float(half[1]), 0.0, 0.0, 0.0, float(half[2])]


def tileset_json(root_node: TilesetNode, transform: np.ndarray | None = None) -> dict:
    """The ``tileset.json`` document (3D Tiles 1.1) for a tree of :class:`TilesetNode`.

    Parameters
    ----------
    root_node : TilesetNode
        The tree; its ``center`` is the block frame's origin.
    transform : (4, 4) float array or None
        The root's transform (block frame to ECEF, :func:`enu_transform`), written column-major; None: local.

    Returns
    -------
    dict
        ``asset`` ``{"version": "1.1"}``, ``geometricError``, ``root`` (boxes in each node's frame, each child's
        ``transform`` the translation from its parent's centre to its own, ``refine`` REPLACE) and
        ``extras.adafit`` (``generator``, ``center``: the block frame's origin in the CRS, ``frame``).
    """
    if not isinstance(root_node, TilesetNode):
        raise ValueError(f"expected the root as a TilesetNode, got {type(root_node).__name__}")
    if transform is not None:
        transform = np.asarray(transform, np.float64)
        if transform.shape != (4, 4) or not np.isfinite(transform).all():
            raise ValueError(f"expected the transform as a finite (4, 4) matrix, got shape {transform.shape}")

    def node_json(n: TilesetNode, parent_center: np.ndarray | None) -> dict:
        out: dict = {"boundingVolume": {"box": _box(n)}, "geometricError": float(n.geometric_error), "refine": "REPLACE"}
        if parent_center is not None and np.any(n.center != parent_center):
            t = np.eye(4)
            t[:3, 3] = n.center - parent_center
            out["transform"] = _column_major(t)
        if n.uri is not None:
            out["content"] = {"uri": n.uri}
        if n.children:
            out["children"] = [node_json(c, n.center) for c in n.children]
        return out

    root = node_json(root_node, None)
    if transform is not None:
        root = {"transform": _column_major(transform), **root}
    diagonal = float(np.linalg.norm(root_node.hi - root_node.lo))
    return {"asset": {"version": TILESET_VERSION},
            "geometricError": max(diagonal, 2.0 * float(root_node.geometric_error)),
            "root": root,
            "extras": {"adafit": {"generator": GENERATOR, "center": [float(x) for x in root_node.center],
                                  "frame": "ECEF by root.transform" if transform is not None else "local"}}}


def leaf_uri(ix: int, iy: int) -> str:
    return f"tiles/leaf_c{ix:03d}_r{iy:03d}.glb"


def parent_uri(level: int, i: int, j: int) -> str:
    return f"tiles/L{level}_c{i:03d}_r{j:03d}.glb"


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _widen(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mid, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, MIN_HALF_EXTENT)
    return np.minimum(lo, mid - half), np.maximum(hi, mid + half)


def _key(k) -> tuple[int, int]:
    try:
        ix, iy = k
        return operator.index(ix), operator.index(iy)
    except (TypeError, ValueError):
        raise ValueError(f"expected each leaf's key as (column, row) integers, got {k!r}") from None


def level_voxel(vertices: np.ndarray, faces: np.ndarray, faces_hint: int | None = None) -> float:
    """The level-1 voxel of a tileset whose leaves look like this one ((v, 3), (f, 3)): a parent of four leaves
    decimated at it holds about ``faces_hint`` faces (default: this leaf's count); it doubles per level."""
    v, f = _compact(_points("leaf vertices", vertices), _faces(faces, len(vertices)))
    area = surface_area(v, f)
    if area <= 0:
        ext = v.max(0) - v.min(0)
        area = float(ext[:2].max() ** 2)
        if area <= 0:
            raise ValueError("expected a leaf with some extent, got all its vertices in one point")
    return math.sqrt(8.0 * area / (faces_hint or len(f)))


def leaf_node(folder, key: tuple[int, int], vertices: np.ndarray, faces: np.ndarray, voxel: float):
    """Write one leaf's GLB (full detail, relative to its centre) into ``folder/tiles``; returns (its
    :class:`TilesetNode`, its mesh decimated at the level-1 ``voxel`` (CRS), (sum of z, vertex count)): what its
    parent needs, and nothing of the other leaves."""
    folder = Path(folder)
    v, f = _compact(_points(f"leaf {key}'s vertices", vertices), _faces(faces, len(vertices)))
    lo, hi = _widen(v.min(0), v.max(0))
    center = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, v[:, 2].mean()])
    local = v - center
    _write_atomic(folder / leaf_uri(*key), glb_bytes(local, f, normals=vertex_normals(local, f)))
    node = TilesetNode(0, key[0], key[1], leaf_uri(*key), center, lo, hi, 0.0, len(f))
    return node, decimate(v, f, voxel), (float(v[:, 2].sum()), len(v))


def parent_node(folder, level: int, i: int, j: int, kids: list, voxel: float):
    """Write the parent (``level`` >= 1, index ``i``, ``j``) of up to four children (what :func:`leaf_node` or this
    returned for them): their decimated meshes merged and decimated at ``voxel * 2 ** (level - 1)``; returns the
    same triple for its own parent."""
    folder = Path(folder)
    vox = voxel * 2.0 ** (level - 1)
    v, f = parent_mesh([k[1] for k in kids], vox)
    lo = np.min([k[0].lo for k in kids], axis=0)
    hi = np.max([k[0].hi for k in kids], axis=0)
    zsum, count = sum(k[2][0] for k in kids), sum(k[2][1] for k in kids)
    center = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, zsum / count])
    uri = None
    if len(f):
        uri = parent_uri(level, i, j)
        local = v - center
        _write_atomic(folder / uri, glb_bytes(local, f, normals=vertex_normals(local, f)))
    node = TilesetNode(level, i, j, uri, center, lo, hi, ERROR_PER_VOXEL * vox, len(f), tuple(k[0] for k in kids))
    return node, (v, f), (zsum, count)


def write_root(folder, root: TilesetNode, crs_wkt) -> Path:
    """``folder/tileset.json`` of the tree under ``root``, with the root transform of ``crs_wkt``; written last."""
    doc = tileset_json(root, enu_transform(root.center, crs_wkt))
    out = Path(folder) / "tileset.json"
    _write_atomic(out, (json.dumps(doc, indent=1) + "\n").encode())
    return out


def write_tileset(folder, leaves: Mapping[tuple[int, int], Callable[[], tuple[np.ndarray, np.ndarray]]], crs_wkt,
                  *, leaf_faces_hint: int | None = None) -> Path:
    """Writes a tiled mesh as 3D Tiles: ``folder/tileset.json`` and ``folder/tiles/*.glb`` (module notes).

    Parameters
    ----------
    folder : str or Path
        Created where missing.
    leaves : dict (column, row) -> callable
        One entry a job tile; the callable returns that tile's mesh (vertices (v, 3) float64 in the CRS, faces
        (f, 3) int). Called once each, one at a time; a tile without faces gets no node.
    crs_wkt : str or None
        The mesh's CRS (:func:`enu_transform`); empty or None for a tileset in local coordinates.
    leaf_faces_hint : int, optional
        About how many faces a parent's content should hold; default: the first leaf's face count.

    Returns
    -------
    Path
        ``folder/tileset.json``, written last.
    """
    folder = Path(folder)
    if not isinstance(leaves, Mapping) or not leaves:
        got = "an empty one" if isinstance(leaves, Mapping) else type(leaves).__name__
        raise ValueError(f"expected leaves as a non-empty dict (column, row) -> loader, got {got}")
    keyed = {}
    for k, load in leaves.items():
        if not callable(load):
            raise ValueError(f"expected a callable returning (vertices, faces) for leaf {k!r}, got {type(load).__name__}")
        keyed[_key(k)] = load
    if leaf_faces_hint is not None and (isinstance(leaf_faces_hint, bool) or not isinstance(leaf_faces_hint, (int, np.integer))
                                        or leaf_faces_hint < 1):
        raise ValueError(f"expected leaf_faces_hint as a positive integer or None, got {leaf_faces_hint!r}")
    if crs_wkt is not None and not isinstance(crs_wkt, str):
        raise ValueError(f"expected crs_wkt as a string or None, got {type(crs_wkt).__name__}")
    if crs_wkt and crs_wkt.strip():
        _crs(crs_wkt)  # an unreadable CRS fails before any file is written
    ix0 = min(k[0] for k in keyed)
    iy0 = min(k[1] for k in keyed)
    span = max(max(k[0] - ix0, k[1] - iy0) for k in keyed) + 1
    top = max(1, math.ceil(math.log2(span)) if span > 1 else 1)
    tiles = folder / "tiles"
    tiles.mkdir(parents=True, exist_ok=True)
    state: dict = {}  # "voxel": the level-1 voxel, set by the first leaf with faces

    def leaf(i: int, j: int):
        key = (i + ix0, j + iy0)
        if key not in keyed:
            return None
        got = keyed[key]()
        if not isinstance(got, (tuple, list)) or len(got) != 2:
            raise ValueError(f"expected leaf {key}'s loader to return (vertices, faces), got {type(got).__name__}")
        v = _points(f"leaf {key}'s vertices", got[0], allow_empty=True)
        f = _faces(got[1], len(v), allow_empty=True)
        if len(f) == 0:
            return None
        if "voxel" not in state:
            state["voxel"] = level_voxel(v, f, leaf_faces_hint)
        return leaf_node(folder, key, v, f, state["voxel"])

    def build(level: int, i: int, j: int):
        if level == 0:
            return leaf(i, j)
        kids = [build(level - 1, 2 * i + a, 2 * j + b) for b in (0, 1) for a in (0, 1)]
        kids = [k for k in kids if k is not None]
        if not kids:
            return None
        return parent_node(folder, level, i, j, kids, state["voxel"])

    built = build(top, 0, 0)
    if built is None:
        raise ValueError(f"expected at least one leaf with faces, got {len(keyed)} leaves without any")
    return write_root(folder, built[0], crs_wkt)
