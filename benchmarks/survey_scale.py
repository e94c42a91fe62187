"""Survey scale: a synthetic airborne block in tiles over Dask against the one-grid reconstruction.

    nohup python benchmarks/survey_scale.py --points 1000000 --workers 2 > outputs/survey_scale/run_1M.log 2>&1 &

Writes ``outputs/survey_scale/<points>/`` (the block's LAZ, the tiled run folder, ``figures.json``). Figures:
time per stage, peak memory of the process tree (this process and its children, sampled every 0.5 s), the
truth -> mesh distance (RMSE, p90) over the visible top surface (random truth points, 10 m off the block's edges),
invented area, coverage, seams, the client/worker split; then the same block the old way
(``pipelines.reconstruct.run`` with its default thinning to 500,000 points, one Poisson grid) unless ``--no-baseline``.

``--input`` stores the same block another way before the run (its run folder ``tiled_<input>``): ``random`` (points
shuffled), ``sorted-x`` (sorted by x), ``files16`` (cut into 4 x 4 square LAZ files, given as a folder), ``copc``
(a COPC file, read by bounds: ``pipelines.survey.copc.write_copc``).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class PeakMemory:
    """Peak resident memory of this process (or the process ``pid``) and its children (sampled): ``peak``, the tree's;
    ``own_peak``, the process's alone (the client, where it is the job's)."""

    def __init__(self, every=0.5, pid: int | None = None):
        import psutil

        self.proc = psutil.Process(pid)
        self.every = every
        self.peak = 0
        self.own_peak = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        import psutil

        while not self._stop.is_set():
            total = 0
            try:
                procs = [self.proc, *self.proc.children(recursive=True)]
                for p in procs:
                    try:
                        total += p.memory_info().rss
                    except psutil.Error:
                        pass
            except psutil.Error:
                pass
            self.peak = max(self.peak, total)
            try:
                self.own_peak = max(self.own_peak, self.proc.memory_info().rss)
            except psutil.Error:
                pass
            self._stop.wait(self.every)

    def __enter__(self):
        self.peak = 0
        self.own_peak = 0
        self._stop.clear()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()


def truth_figures(blk, vertices, faces, n=200_000, margin=10.0):
    """truth -> mesh distances (m) at random top-surface points: rmse, p90, p99, and the share within 0.1 m."""
    from adafit.geometry.surface_distance import point_to_mesh

    tp = blk.truth_points(n, seed=7, margin=margin)
    shift = np.asarray(blk.origin)
    d = point_to_mesh(tp - shift, vertices - shift, faces)
    return _figures(blk, tp - shift, d)


#: Horizontal distance (m) to a crease (a building's outline or ridge, a car's outline) within which a truth point
#: counts toward the creases' figure.
CREASE_BAND = 1.0


def _figures(blk, local: np.ndarray, d: np.ndarray) -> dict:
    """The truth -> mesh figures of distances ``d`` at truth points ``local`` (block frame): over the whole top
    surface, and the RMSE of the points within ``CREASE_BAND`` of a crease."""
    crease = blk.crease_distance(local[:, 0], local[:, 1]) <= CREASE_BAND
    return {"rmse": float(np.sqrt((d**2).mean())), "p90": float(np.quantile(d, 0.9)), "p99": float(np.quantile(d, 0.99)),
            "within_0.1m": float((d <= 0.1).mean()), "samples": len(d),
            "creases_rmse": float(np.sqrt((d[crease] ** 2).mean())) if crease.any() else None,
            "creases_samples": int(crease.sum())}


def truth_figures_of_run(blk, folder: Path, n=200_000, margin=10.0):
    """:func:`truth_figures` of a tiled run's mesh, searched tile by tile: each truth point against the final meshes
    of its tile and its eight neighbours (``tiles/*.ply``, each with its share of the zipper's strips, from
    ``tiles.json``): the exact distance to the whole mesh wherever the nearest face is within a tile of the point,
    without holding the block's mesh (and without a single ``mesh.ply``)."""
    from adafit.data.io import read_ply_mesh
    from adafit.geometry.surface_distance import point_to_mesh
    from adafit.geometry.tiling import TileGrid, tile_of

    info = json.loads((folder / "tiles.json").read_text())
    grid = TileGrid.from_dict(info["grid"])
    files = {t["tile"]: folder / t["mesh"] for t in info["tiles"] if t.get("mesh")}
    tp = blk.truth_points(n, seed=7, margin=margin)
    shift = np.asarray(blk.origin)
    owner = tile_of(tp, grid)
    d = np.full(n, np.inf)
    for t in np.unique(owner):
        ix, iy = grid.ij(int(t))
        near = [j * grid.nx + i for j in range(iy - 1, iy + 2) for i in range(ix - 1, ix + 2)
                if 0 <= i < grid.nx and 0 <= j < grid.ny and j * grid.nx + i in files]
        vs, fs, k = [], [], 0
        for m in near:
            v, f = read_ply_mesh(files[m])
            vs.append(v - shift)
            fs.append(np.asarray(f, dtype=np.int64) + k)
            k += len(v)
        sel = owner == t
        d[sel] = point_to_mesh(tp[sel] - shift, np.vstack(vs), np.vstack(fs))
    return _figures(blk, tp - shift, d)


def stored_as(laz: Path, how: str, out: Path):
    """The block ``laz`` stored another way (module notes), written once into ``out``: a path or a folder."""
    import laspy

    if how == "copc":
        from pipelines.survey.copc import write_copc

        dst = out / "block.copc.laz"
        return dst if dst.is_file() else write_copc(laz, dst)
    if how == "files16":
        folder = out / "block_files16"
        if not folder.is_dir():
            las = laspy.read(laz)
            x, y = np.asarray(las.x), np.asarray(las.y)
            ex = np.linspace(x.min(), x.max(), 5)[1:-1]
            ey = np.linspace(y.min(), y.max(), 5)[1:-1]
            cell = np.searchsorted(ey, y, side="right") * 4 + np.searchsorted(ex, x, side="right")
            tmp = folder.with_name(folder.name + ".partial")
            tmp.mkdir(parents=True, exist_ok=True)
            for c in range(16):
                part = laspy.LasData(las.header)
                part.points = las.points[cell == c].copy()
                part.write(tmp / f"block_{c // 4}_{c % 4}.laz")
            tmp.rename(folder)
        return folder
    dst = out / f"block_{how}.laz"
    if not dst.is_file():
        las = laspy.read(laz)
        order = (np.random.default_rng(0).permutation(len(las.points)) if how == "random"
                 else np.argsort(np.asarray(las.X), kind="stable"))
        shuffled = laspy.LasData(las.header)
        shuffled.points = las.points[order].copy()
        shuffled.write(dst)
    return dst


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", nargs="*", default=[], help="tile settings, e.g. normals=pca")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the one-grid run (a one-grid entry already in figures.json is kept)")
    ap.add_argument("--baseline-normals", default="", help="normals.method of the one-grid run (default: the pipelines')")
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "survey_scale")
    ap.add_argument("--input", default="as-written", choices=["as-written", "random", "sorted-x", "files16", "copc"],
                    help="how the block is stored (module notes)")
    args = ap.parse_args(argv)
    from adafit.data.synthetic_survey import SurveyBlock, side_for, write_block
    from adafit.settings import apply_assignments
    from pipelines.tiled import TileConfig, run_tiled

    out = args.out / f"{args.points}"
    out.mkdir(parents=True, exist_ok=True)
    laz = out / "block.laz"
    t0 = time.perf_counter()
    if laz.is_file() and (out / "block.json").is_file() and json.loads((out / "block.json").read_text()) == \
            {"points": args.points, "seed": args.seed}:
        blk = SurveyBlock.make(side_for(args.points), args.seed)  # the same seeded block (its truth), not rewritten
    else:
        blk = write_block(laz, args.points, seed=args.seed)
        (out / "block.json").write_text(json.dumps({"points": args.points, "seed": args.seed}))
    gen_s = time.perf_counter() - t0
    print(f"block: {laz} ({laz.stat().st_size / 1e6:.1f} MB) in {gen_s:.1f} s", flush=True)
    source, run_name = laz, "tiled"
    if args.input != "as-written":
        t1 = time.perf_counter()
        source = stored_as(laz, args.input, out)
        run_name = f"tiled_{args.input}"
        print(f"input {args.input}: {source} in {time.perf_counter() - t1:.1f} s", flush=True)
    cfg = TileConfig.from_dict(apply_assignments(TileConfig().to_dict(), args.set))
    figures = {"command": " ".join(["python", "benchmarks/survey_scale.py", *(argv or sys.argv[1:])]),
               "machine": {"platform": platform.platform(), "python": platform.python_version(),
                           "cpus": __import__("os").cpu_count()},
               "points": args.points, "block_side_m": blk.side, "buildings": len(blk.buildings), "trees": len(blk.trees),
               "cars": len(blk.cars), "generate_seconds": round(gen_s, 1), "tile_config": cfg.to_dict()}
    with PeakMemory() as mem:
        t0 = time.perf_counter()
        res = run_tiled(source, out / run_name, config=cfg, workers=args.workers, store_root=out / "store",
                        progress=lambda s: print(s, flush=True))
        wall = time.perf_counter() - t0
    r = res.report
    figures["tiled"] = {"wall_seconds": round(wall, 1), "peak_memory_gb": round(mem.peak / 1e9, 2),
                        "client_peak_memory_gb": round(mem.own_peak / 1e9, 3),
                        "stage_seconds": r["stage_seconds"], "tile_stage_seconds_sum": r["tile_stage_seconds_sum"],
                        "grid": r["grid"], "tiles": r["tiles"], "halo_copies": r["halo_copies"], "depths": r["depths"],
                        "points_reconstructed": r["points_reconstructed"], "kept_rows": r["kept_rows"],
                        "invented_area": r["invented_area"], "data_coverage": r["data_coverage"], "seams": r["seams"],
                        "mesh": r["mesh"], "split": r["split"], "spacing": r["spacing"], "input": args.input,
                        "task_seconds": r.get("task_seconds"), "chunk_size": cfg.chunk_size,
                        "truth": truth_figures_of_run(blk, out / run_name)}
    tiles = json.loads((out / run_name / "tiles.json").read_text())["tiles"]
    figures["tiled"]["per_tile_seconds"] = [t.get("seconds", {}) for t in tiles if not t["skipped"]]
    figures["tiled"]["tiles_cached"] = r.get("tiles_cached", 0)
    print(json.dumps({k: v for k, v in figures["tiled"].items() if k != "per_tile_seconds"}, indent=1), flush=True)
    name = "figures.json" if args.input == "as-written" else f"figures_{args.input}.json"
    old = json.loads((out / name).read_text()) if (out / name).is_file() else {}
    if "one_grid" in old:
        figures["one_grid"] = old["one_grid"]
    (out / name).write_text(json.dumps(figures, indent=1, default=str))
    if not args.no_baseline:
        from adafit.data.survey import read_las
        from pipelines.reconstruct import run

        with PeakMemory() as mem:
            t0 = time.perf_counter()
            cloud = read_las(laz)
            settings = {"normals": {"method": args.baseline_normals}} if args.baseline_normals else {}
            # the LAS reader's own choice for an airborne block (orient.method auto -> up), given as an array here
            base = run(cloud.points, cache=False, orient={"method": "up"}, **settings)
            wall = time.perf_counter() - t0
        br = base.report
        figures["one_grid"] = {"wall_seconds": round(wall, 1), "peak_memory_gb": round(mem.peak / 1e9, 2),
                               "stage_seconds": br.stage_seconds, "points": br.points, "cleaning": br.cleaning,
                               "depth": br.config["poisson"]["depth"], "invented_area": br.invented_area,
                               "data_coverage": br.data_coverage, "mesh": br.mesh,
                               "truth": truth_figures(blk, base.mesh.vertices, base.mesh.faces)}
        print(json.dumps(figures["one_grid"], indent=1, default=str), flush=True)
        (out / name).write_text(json.dumps(figures, indent=1, default=str))
    print(f"wrote {out / name}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
