"""What the tiles' shared Poisson lattice does at the cuts, apart from the cell size it comes with.

    python research/studies/lattice_alignment.py [--cells 0.7 0.75 0.8 0.85 0.9] [--out outputs/research/lattice]

For each cell size (``tile.poisson_cell``, spacings) the shared LAS/LAZ files run through the tiled job as
``benchmarks/lidar_tiled.py`` runs them (one tile, then about four), twice: with every tile's cube on the block's
lattice (the default), and with each tile's cube moved off it by its own fraction of a cell along each axis (the
same cells, the same depth, the same margin to a cell, as far apart as two tiles' own bounding cubes put them).
Both ways use their own store and their own one-tile run. The difference between the two rows of a cell size is
what the alignment alone does; the spread over the cell sizes is how much the seam figures move when nothing but
the discretisation changes.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def _shifted_lattice_cube(lo, hi, cell, **kw):
    """``lattice_cube`` moved off the lattice by a fraction of a cell that depends on the box (so on the tile)."""
    import numpy as np

    from adafit.geometry.poisson import Cube, lattice_cube

    c = lattice_cube(lo, hi, cell, **kw)
    seed = int(abs(float(lo[0]) * 7.0 + float(lo[1]) * 13.0) * 1000) % (2**32)
    frac = np.random.default_rng(seed).random(3)
    return Cube(c.origin - frac * (c.side / 2**c.depth), c.side, c.depth)


def _off_lattice_plugin():
    """A Dask worker plugin: the worker's Poisson stage takes :func:`_shifted_lattice_cube`."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class OffLattice(WorkerPlugin):
        name = "off-lattice"

        def setup(self, worker=None):
            from pipelines import stages

            stages.lattice_cube = _shifted_lattice_cube

    return OffLattice()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=float, nargs="+", default=[0.7, 0.75, 0.8, 0.85, 0.9])
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "research" / "lattice")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    import laspy
    from distributed import Client, LocalCluster
    from lidar_tiled import one_tile_along, tiled_to_one_tile

    from adafit.data.root import data_root
    from adafit.geometry.tiling import TileGrid
    from pipelines.tiled import TileConfig, run_tiled

    rows = []
    files = sorted(p for p in (data_root() / "lidar").iterdir() if p.name.lower().endswith((".las", ".laz")))
    for cell in args.cells:
        for way in ("on the lattice", "off it"):
            cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
            if way == "off it":
                client.register_plugin(_off_lattice_plugin())
            try:
                tag = f"{cell:g}_{'on' if way == 'on the lattice' else 'off'}"
                for path in files:
                    with laspy.open(path) as r:
                        n = int(r.header.point_count)
                    one = None
                    for budget in (TileConfig().budget, max(1000, n // 4)):
                        cfg = TileConfig(budget=budget, poisson_cell=cell)
                        out = args.out / tag / path.stem / str(budget)
                        rep = run_tiled(path, out, config=cfg, client=client, store_root=args.out / tag / "store",
                                        report_page=False).report
                        if rep["grid"]["nx"] * rep["grid"]["ny"] == 1:
                            one = out / "mesh.ply"
                            continue
                        g, sp = TileGrid.from_dict(rep["grid"]), float(rep["spacing"])
                        crack1, doubled1 = one_tile_along(one, g, sp)
                        near99, away99 = tiled_to_one_tile(out / "mesh.ply", one, g, sp)
                        s = rep["seams"]
                        row = {"file": path.name, "cell": cell, "way": way, "open_share": s["open_share"],
                               "crack_excess": (s["crack_length"] - crack1) / s["cut_line_length"],
                               "doubled_excess": s["doubled_share"] - doubled1,
                               "p99_near_cuts": near99, "p99_away": away99}
                        rows.append(row)
                        print(json.dumps(row), flush=True)
            finally:
                client.close()
                cluster.close()
    args.out.mkdir(parents=True, exist_ok=True)
    fig = {"command": " ".join(["python", "research/studies/lattice_alignment.py", *(argv or sys.argv[1:])]),
           "machine": {"platform": platform.platform(), "cpus": __import__("os").cpu_count()}, "rows": rows}
    (args.out / "figures.json").write_text(json.dumps(fig, indent=1))
    print("| file | cell (spacings) | cubes | open on the cuts | cracks, excess | doubled band, excess | "
          "p99 to one tile near the cuts / away |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['file']} | {r['cell']:g} | {r['way']} | {100 * r['open_share']:.2f}% | "
              f"{100 * r['crack_excess']:.2f}% | {100 * r['doubled_excess']:.2f}% | "
              f"{r['p99_near_cuts']:.2f} / {r['p99_away']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
