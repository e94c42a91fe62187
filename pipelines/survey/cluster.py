"""The cluster a tiled job runs on: a local one or a running scheduler's (:func:`job_client`), the tile tasks with
progress (:func:`run_tile_tasks`), and waiting on it measured: what share of a run the client spends on its own work
(:func:`serial_share`)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from adafit.geometry.tiling import TileGrid, tile_label
from pipelines.cache import fingerprint
from pipelines.config import TileConfig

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


SCHEDULER_TIMEOUT_S = 10


def machine_cores() -> int:
    """The cores this process may run on (its CPU affinity): the default number of local workers."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # no sched_getaffinity on this platform
        return max(1, os.cpu_count() or 1)


def worker_memory_limit(value) -> str | int:
    """A local cluster worker's memory limit (``--worker-memory``): ``"auto"`` (Dask's: the machine's memory shared
    by the workers) or a size (``"4GB"``, ``"512MiB"``, bytes) of at least 256 MiB, as bytes. Over 95% of it the
    worker is restarted and its tile retried elsewhere (``distributed.worker.memory``)."""
    if value is None or str(value).strip().lower() == "auto":
        return "auto"
    from dask.utils import parse_bytes

    try:
        n = int(parse_bytes(value)) if isinstance(value, str) else int(value)
    except (ValueError, TypeError):
        raise ValueError(f"--worker-memory: expected auto or a size such as 4GB, got {value!r}") from None
    if n < 256 * 2**20:
        raise ValueError(f"--worker-memory: expected at least 256MiB for a worker, got {value!r}")
    return n


def make_client(scheduler: str | None, workers: int | None, worker_memory="auto"):
    """A ``dask.distributed`` client: of the scheduler at ``scheduler`` or of a new local cluster."""
    from distributed import Client, LocalCluster

    memory = worker_memory_limit(worker_memory)
    if scheduler and memory != "auto":
        raise ValueError("--worker-memory: sets a local cluster's workers; those of --scheduler have their own "
                         "(dask worker --memory-limit)")

    if scheduler:
        try:
            return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s"), None
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"--scheduler {scheduler}: expected a Dask scheduler, none answered within "
                             f"{SCHEDULER_TIMEOUT_S} s ({type(exc).__name__})") from None
    import importlib.util

    # the dashboard needs bokeh (the ``dashboard`` extra): a free port on 127.0.0.1 where it is installed
    dashboard = "127.0.0.1:0" if importlib.util.find_spec("bokeh") is not None else None
    cluster = LocalCluster(n_workers=int(workers or machine_cores()), threads_per_worker=1, processes=True,
                           memory_limit=memory, dashboard_address=dashboard,
                           host="127.0.0.1", silence_logs=40)
    return Client(cluster), cluster


def dashboard_link(client) -> str | None:
    """The Dask dashboard's address of ``client``'s scheduler, where it serves one."""
    try:
        services = client.scheduler_info().get("services", {})
    except (OSError, TimeoutError):
        return None
    return client.dashboard_link if "dashboard" in services else None


#: What a tile task imports (the reconstruct chain, torch, Open3D): every worker imports them while the client
#: partitions, so that no worker's first tile waits for them.
TILE_MODULES = ("pipelines.reconstruct", "adafit.normals", "adafit.geometry.poisson", "open3d")


def _import_tile_modules() -> None:
    import importlib

    for name in TILE_MODULES:
        importlib.import_module(name)


@contextmanager
def job_client(scheduler: str | None, workers: int | None, client=None, say: Callable[[str], None] | None = None,
               worker_memory="auto"):
    """The ``distributed.Client`` a tiled job's tiles run on: ``client`` (left open), else one of the scheduler at
    ``scheduler`` or of a new local cluster of ``workers`` one-thread processes (None: one per core,
    :func:`machine_cores`; each with ``worker_memory``, :func:`worker_memory_limit`; closed on leaving). Each of its
    workers is given a first task that imports the tile chain (:data:`TILE_MODULES`), not waited for; the dashboard
    address is said where there is one."""
    import importlib.util

    say = say or (lambda s: None)
    own = None
    if client is None:
        client, cluster = make_client(scheduler, workers, worker_memory)
        own = (client, cluster)
    try:
        from distributed import fire_and_forget

        workers_now = client.scheduler_info().get("workers", {})
        for w in workers_now:
            fire_and_forget(client.submit(_import_tile_modules, workers=[w], allow_other_workers=False, pure=False))
        # a local cluster's dashboard pages need bokeh here; a running scheduler's are its own business
        local = own is not None and own[1] is not None
        link = dashboard_link(client) if (not local or importlib.util.find_spec("bokeh") is not None) else None
        say(f"dask: {len(workers_now)} workers" +
            (f", dashboard {link}" if link else " (no dashboard: pip install 'adafit-normals[dashboard]' for one)"))
        yield client
    finally:
        if own is not None:
            own[0].close()
            if own[1] is not None:
                own[1].close()


def _duration(seconds: float) -> str:
    s = round(float(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s" if s % 60 else f"{s // 60} min"
    return f"{s // 3600} h {s % 3600 // 60} min"


def progress_bar(done: int, total: int, elapsed: float, width: int = 20) -> str:
    """``[#####               ] 25%, 30 s, about 1 min 30 s left``: ``done`` of ``total`` tiles after ``elapsed``
    seconds, the time left from the mean so far."""
    if total < 1 or not 0 <= done <= total:
        raise ValueError(f"progress_bar: expected 0 <= done <= total and total >= 1, got {done} of {total}")
    filled = int(width * done / total)
    text = f"[{'#' * filled}{' ' * (width - filled)}] {100 * done // total}%, {_duration(elapsed)}"
    if 0 < done < total:
        text += f", about {_duration(elapsed / done * (total - done))} left"
    return text


def run_tile_tasks(task, kind: str, grid: TileGrid, cfg: TileConfig, spacing: float, store: Path, manifest: dict,
               times: dict, say, line, client) -> dict[int, dict]:
    """Every tile with core points as a Dask task ``task(store, tile, grid, cfg, spacing)`` (keyed by ``kind``, tile
    and settings) on ``client``; progress one line per tile (``line(result)``). Returns {tile: result}; the first
    failing tile cancels the rest and is raised (named by the task)."""
    from distributed import KilledWorker

    tiles = [t for t in range(grid.n_tiles) if manifest["core"][t] > 0]
    t0 = time.perf_counter()
    results: dict[int, dict] = {}
    futures = {client.submit(task, str(store), t, grid.to_dict(), cfg.to_dict(), spacing,
                             key=f"{kind}-{store.name}-{t}-{fingerprint(cfg.to_dict())}", pure=False, retries=0): t
               for t in tiles}
    for fut in completed(list(futures), times):
        t = futures[fut]
        try:
            r = fut.result()
        except (RuntimeError, KilledWorker) as exc:
            for other in futures:
                other.cancel()
            if isinstance(exc, KilledWorker):  # its workers died under it (killed, or over their memory limit)
                raise RuntimeError(f"{tile_label(grid, t)}: every worker that ran it died ({exc}); a larger "
                                   "--worker-memory or a smaller tile.budget may help") from None
            raise
        results[t] = r
        ix, iy = grid.ij(t)
        bar = progress_bar(len(results), len(tiles), time.perf_counter() - t0)
        say(f"{kind} {len(results)}/{len(tiles)} {bar} (column {ix}, row {iy}): {line(r)}")
    times["tiles"] = round(time.perf_counter() - t0, 2)
    if manifest.get("copc"):  # no partition pass: the counts are the tiles' own
        held = np.zeros(grid.n_tiles, dtype=np.int64)
        core = np.zeros(grid.n_tiles, dtype=np.int64)
        for t, r in results.items():
            held[t], core[t] = r["held"], r["core_rows_in"]
        manifest.update(held=held.tolist(), core=core.tolist(), kept_rows=int(core.sum()))
    return results
