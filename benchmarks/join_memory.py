"""The tiled job's join alone: rerun ``run_tiled`` on a block whose tiles are all in its store (cached), so that only
the plan, the join and the writing run, and report the process tree's peak memory and the stage times.

    python benchmarks/join_memory.py outputs/survey_scale/50000000/block.laz outputs/survey_scale/50000000/store
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def main(argv=None) -> int:
    import psutil
    from survey_scale import PeakMemory

    from pipelines.tiled import TileConfig, run_tiled

    laz, store = (Path(a) for a in (argv or sys.argv[1:])[:2])
    proc, t0 = psutil.Process(), time.time()

    def say(s):
        if not s.startswith("tile "):
            print(f"{time.time() - t0:7.1f} s, rss {proc.memory_info().rss / 1e9:.2f} GB: {s[:100]}", flush=True)

    with tempfile.TemporaryDirectory() as tmp, PeakMemory() as mem:
        res = run_tiled(laz, Path(tmp) / "run", config=TileConfig(), workers=2, store_root=store, progress=say)
    r = res.report
    print(f"peak {mem.peak / 1e9:.2f} GB; tiles cached {r['tiles_cached']} of {r['tiles']}; {r['stage_seconds']}; "
          f"seams doubled {r['seams']['doubled_share']}, open {r['seams']['open_length']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
