"""Waiting on the cluster, measured: what share of a tiled run the client spends on its own work."""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator

#: The key of ``times`` that :func:`completed` adds the client's waiting to.
WAITING = "waiting_on_tasks"


def completed(futures: Iterable, times: dict | None = None) -> Iterator:
    """``distributed.as_completed(futures)``, each future yielded once it has finished (its ``result()`` is the
    caller's: a failed task raises there); the seconds the client spends blocked on them are added to
    ``times[WAITING]``."""
    from distributed import as_completed

    it = iter(as_completed(list(futures)))
    while True:
        t0 = time.perf_counter()
        try:
            fut = next(it)
        except StopIteration:
            return
        finally:
            if times is not None:
                times[WAITING] = round(times.get(WAITING, 0.0) + time.perf_counter() - t0, 3)
        yield fut


def serial_share(times: dict, wall: float) -> dict:
    """The client/worker split of a run of ``wall`` seconds: the client's own work (wall minus waiting on tasks) and
    its share of the run."""
    waited = float(times.get(WAITING, 0.0))
    own = max(0.0, wall - waited)
    return {"client_seconds": round(own, 2), "waiting_on_tasks_seconds": round(waited, 2),
            "serial_share": round(own / wall, 4) if wall > 0 else 0.0}
