"""The tiled mesh's outputs, written by tasks: each tile's final mesh (core plus its share of the zipper's strips,
:func:`pipelines.survey.join.final_tile_mesh`) as a binary PLY in the input's coordinates and CRS, its core points
with normals, the figures near its cuts, and the 3D Tiles leaf; the client writes a single ``mesh.ply`` only when
asked or when the block's mesh is small (:data:`SINGLE_MESH_FACES`), from the tiles' files.

Every file is written under another name and moved into place when whole, so a worker that dies leaves no
half-written tile; the run folder itself is staged (:func:`adafit.data.io.staged_dir`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from adafit.geometry.tiling import TileGrid
from pipelines.survey.join import KEY_SHIFT, TileMesh, final_tile_mesh, load_cuts, save_arrays, tile_cut_tasks

#: A single ``mesh.ply`` is written by default only up to this many faces (about 300 MB of binary PLY with float64
#: vertices): above it desktop viewers (MeshLab, CloudCompare) and GIS tools slow to a crawl and the file is one
#: process's serial write; the tiles' PLYs and the 3D Tiles tileset are the block's mesh (``tile.single_mesh``).
SINGLE_MESH_FACES = 10_000_000
#: A sheet within this many spacings of another sheet of the mesh (along its normal) counts as doubled.
DOUBLED_SPACINGS = 0.5
#: The seam figure's band: faces whose centroid is within this many spacings (xy) of an interior cut are sampled ...
SEAM_BAND_SPACINGS = 1.0
#: ... and faces whose centroid is within this many can be hit by a sample's ray (either side of the cut).
SEAM_REACH_SPACINGS = 3.0
#: Faces of a tile's band kept in its stored result for the neighbours' seam figure: a vertex within this many.
SEAM_NEAR_SPACINGS = 4.0
#: Samples of each tile's band in the doubled-area figure along the cuts.
SEAM_TILE_SAMPLES = 10_000


def tile_name(grid: TileGrid, tile: int) -> str:
    """``tile_c003_r001``: a tile's files' stem (column, row)."""
    ix, iy = grid.ij(tile)
    return f"tile_c{ix:03d}_r{iy:03d}"


def near_cut(p: np.ndarray, grid: TileGrid, reach: float) -> np.ndarray:
    """(n,) bool: points ``p`` (n, >= 2), local frame, within ``reach`` (xy) of an interior cut."""
    near = np.zeros(len(p), dtype=bool)
    for axis, n in ((0, grid.nx), (1, grid.ny)):
        if n > 1:
            k = np.clip(np.rint(p[:, axis] / grid.size), 1, n - 1)
            near |= np.abs(p[:, axis] - k * grid.size) <= reach
    return near


def band_of(v: np.ndarray, f: np.ndarray, grid: TileGrid, spacing: float) -> dict:
    """What a tile's stored result keeps for its neighbours' seam figure: its clipped mesh's faces with a vertex
    within :data:`SEAM_NEAR_SPACINGS` spacings of a cut, as ``band_ids`` (b,) vertex ids, ``band_v`` (b, 3) their
    positions and ``band_f`` (k, 3) faces into them."""
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
    near = near_cut(v, grid, SEAM_NEAR_SPACINGS * spacing)
    bf = f[near[f].any(axis=1)] if len(f) else f
    ids = np.unique(bf)
    return {"band_ids": ids, "band_v": v[ids], "band_f": np.searchsorted(ids, bf).reshape(-1, 3)}


def seam_band_doubled(tile: int, mesh: TileMesh, grid: TileGrid, spacing: float, cuts: dict, bands: dict,
                      samples: int = SEAM_TILE_SAMPLES) -> tuple[float, float]:
    """(doubled area, band area) of tile ``tile``'s part of the band along the cuts: its final faces (strips
    included) whose centroid is within one spacing of a cut, sampled; every face near the cut on either side can be
    hit (its own, the other strips in ``cuts``, the neighbours' bands ``bands[t] = (ids, v, f)`` at their final
    positions). Vertices at one position count as shared (faces meeting across the cut are not a second sheet)."""
    from adafit.geometry.support import _face_areas
    from adafit.geometry.weld import doubled_area

    tri = [mesh.vertices[mesh.faces]] if len(mesh.faces) else []
    own_n = len(mesh.faces)
    others = cuts["sown"] != tile
    if others.any():
        tri.append(cuts["spos"][others])
    order = np.argsort(cuts["vkey"], kind="stable")
    sorted_keys = cuts["vkey"][order]
    for t, (ids, bv, bf) in bands.items():
        if len(bf) == 0:
            continue
        bv = np.array(bv, dtype=np.float64)
        k = (np.int64(t) << KEY_SHIFT) | ids.astype(np.int64)
        i = np.minimum(np.searchsorted(sorted_keys, k), max(len(sorted_keys) - 1, 0))
        hit = (sorted_keys[i] == k) if len(sorted_keys) else np.zeros(len(k), dtype=bool)
        bv[hit] = cuts["vpos"][order[i[hit]]]
        tri.append(bv[bf])
    if not tri or own_n == 0:
        return 0.0, 0.0
    tri = np.concatenate(tri)
    cen = tri.mean(axis=1)
    reach = near_cut(cen, grid, SEAM_REACH_SPACINGS * spacing)
    band = np.zeros(len(tri), dtype=bool)
    band[:own_n] = near_cut(cen[:own_n], grid, SEAM_BAND_SPACINGS * spacing)
    if not band.any():
        return 0.0, 0.0
    tri = tri[reach]
    band = band[reach]
    v, inv = np.unique(tri.reshape(-1, 3), axis=0, return_inverse=True)
    f = inv.reshape(-1, 3)
    band_area = float(_face_areas(v, f[band]).sum())
    share, _ = doubled_area(v, f, DOUBLED_SPACINGS * spacing, samples=samples, where=band)
    return share * band_area, band_area


class TileOutput(NamedTuple):
    """What a tile's output task hands back (all small): sizes, area, its seam band figures, the page's share."""

    tile: int
    vertices: int
    faces: int
    strip_faces: int
    area: float
    seam_doubled_area: float
    seam_band_area: float
    page: tuple
    sample: np.ndarray
    mesh_file: str
    points_file: str
    part_file: str
    leaf: tuple | None = None
    seconds: float = 0.0
    """(its :class:`~pipelines.survey.tileset.TilesetNode`, the file of its decimated mesh, (sum of z, vertex
    count)): what its tileset parent needs (:func:`tileset_parent`)."""


def write_tile_output(tile: int, result: str, cut_files: dict, neighbour_results: dict, grid_dict: dict,
                      spacing: float, out_dir: str, work_dir: str, page_voxel: float, page_faces: int,
                      page_points: int, lod_voxel: float | None = None) -> TileOutput:
    """A tile's output task: its final mesh (:func:`final_tile_mesh`) written to ``out_dir/tiles/<name>.ply``
    (input coordinates), its core points with normals to ``<name>_points.ply``, its keyed mesh to
    ``work_dir/<name>.npz`` (for a single ``mesh.ply`` and the tileset's parents); ``cut_files[k]``: the cut
    tasks' files, ``neighbour_results[t]``: the stored results of the tiles around it (their bands)."""
    grid = TileGrid.from_dict(grid_dict)
    try:
        return _write_tile_output(tile, result, cut_files, neighbour_results, grid, spacing, out_dir, work_dir,
                                  page_voxel, page_faces, page_points, lod_voxel)
    except Exception as exc:  # noqa: BLE001  (named once, with the tile)
        ix, iy = grid.ij(tile)
        raise RuntimeError(f"tile {tile} (column {ix}, row {iy}) output: {type(exc).__name__}: {exc}") from None


def _write_tile_output(tile, result, cut_files, neighbour_results, grid, spacing, out_dir, work_dir, page_voxel,
                       page_faces, page_points, lod_voxel) -> TileOutput:
    import time

    from adafit.data.io import write_ply
    from adafit.geometry.support import _face_areas
    from pipelines.report_page import cluster_vertices

    t0 = time.perf_counter()
    name = tile_name(grid, tile)
    cut_files = {k: (c[0] if isinstance(c, tuple) else c) for k, c in cut_files.items()}
    with np.load(result) as z:
        v, f, pts, nrm = z["v"], z["f"], z["points"], z["normals"]
    # the cut files of this tile's column and of its neighbours' (their cut vertices' final positions, for the seam
    # band): each file owns its columns' vertices, so the tile's own are selected by key
    around = sorted({k for t in neighbour_results for k in tile_cut_tasks(grid, t)} | set(tile_cut_tasks(grid, tile)))
    cuts = load_cuts([cut_files[k] for k in around if k in cut_files])
    mesh = final_tile_mesh(tile, v, f, cuts)
    shift = np.array([grid.origin[0], grid.origin[1], 0.0])
    out = Path(out_dir)
    (out / "tiles").mkdir(parents=True, exist_ok=True)
    mesh_file = out / "tiles" / f"{name}.ply"
    write_ply(mesh_file, mesh.vertices + shift, faces=mesh.faces)
    part = Path(work_dir) / f"{name}.npz"
    save_arrays(part, keys=mesh.keys, vertices=mesh.vertices, faces=mesh.faces, own=mesh.own, shift=shift)
    # the crack figure's band: the final faces with a vertex within CRACK_SPACINGS of a cut line
    near = near_cut(mesh.vertices, grid, CRACK_SPACINGS * spacing)
    bf = mesh.faces[near[mesh.faces].any(axis=1)] if len(mesh.faces) else mesh.faces
    used = np.unique(bf)
    save_arrays(crack_band_file(work_dir, grid, tile), keys=mesh.keys[used], vertices=mesh.vertices[used],
                faces=np.searchsorted(used, bf).reshape(-1, 3))
    bands = {}
    for t, path in neighbour_results.items():
        with np.load(path) as z:
            bands[t] = (z["band_ids"], z["band_v"], z["band_f"])
    doubled, band_area = seam_band_doubled(tile, mesh, grid, spacing, cuts, bands)
    area = float(_face_areas(mesh.vertices, mesh.faces).sum()) if len(mesh.faces) else 0.0
    # the report page's share: the mesh decimated where the tiles together hold more than the page shows
    pv, pf = mesh.vertices, mesh.faces
    if len(pf) > page_faces:
        pv, pf, _, _ = cluster_vertices(pv, pf, page_voxel)
    points_file = out / "tiles" / f"{name}_points.ply"
    write_ply(points_file, pts, normals=nrm)
    rng = np.random.default_rng(tile)
    sample = pts[rng.choice(len(pts), min(page_points, len(pts)), replace=False)] if len(pts) else np.zeros((0, 3))
    leaf = None
    if lod_voxel is not None and len(mesh.faces):
        from pipelines.survey.tileset import leaf_node

        ix, iy = grid.ij(tile)
        node, dec, z = leaf_node(out / TILESET_DIR, (ix, iy), mesh.vertices + shift, mesh.faces, lod_voxel)
        leaf = (node, str(save_arrays(Path(work_dir) / "lod" / f"L0_c{ix:03d}_r{iy:03d}.npz", v=dec[0], f=dec[1])), z)
    return TileOutput(tile, int(mesh.own.sum()), len(mesh.faces), mesh.strip_faces, area, doubled, band_area,
                      (pv + shift, pf), sample, str(mesh_file), str(points_file), str(part), leaf,
                      round(time.perf_counter() - t0, 3))


#: A crack: a boundary edge of the joined mesh with both ends within this many spacings (xy) of a cut line
#: (:func:`crack_lengths`).
CRACK_SPACINGS = 0.5


def crack_band_file(work_dir, grid: TileGrid, tile: int) -> Path:
    """Where a tile's output task keeps its final faces near the cut lines (keys, positions, faces)."""
    return Path(work_dir) / "cracks" / f"{tile_name(grid, tile)}.npz"


def crack_lengths(bands: list, grid: TileGrid, spacing: float, k: int) -> float:
    """Length of the cracks near the cuts cut task ``k`` owns (:func:`pipelines.survey.join.owned_columns`): the
    tiles' crack bands ``bands`` (keys (m,), vertices (m, 3) local frame, faces (f, 3)) of its columns put
    together, vertices of one key made one, and every edge that one face only uses, with both ends within
    :data:`CRACK_SPACINGS` spacings of a cut line, summed. Every crack near a cut counts, not only edges lying on the
    cut plane: a strip that left a gap, two tiles trimmed back from the cut, a hole one tile has and the other
    not; so do the data's own holes and borders there (a one-tile run's boundary near the same lines), which makes
    it at least as strict as the boundary near the cuts beyond what an untiled run has."""
    from adafit.geometry.weld import boundary_edges
    from pipelines.survey.join import owned_columns

    if not bands:
        return 0.0
    keys = np.concatenate([b[0] for b in bands])
    _uk, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    pos = np.concatenate([b[1] for b in bands])[first]
    starts = np.cumsum([0] + [len(b[0]) for b in bands])
    faces = np.vstack([inv.ravel()[s + b[2]] for s, b in zip(starts, bands)]) if bands else np.zeros((0, 3), int)
    e = boundary_edges(faces)[:, :2]
    if len(e) == 0:
        return 0.0
    a, b = pos[e[:, 0]], pos[e[:, 1]]
    reach = CRACK_SPACINGS * spacing
    on_x = np.zeros(len(e), dtype=bool)
    mine = np.zeros(len(e), dtype=bool)
    for i in range(1, grid.nx):
        c = i * grid.size
        near = (np.abs(a[:, 0] - c) <= reach) & (np.abs(b[:, 0] - c) <= reach)
        on_x |= near
        if i == k:
            mine |= near
    on_y = np.zeros(len(e), dtype=bool)
    for j in range(1, grid.ny):
        c = j * grid.size
        on_y |= (np.abs(a[:, 1] - c) <= reach) & (np.abs(b[:, 1] - c) <= reach)
    col = np.clip(np.floor(0.5 * (a[:, 0] + b[:, 0]) / grid.size), 0, grid.nx - 1).astype(np.int64)
    mine |= on_y & ~on_x & np.isin(col, owned_columns(grid, k))
    return float(np.linalg.norm(b[mine] - a[mine], axis=1).sum())


def crack_task(work_dir: str, tiles: list, grid_dict: dict, spacing: float, k: int, _after=None) -> float:
    """Cut task ``k``'s crack length (:func:`crack_lengths`) from its columns' tiles' crack bands; ``_after``: the
    output tasks it waits for."""
    grid = TileGrid.from_dict(grid_dict)
    bands = []
    for t in tiles:
        path = crack_band_file(work_dir, grid, t)
        with np.load(path) as z:
            bands.append((z["keys"], z["vertices"], z["faces"]))
    return crack_lengths(bands, grid, spacing, k)


#: The run folder's 3D Tiles tileset: ``3dtiles/tileset.json`` and ``3dtiles/tiles/*.glb``.
TILESET_DIR = "3dtiles"


def tileset_parent(out_dir: str, work_dir: str, level: int, i: int, j: int, kids: list, voxel: float):
    """A tileset parent's task (:func:`pipelines.survey.tileset.parent_node`): ``kids`` are its children's
    :class:`TileOutput` s (level 1) or this task's results (higher), None where a child has no mesh. Returns
    (node, the file of its decimated mesh, z sums), or None without children."""
    from pipelines.survey.tileset import parent_node

    got = []
    for k in kids:
        k = k.leaf if isinstance(k, TileOutput) else k
        if k is None:
            continue
        with np.load(k[1]) as z:
            got.append((k[0], (z["v"], z["f"]), k[2]))
    if not got:
        return None
    try:
        node, (v, f), zs = parent_node(Path(out_dir) / TILESET_DIR, level, i, j, got, voxel)
    except Exception as exc:  # noqa: BLE001  (named once, with the parent)
        raise RuntimeError(f"3D Tiles parent L{level} ({i}, {j}): {type(exc).__name__}: {exc}") from None
    return node, str(save_arrays(Path(work_dir) / "lod" / f"L{level}_c{i:03d}_r{j:03d}.npz", v=v, f=f)), zs



def write_single_mesh(path: Path, parts: dict, sink=None) -> dict:
    """The block's mesh as one file ``path`` (or into ``sink``: the :class:`~adafit.data.io.PlyMeshWriter` interface) from
    the tiles' keyed meshes ``parts[tile] = <name>.npz``: each tile's own vertices in key order, tile by tile, then
    its faces, vertices of one key made one. Returns {tile: (first face, end)}. Only for a mesh small enough for one
    file (:data:`SINGLE_MESH_FACES`): it holds every tile's own keys."""
    from adafit.data.io import PlyMeshWriter

    own_keys, start, n = {}, {}, 0
    n_faces = 0
    for t in sorted(parts):
        with np.load(parts[t]) as z:
            own_keys[t] = z["keys"][z["own"]]
            n_faces += len(z["faces"])
        start[t] = n
        n += len(own_keys[t])

    def global_ids(k: np.ndarray) -> np.ndarray:
        tiles = k >> KEY_SHIFT
        out = np.empty(len(k), dtype=np.int64)
        for t in np.unique(tiles).tolist():
            sel = tiles == t
            if t not in own_keys:
                raise ValueError(f"single mesh: a face uses a vertex of tile {t}, which has no mesh")
            pos = np.searchsorted(own_keys[t], k[sel])
            if (pos >= len(own_keys[t])).any() or (own_keys[t][np.minimum(pos, len(own_keys[t]) - 1)] != k[sel]).any():
                raise ValueError(f"single mesh: a face uses a vertex tile {t} does not keep")
            out[sel] = start[t] + pos
        return out

    ranges = {}

    def write(w):
        f0 = 0
        for t in sorted(parts):
            with np.load(parts[t]) as z:
                w.add_vertices(z["vertices"][z["own"]] + z["shift"])
        for t in sorted(parts):
            with np.load(parts[t]) as z:
                faces = global_ids(z["keys"])[z["faces"]]
            w.add_faces(faces)
            ranges[t] = (f0, f0 + len(faces))
            f0 += len(faces)

    if sink is not None:
        write(sink)
    else:
        with PlyMeshWriter(path, n, n_faces) as w:
            write(w)
    return ranges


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
    task_seconds: dict | None = None
    """Per kind of task (``cut``, ``output``): how many, their seconds summed, the longest."""
