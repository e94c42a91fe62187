"""The stage cache: an entry that cannot be read is logged, deleted and recomputed; writes are atomic and
follow the umask."""

from __future__ import annotations

import logging
import os
import stat

import numpy as np
import pytest

from pipelines.cache import StageCache, fingerprint


def _compute(calls: list):
    def run():
        calls.append(1)
        x = np.linspace(0.0, 1.0, 2000).reshape(-1, 4)
        return {"a": np.cumsum(x, axis=0), "b": np.arange(7)}
    return run


def _entry(cache: StageCache, key: str):
    return cache.root / "demo" / f"{key}.npz"


def test_clean_run_then_hit(tmp_path):
    cache = StageCache(tmp_path)
    calls: list = []
    key = fingerprint("demo", 1)
    first = cache.get("demo", key, _compute(calls))
    second = cache.get("demo", key, _compute(calls))
    assert len(calls) == 1 and cache.hits == ["demo"]
    for k in first:
        np.testing.assert_array_equal(first[k], second[k])
    assert sorted(p.name for p in _entry(cache, key).parent.iterdir()) == [f"{key}.npz"]  # no temporary files


@pytest.mark.parametrize("damage", ["truncate", "empty", "garbage", "npy"])
def test_unreadable_entry_recomputed(tmp_path, caplog, damage):
    cache = StageCache(tmp_path)
    calls: list = []
    key = fingerprint("demo", damage)
    clean = cache.get("demo", key, _compute(calls))
    path = _entry(cache, key)
    good = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(good[: len(good) // 2])
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "garbage":
        path.write_bytes(b"\x80\x04not a zip at all" * 10)
    else:
        with open(path, "wb") as fh:
            np.save(fh, np.zeros(3))
    with caplog.at_level(logging.WARNING, logger="pipelines.cache"):
        again = StageCache(tmp_path).get("demo", key, _compute(calls))
    assert len(calls) == 2
    for k in clean:
        np.testing.assert_array_equal(again[k], clean[k])
    assert path.read_bytes() == good  # the bad file replaced by a whole one
    assert any(str(path) in r.getMessage() and "recomputing" in r.getMessage() for r in caplog.records)
    third = StageCache(tmp_path)
    third.get("demo", key, _compute(calls))
    assert len(calls) == 2 and third.hits == ["demo"]


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_entries_follow_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        cache = StageCache(tmp_path)
        key = fingerprint("mode", mask)
        cache.get("demo", key, _compute([]))
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(_entry(cache, key)).st_mode) == 0o666 & ~mask


def test_disabled_cache_writes_nothing(tmp_path):
    cache = StageCache(tmp_path, enabled=False)
    calls: list = []
    cache.get("demo", "k", _compute(calls))
    cache.get("demo", "k", _compute(calls))
    assert len(calls) == 2 and not (tmp_path / "pipeline").exists()
