"""Stage results cached on disk, keyed by a hash of the stage's inputs and parameters."""

from __future__ import annotations

import hashlib
import json
import logging
import pickle
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from adafit.data.io import atomic_path
from adafit.data.root import cache_root

log = logging.getLogger(__name__)

#: What reading a damaged entry raises (a truncated or overwritten ``.npz``): such an entry is recomputed.
UNREADABLE = (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zlib.error, pickle.UnpicklingError)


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


def _load_npz(path: Path) -> dict:
    z = np.load(path, allow_pickle=False)
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError(f"expected an .npz archive, got a {type(z).__name__}")
    with z:
        return {k: z[k] for k in z.files}


class StageCache:
    """``cache.get(stage, key, compute)``: arrays of a stage, from disk when computed before. An entry that cannot
    be read is logged (a warning), deleted and recomputed; entries are written atomically (a temporary file,
    then a rename) with the mode the umask gives."""

    def __init__(self, root: Path | None = None, *, enabled: bool = True):
        self.root = (root or cache_root()) / "pipeline"
        self.enabled = enabled
        self.hits: list[str] = []

    def get(self, stage: str, key: str, compute: Callable[[], dict]) -> dict:
        path = self.root / stage / f"{key}.npz"
        if self.enabled and path.is_file():
            try:
                cached = _load_npz(path)
            except UNREADABLE as exc:
                log.warning("%s: cached %s result unreadable (%s: %s); deleting it and recomputing", path, stage,
                            type(exc).__name__, exc)
                path.unlink(missing_ok=True)
            else:
                self.hits.append(stage)
                return cached
        out = compute()
        if self.enabled:
            with atomic_path(path) as tmp, open(tmp, "wb") as fh:
                np.savez(fh, **out)
        return out
