"""k-nearest-neighbour search over a cloud (exact, KD-tree)."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree


class KNN(NamedTuple):
    """Result of :func:`knn_points`.

    dists : (m, k) float64, ascending along each row
    idx : (m, k) int64 indices into the cloud
    """

    dists: np.ndarray
    idx: np.ndarray


def query_threads() -> int:
    """Threads for a KD-tree query (scipy's ``workers``): ``OMP_NUM_THREADS`` where it is set, as a Dask worker sets
    it (to 1: tasks side by side then do not oversubscribe the cores), else every core (-1)."""
    raw = os.environ.get("OMP_NUM_THREADS", "").strip()
    if not raw:
        return -1
    try:
        n = int(raw)
    except ValueError:
        raise ValueError(f"OMP_NUM_THREADS: expected a whole number of threads, got {raw!r}") from None
    return n if n >= 1 else -1


@contextlib.contextmanager
def _interrupts_held():
    """Hold SIGINT and SIGTERM back until the block ends, then deliver them to their handlers. scipy runs a
    threaded query in threads of its own and waits for them in Python: an interrupt raised in that wait would
    unwind and free the result arrays while those threads still write into them (seen as SIGSEGV after SIGTERM).
    Only the main thread takes Python's signals, so elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(sig)
        if handler is not None:  # None: a handler set outside Python, left as it is
            previous[sig] = signal.signal(sig, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for sig in dict.fromkeys(caught):
            signal.raise_signal(sig)


def query_tree(tree: cKDTree, queries: np.ndarray, k: int = 1, *, workers: int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """``tree.query(queries, k)`` over ``workers`` threads (None: :func:`query_threads`), safe to interrupt: a
    SIGINT or SIGTERM during a threaded query takes effect once its threads are done. Returns scipy's
    ``(dists, idx)``: (m,) for k=1, else (m, k)."""
    workers = query_threads() if workers is None else workers
    if workers == 1:
        return tree.query(queries, k=k)
    with _interrupts_held():
        return tree.query(queries, k=k, workers=workers)


def knn_points(points: np.ndarray, queries: np.ndarray, k: int, *, tree: cKDTree | None = None,
               workers: int | None = None) -> KNN:
    """The ``k`` nearest cloud points of each query, nearest first (a query in the cloud finds itself).

    Parameters
    ----------
    points : (n, 3) float
    queries : (m, 3) float
    k : number of neighbours, 1 <= k <= n
    tree : a KD-tree already built on ``points``
    workers : threads for the query (-1: all; None: :func:`query_threads`)
    """
    n = len(points)
    if not 1 <= k <= n:
        raise ValueError(f"knn_points: expected 1 <= k <= number of points ({n}), got k={k}")
    tree = cKDTree(points) if tree is None else tree
    dists, idx = query_tree(tree, queries, k, workers=workers)
    if k == 1:
        dists, idx = dists[:, None], idx[:, None]
    return KNN(np.asarray(dists, dtype=np.float64), np.asarray(idx, dtype=np.int64))


def random_sources(n: int, fraction: float, *, seed: int | list[int] = 0) -> np.ndarray:
    """A reproducible random ``fraction`` of n points, as ascending (round(fraction * n),) int indices: the
    ``sources`` that widen a neighbourhood without more neighbours (:func:`adafit.geometry.patches.extract_patches`,
    :func:`adafit.geometry.normal_filter.filter_normals`). ``seed``: an int or a list of ints."""
    if not (isinstance(fraction, (int, float)) and 0 < fraction <= 1):
        raise ValueError(f"random_sources: expected a fraction in (0, 1], got {fraction!r}")
    m = max(1, round(fraction * n))
    return np.sort(np.random.default_rng(seed).choice(n, m, replace=False))
