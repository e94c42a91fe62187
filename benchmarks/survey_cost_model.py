"""A survey of ``--points`` (default 10^9) on ``--machines`` x ``--cores`` one-thread workers, on paper, from the task
costs two tiled runs measured (``benchmarks/survey_scale.py`` at two sizes, the same code, their ``figures.json``):

    python benchmarks/survey_cost_model.py outputs/survey_scale/10000000/figures.json \
        outputs/survey_scale/50000000/figures.json --points 1000000000 --machines 64 --cores 16

Stages run one after another (each waits for the last task of the one before); within a stage the tasks are
placed greedily, longest first, on the workers (LPT: within 4/3 of the best placement). Per stage:

- spacing windows and partition: one task per ``chunk_size`` points, each costing what the measured stage cost per
  task (stage wall time x workers / tasks);
- tiles: as many as the block holds at the same points per tile, their costs drawn from the measured tiles' (the
  larger run's);
- cuts: one task per pair of columns (all at once), each costing the measured seconds per tile it zips times the
  tiles of two columns of the larger grid;
- outputs: one task per tile at the measured mean;
- the client: its own work (wall time minus waiting on tasks) fitted as a + b x tasks over the two runs, plus the
  scheduler's 1 ms a task; the store's bytes (33 a point and halo copy: xyz, row, class) written and read once at
  ``--store-gbps``.

Prints a Markdown table of the arithmetic.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import sys
from pathlib import Path

import numpy as np

#: Seconds the Dask scheduler spends on a task (submission, placement, completion): about 1 ms by its documentation.
SCHEDULER_SECONDS_PER_TASK = 1e-3
#: Bytes the store holds per point or halo copy: float64 xyz, int64 row, uint8 class.
STORE_BYTES_PER_POINT = 33


def lpt_makespan(costs: np.ndarray, workers: int) -> float:
    """The time ``costs`` (seconds) take on ``workers`` when each task goes, longest first, to the first free one."""
    heap = [0.0] * min(workers, len(costs))
    for c in sorted(costs, reverse=True):
        heapq.heapreplace(heap, heap[0] + float(c))
    return max(heap) if heap else 0.0


def measured(fig: dict, workers: int = 2) -> dict:
    """What the model takes from one run's figures (a run without the tasks' seconds gives only its client's work
    and task count, for the fit)."""
    t = fig["tiled"]
    ts = t.get("task_seconds")
    stages = t["stage_seconds"]
    chunk = t.get("chunk_size") or fig["tile_config"]["chunk_size"]
    pieces = math.ceil(fig["points"] / chunk)
    tiles = t["tiles"]
    out = {"points": fig["points"], "tiles": tiles, "nx": t["grid"]["nx"], "ny": t["grid"]["ny"],
           "halo_share": t["halo_copies"] / max(t["points_reconstructed"], 1),
           "tile_costs": np.asarray([s["tile_total"] for s in t["per_tile_seconds"] if "tile_total" in s]),
           "piece_plan": stages.get("plan", 0.0) * workers / pieces,
           "piece_partition": stages.get("partition", 0.0) * workers / pieces,
           "client": t["split"]["client_seconds"], "wall": t["wall_seconds"],
           "tasks": 2 * pieces + 2 * tiles + max(t["grid"]["nx"] - 1, 1), "chunk_size": chunk, "has_tasks": ts is not None}
    if ts is not None:
        out["cut_per_tile"] = ts["cut"]["seconds_sum"] / max(ts["cut"]["tasks"] * 2 * t["grid"]["ny"], 1)
        out["output_mean"] = ts["output"]["seconds_sum"] / max(ts["output"]["tasks"], 1)
    return out


def model(runs: list[dict], points: int, workers: int, store_gbps: float) -> list[tuple[str, str, float]]:
    big = max((r for r in runs if r["has_tasks"]), key=lambda r: r["points"])
    tiles = math.ceil(big["tiles"] * points / big["points"])
    side = math.ceil(math.sqrt(tiles))
    pieces = math.ceil(points / big["chunk_size"])
    rng = np.random.default_rng(0)
    rows = []
    rows.append(("spacing windows", f"{pieces:,} tasks x {big['piece_plan']:.2f} s",
                 lpt_makespan(np.full(pieces, big["piece_plan"]), workers)))
    rows.append(("partition", f"{pieces:,} tasks x {big['piece_partition']:.2f} s",
                 lpt_makespan(np.full(pieces, big["piece_partition"]), workers)))
    costs = rng.choice(big["tile_costs"], size=tiles, replace=True)
    q = np.quantile(big["tile_costs"], [0.1, 0.5, 0.9])
    rows.append(("tiles", f"{tiles:,} tasks drawn from the {len(big['tile_costs'])} measured ({big['tile_costs'].min():.1f}"
                 f" / {q[0]:.1f} / {q[1]:.1f} / {q[2]:.1f} / {big['tile_costs'].max():.1f} s: min, p10, median, p90, "
                 f"max; {big['points'] / big['tiles']:,.0f} core points a tile)", lpt_makespan(costs, workers)))
    cut = big["cut_per_tile"] * 2 * side
    rows.append(("cuts", f"{side - 1:,} tasks at once, {2 * side} tiles each x {big['cut_per_tile']:.3f} s", cut))
    rows.append(("outputs", f"{tiles:,} tasks x {big['output_mean']:.2f} s",
                 lpt_makespan(np.full(tiles, big["output_mean"]), workers)))
    if len(runs) >= 2:
        (a_t, a_c), (b_t, b_c) = sorted((r["tasks"], r["client"]) for r in runs)[:2]
        slope = (b_c - a_c) / (b_t - a_t) if b_t != a_t else 0.0
        base = a_c - slope * a_t
    else:
        base, slope = big["client"], 0.0
    tasks = 2 * pieces + 2 * tiles + side
    rows.append(("client's own work", f"{base:.1f} s + {slope * 1e3:.2f} ms x {tasks:,} tasks (fit of the runs)",
                 max(base + slope * tasks, 0.0)))
    rows.append(("scheduler", f"{tasks:,} tasks x {SCHEDULER_SECONDS_PER_TASK * 1e3:.0f} ms",
                 tasks * SCHEDULER_SECONDS_PER_TASK))
    nbytes = points * (1 + big["halo_share"]) * STORE_BYTES_PER_POINT
    rows.append(("store traffic", f"{2 * nbytes / 1e9:.0f} GB written and read at {store_gbps:g} GB/s",
                 2 * nbytes / 1e9 / store_gbps))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("figures", nargs="+", type=Path, help="figures.json of survey_scale runs (two sizes)")
    ap.add_argument("--points", type=float, default=1e9)
    ap.add_argument("--machines", type=int, default=64)
    ap.add_argument("--cores", type=int, default=16)
    ap.add_argument("--store-gbps", type=float, default=5.0, help="the shared file system's aggregate GB/s")
    args = ap.parse_args(argv)
    runs = [measured(json.loads(p.read_text())) for p in args.figures]
    workers = args.machines * args.cores
    rows = model(runs, int(args.points), workers, args.store_gbps)
    print(f"{int(args.points):,} points on {args.machines} x {args.cores} = {workers:,} one-thread workers, from "
          + ", ".join(f"the {r['points']:,}-point run ({r['wall']:.0f} s, client {r['client']:.1f} s)" for r in runs))
    print()
    print("| stage | tasks and measured cost | seconds |")
    print("|---|---|---|")
    for name, how, s in rows:
        print(f"| {name} | {how} | {s:,.0f} |")
    total = sum(s for _, _, s in rows)
    print(f"| **total** | stages one after another | **{total:,.0f} s = {total / 60:.1f} min** |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
