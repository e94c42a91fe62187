"""Trained models shipped with the package, by name."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "checkpoints"

#: The one shipped model (``adafit/checkpoints/adafit-lite.pt``, its card beside it): the default normals of
#: ``estimate_normals``, the ``adafit.estimate`` CLI, both jobs and the benchmark.
DEFAULT_MODEL = "adafit-lite"


def available_models() -> list[str]:
    """Names of the shipped checkpoints: :data:`DEFAULT_MODEL` (other models are given by checkpoint path)."""
    return [DEFAULT_MODEL] if (CHECKPOINT_DIR / f"{DEFAULT_MODEL}.pt").is_file() else []


def resolve_checkpoint(model: str) -> Path:
    """Path of a shipped model name or an existing checkpoint file; ``ValueError`` otherwise."""
    p = Path(model)
    if p.suffix == ".pt" and p.is_file():
        return p
    cand = CHECKPOINT_DIR / f"{model}.pt"
    if model in available_models():
        return cand
    known = ", ".join(available_models()) or "none shipped yet"
    raise ValueError(
        f"unknown normal estimator {model!r}: expected one of pca, jet, open3d, cgal-jet, cgal-pca, cgal-vcm, "
        f"a trained model ({known}) or a path to a .pt checkpoint"
    )


def checkpoint_digest(model: str) -> str:
    """SHA-1 (hex) of a model's checkpoint file; computed once per file version (path, size, mtime)."""
    path = resolve_checkpoint(model).resolve()
    st = path.stat()
    return _digest(str(path), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _digest(path: str, size: int, mtime_ns: int) -> str:
    return hashlib.sha1(Path(path).read_bytes()).hexdigest()
