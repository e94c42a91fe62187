"""The tiled reconstruction job (:func:`run_tiled`): plan and store (:mod:`pipelines.survey.store`), the tile tasks
(:mod:`pipelines.survey.tasks`), the join's and the outputs' tasks (:mod:`pipelines.survey.join`,
:mod:`pipelines.survey.output`, :mod:`pipelines.survey.tileset`) on a Dask cluster (:mod:`pipelines.survey.cluster`),
the report (:mod:`pipelines.survey.report`); written into a staging folder and moved in at the end."""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from adafit.geometry.tiling import TileGrid, tile_label
from pipelines.config import TileConfig
from pipelines.survey.cluster import job_client, run_tile_tasks, serial_share
from pipelines.survey.output import SINGLE_MESH_FACES, TILESET_DIR, Joined
from pipelines.survey.plan import open_block
from pipelines.survey.report import PAGE_FACES, PAGE_POINTS, TiledResult, block_report, write_tiled
from pipelines.survey.store import prepare
from pipelines.survey.tasks import process_tile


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
    if out is not None and source.crs_wkt:
        from pipelines.survey.tileset import enu_transform

        enu_transform(0.5 * (np.asarray(source.lo) + np.asarray(source.hi)), source.crs_wkt)  # a CRS the tileset
        # cannot place on the globe (geographic, unreadable) is refused here, before any worker starts
    with ExitStack() as stack:
        cl = stack.enter_context(job_client(scheduler, workers, client, say, worker_memory))
        block, grid, spacing, store, manifest, times = prepare(source, cfg, store_root, say, client=cl)
        results = run_tile_tasks(process_tile, "tile", grid, cfg, spacing, store, manifest, times, say, line, cl)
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
        report = block_report(block, grid, cfg, spacing, manifest, results, joined, times)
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


#: The staging folder's scratch: the cut tasks' files and the tiles' keyed meshes (removed before the run folder
#: is moved into place).
WORK_DIR = ".work"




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
    from pipelines.survey.output import crack_task, write_tile_output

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
        cut_futs[k] = client.submit(cut_task, mine, gd, k, tol, cfg.weld_cap * spacing, cfg.weld_meet * spacing,
                                    cfg.weld_fill * spacing, spacing, str(work / "cuts" / f"cut{k:05d}.npz"),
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
    by_tile = {t: fut for fut, t in out_futs.items()}
    crack_futs = []
    for k in cut_tasks(grid):
        cols = task_columns(grid, k)
        tiles = [t for t in done if grid.ij(t)[0] in cols]
        crack_futs.append(client.submit(crack_task, str(work / "parts"), tiles, gd, spacing, k,
                                        [by_tile[t] for t in tiles], key=f"cracks-{tmp.name}-{k}", pure=False))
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
    cracks = 0.0
    for fut in completed(crack_futs, times):
        cracks += fut.result()
    if root_fut is not None:
        from pipelines.survey.tileset import write_root

        for fut in completed([root_fut], times):
            root = fut.result()
        write_root(tmp / TILESET_DIR, root[0], crs_wkt)
        say(f"3D Tiles: {TILESET_DIR}/tileset.json ({len(out_futs)} leaves)")
    seams = seam_figures(figs, grid, spacing)
    band = sum(o.seam_band_area for o in outputs.values())
    doubled = sum(o.seam_doubled_area for o in outputs.values())
    seam = {"seam_band_area": band, "doubled_share": doubled / band if band > 0 else 0.0, "doubled_area": doubled,
            "crack_length": cracks, "crack_share_of_cut_line": cracks / seams.cut_line_length
            if seams.cut_line_length else 0.0}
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
                  how, {}, {kind: {"tasks": len(secs), "seconds_sum": round(sum(secs), 2),
                                   "seconds_max": round(max(secs, default=0.0), 2)}
                            for kind, secs in (("cut", [f.seconds for f in figs]),
                                               ("output", [o.seconds for o in outputs.values()]))})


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
