"""Two workers against one on this machine: the tiled job on one synthetic block, run in pairs (1 worker and 2
workers back to back, the order swapped every pair so that a drift of the machine's speed falls on both), each
run with a fresh tile store; the speedup quoted is the median of the pairs' ratios.

    nohup python benchmarks/workers_speedup.py --points 2000000 --budget 125000 --pairs 3 > outputs/workers_speedup.log 2>&1 &

Writes ``outputs/workers_speedup/<points>/figures.json``: every run's wall time (the whole ``run_tiled`` call:
plan, partition, tiles, join, writing), tile stage and per-tile seconds summed, and the ratios.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def one_run(laz: Path, folder: Path, workers: int, budget: int) -> dict:
    from pipelines.tiled import TileConfig, run_tiled

    shutil.rmtree(folder, ignore_errors=True)
    t0 = time.perf_counter()
    res = run_tiled(laz, folder / "run", config=TileConfig().updated(budget=budget), workers=workers,
                    store_root=folder / "store")
    wall = time.perf_counter() - t0
    r = res.report
    shutil.rmtree(folder, ignore_errors=True)
    return {"workers": workers, "wall_seconds": round(wall, 2), "tiles": r["tiles"],
            "tile_stage_seconds": r["stage_seconds"]["tiles"],
            "serial_seconds": round(wall - r["stage_seconds"]["tiles"], 2),
            "per_tile_seconds_sum": r["tile_stage_seconds_sum"]["tile_total"], "faces": r["mesh"]["faces"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=2_000_000)
    ap.add_argument("--budget", type=int, default=125_000, help="tile budget (core points); 16 tiles at 2M")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "workers_speedup")
    args = ap.parse_args(argv)
    from adafit.data.synthetic_survey import write_block

    out = args.out / str(args.points)
    out.mkdir(parents=True, exist_ok=True)
    laz = out / "block.laz"
    if not laz.is_file():
        write_block(laz, args.points, seed=args.seed)
    runs = []
    for i in range(args.pairs):
        order = (1, 2) if i % 2 == 0 else (2, 1)
        pair = {}
        for w in order:
            pair[w] = one_run(laz, out / f"w{w}", w, args.budget)
            print(f"pair {i + 1}, {w} worker(s): {pair[w]}", flush=True)
        runs.append(pair)
    ratio = [p[1]["wall_seconds"] / p[2]["wall_seconds"] for p in runs]
    tiles = [p[1]["tile_stage_seconds"] / p[2]["tile_stage_seconds"] for p in runs]
    figures = {
        "command": " ".join([Path(sys.argv[0]).name, *(argv or sys.argv[1:])]),
        "machine": f"{platform.node()} {platform.machine()} python {platform.python_version()}",
        "points": args.points, "budget": args.budget, "pairs": runs,
        "whole_run_ratios": [round(x, 3) for x in ratio], "tile_stage_ratios": [round(x, 3) for x in tiles],
        "whole_run_speedup_median": round(statistics.median(ratio), 3),
        "tile_stage_speedup_median": round(statistics.median(tiles), 3),
    }
    (out / "figures.json").write_text(json.dumps(figures, indent=1))
    print(f"speedup, whole run: median {figures['whole_run_speedup_median']} of {figures['whole_run_ratios']}; "
          f"tile stage: median {figures['tile_stage_speedup_median']} of {figures['tile_stage_ratios']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
