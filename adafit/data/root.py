"""Where the data and the caches live.

The data root is, in order: an explicit argument, the ``ADAFIT_DATA_ROOT`` environment
variable, ``data_root`` in ``configs/paths.yaml``, then ``../shared/data`` beside the project.
The cache (generated benchmark, pipeline stages) is ``ADAFIT_CACHE`` or ``<project>/.cache``.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml

PROJECT_ROOT = Path(__file__).resolve().parents[2]
PATHS_CONFIG = PROJECT_ROOT / "configs" / "paths.yaml"


def _configured(key: str) -> str | None:
    if PATHS_CONFIG.is_file():
        cfg = yaml.safe_load(PATHS_CONFIG.read_text()) or {}
        val = cfg.get(key)
        return None if val in (None, "") else str(val)
    return None


def data_root(override: str | os.PathLike | None = None) -> Path:
    """The data root directory (holding ``meshes/`` and ``pcpnet/``); ``ValueError`` if there is none."""
    for source, cand in (
        ("argument", override),
        ("ADAFIT_DATA_ROOT", os.environ.get("ADAFIT_DATA_ROOT")),
        (str(PATHS_CONFIG), _configured("data_root")),
        ("default", PROJECT_ROOT.parent / "shared" / "data"),
    ):
        if cand is None:
            continue
        p = Path(cand).expanduser()
        if not p.is_absolute():
            p = (PROJECT_ROOT / p).resolve()
        if p.is_dir():
            return p
        if source != "default":
            raise ValueError(f"data root from {source}: expected a directory, got {str(p)!r} (missing)")
    raise ValueError(
        "no data root: set ADAFIT_DATA_ROOT to a directory holding meshes/ and pcpnet/ "
        f"(or data_root in {PATHS_CONFIG}); the default {PROJECT_ROOT.parent / 'shared' / 'data'} does not exist"
    )


def cache_root() -> Path:
    """Directory for generated data and cached stages (created on demand)."""
    p = Path(os.environ.get("ADAFIT_CACHE") or _configured("cache") or (PROJECT_ROOT / ".cache")).expanduser()
    p.mkdir(parents=True, exist_ok=True)
    return p
