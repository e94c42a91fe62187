"""Peak resident memory of a running process and all its children, sampled every 0.5 s until a file appears.

    python benchmarks/peak_memory.py PID OUT.json UNTIL_FILE

Writes ``{"peak_gb", "seconds", "done"}`` to OUT.json as it goes (the method of ``survey_scale.PeakMemory``, for a
run already started, e.g. to read a long run's peak before its benchmark ends).
"""

from __future__ import annotations

import json
import os
import sys
import time


def main(argv=None) -> int:
    import psutil

    pid, out, until = (argv or sys.argv[1:])[:3]
    proc = psutil.Process(int(pid))
    peak, t0 = 0, time.time()
    while not os.path.exists(until):
        total = 0
        try:
            for p in [proc, *proc.children(recursive=True)]:
                try:
                    total += p.memory_info().rss
                except psutil.Error:
                    pass
        except psutil.Error:
            break
        peak = max(peak, total)
        with open(out, "w") as fh:
            json.dump({"peak_gb": peak / 1e9, "seconds": time.time() - t0}, fh)
        time.sleep(0.5)
    with open(out, "w") as fh:
        json.dump({"peak_gb": peak / 1e9, "seconds": time.time() - t0, "done": True}, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main())
