"""Peak resident memory of a running process and all its children, sampled every 0.5 s until a file appears.

    python benchmarks/peak_memory.py PID OUT.json UNTIL_FILE

Writes ``{"peak_gb", "seconds", "done"}`` to OUT.json every 10 s and at the end (``survey_scale.PeakMemory`` on a run
already started, e.g. to read a long run's peak before its benchmark ends).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    from survey_scale import PeakMemory

    pid, out, until = (argv or sys.argv[1:])[:3]
    t0 = time.time()
    with PeakMemory(pid=int(pid)) as mem:
        while not os.path.exists(until):
            Path(out).write_text(json.dumps({"peak_gb": mem.peak / 1e9, "seconds": time.time() - t0}))
            time.sleep(10)
    Path(out).write_text(json.dumps({"peak_gb": mem.peak / 1e9, "seconds": time.time() - t0, "done": True}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
