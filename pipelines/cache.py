"""Stage results cached on disk, keyed by a hash of the stage's inputs and parameters."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from adafit.data.io import atomic_path
from adafit.data.root import cache_root


def fingerprint(*parts) -> str:
    """A short hash of arrays, numbers, strings and dicts (order matters)."""
    h = hashlib.sha1()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.dtype).encode() + str(p.shape).encode())
            h.update(np.ascontiguousarray(p).tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"|")
    return h.hexdigest()[:16]


class StageCache:
    """``cache.get(stage, key, compute)``: arrays of a stage, from disk when computed before."""

    def __init__(self, root: Path | None = None, *, enabled: bool = True):
        self.root = (root or cache_root()) / "pipeline"
        self.enabled = enabled
        self.hits: list[str] = []

    def get(self, stage: str, key: str, compute: Callable[[], dict]) -> dict:
        path = self.root / stage / f"{key}.npz"
        if self.enabled and path.is_file():
            with np.load(path, allow_pickle=False) as z:
                self.hits.append(stage)
                return {k: z[k] for k in z.files}
        out = compute()
        if self.enabled:
            with atomic_path(path) as tmp, open(tmp, "wb") as fh:
                np.savez(fh, **out)
        return out
