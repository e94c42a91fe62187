"""The tiled job's wall time from two checkouts of this project on one block, in alternating pairs (A B, then B A,
...), each run a fresh process with a fresh tile store: how a code change moves the time when the machine drifts.

    git worktree add /tmp/base 897b773
    python benchmarks/tiled_ab.py --a /tmp/base --b . --block outputs/workers_speedup/2000000/block.laz --pairs 2

Prints one JSON line per run (wall, tile stage, per-tile seconds summed, faces) and the ratios A / B.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

RUN = """
import json, sys, time
sys.path.insert(0, {root!r})
from pipelines.tiled import TileConfig, run_tiled
if __name__ == "__main__":
    t = time.perf_counter()
    r = run_tiled({block!r}, {out!r}, config=TileConfig().updated(budget={budget}), workers={workers},
                  store_root={store!r}).report
    print(json.dumps({{"wall": round(time.perf_counter() - t, 2), "tiles": r["stage_seconds"]["tiles"],
                      "per_tile_sum": r["tile_stage_seconds_sum"]["tile_total"], "faces": r["mesh"]["faces"]}}))
"""


def one_run(root: Path, block: Path, budget: int, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "run.py"
        script.write_text(RUN.format(root=str(root), block=str(block), out=str(Path(tmp) / "run"),
                                     store=str(Path(tmp) / "store"), budget=budget, workers=workers))
        p = subprocess.run([sys.executable, str(script)], cwd=root, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        raise RuntimeError(f"{root}: the run failed: {p.stderr.strip().splitlines()[-1:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", type=Path, required=True, help="checkout A (e.g. a git worktree of the base commit)")
    ap.add_argument("--b", type=Path, required=True, help="checkout B")
    ap.add_argument("--block", type=Path, required=True, help="a LAS/LAZ block")
    ap.add_argument("--budget", type=int, default=125_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--pairs", type=int, default=2)
    args = ap.parse_args(argv)
    ratios = []
    for i in range(args.pairs):
        got = {}
        for name in ("a", "b") if i % 2 == 0 else ("b", "a"):
            got[name] = one_run(getattr(args, name).resolve(), args.block.resolve(), args.budget, args.workers)
            print(json.dumps({"pair": i + 1, "checkout": name, **got[name]}), flush=True)
        ratios.append(got["a"]["wall"] / got["b"]["wall"])
    print(f"wall A / B: median {statistics.median(ratios):.3f} of {[round(r, 3) for r in ratios]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
