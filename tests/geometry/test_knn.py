"""k-nearest neighbours (adafit/geometry/knn.py): the query against a brute-force search, and the threads a query
uses, from ``OMP_NUM_THREADS`` as a Dask worker sets it."""

from __future__ import annotations

import signal

import numpy as np
import pytest
from scipy.spatial import cKDTree

from adafit.geometry.knn import knn_points, query_threads, query_tree


def test_knn_points_equals_brute_force():
    rng = np.random.default_rng(0)
    pts, q = rng.normal(size=(500, 3)), rng.normal(size=(40, 3))
    got = knn_points(pts, q, 7)
    d = np.linalg.norm(q[:, None] - pts[None], axis=2)
    want = np.argsort(d, axis=1)[:, :7]
    assert np.array_equal(got.idx, want)
    assert np.allclose(got.dists, np.take_along_axis(d, want, axis=1))


@pytest.mark.parametrize(("value", "threads"), [(None, -1), ("", -1), ("1", 1), (" 3 ", 3), ("0", -1)])
def test_query_threads_follows_omp_num_threads(monkeypatch, value, threads):
    if value is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", value)
    assert query_threads() == threads


def test_query_threads_refuses_a_bad_omp_num_threads(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "two")
    with pytest.raises(ValueError, match="OMP_NUM_THREADS: expected a whole number of threads, got 'two'"):
        query_threads()


def test_a_dask_worker_queries_with_one_thread():
    # tile tasks side by side on a machine's cores must not each take every core
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      host="127.0.0.1") as cluster, Client(cluster) as client:
        assert client.submit(query_threads, pure=False).result() == 1


class _SlowTree:
    """A tree whose threaded query takes a SIGINT half-way and then still has to finish its work."""

    def __init__(self):
        self.finished = False

    def query(self, queries, k=1, workers=1):
        signal.raise_signal(signal.SIGINT)
        for _ in range(1000):  # Python code after the signal: an unheld interrupt is raised in here
            pass
        self.finished = True
        return np.zeros(len(queries)), np.zeros(len(queries), dtype=np.int64)


def test_an_interrupt_waits_for_a_threaded_query():
    tree = _SlowTree()
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        query_tree(tree, np.zeros((3, 3)), workers=2)
    assert tree.finished  # the interrupt came after the query's threads were done with its arrays
    assert signal.getsignal(signal.SIGINT) is before


def test_query_tree_equals_scipy():
    rng = np.random.default_rng(1)
    pts, q = rng.normal(size=(300, 3)), rng.normal(size=(50, 3))
    tree = cKDTree(pts)
    for k in (1, 4):
        for workers in (1, 2):
            got, want = query_tree(tree, q, k, workers=workers), tree.query(q, k=k)
            assert np.array_equal(got[1], want[1]) and np.array_equal(got[0], want[0])
