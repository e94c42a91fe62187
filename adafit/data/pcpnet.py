"""Authentic PCPNet shapes under ``<data root>/pcpnet``, by name (``armadillo100k``, ``netsuke100k``...)."""

from __future__ import annotations

from pathlib import Path

from adafit.data.download import PCPNET_URL
from adafit.data.io import read_curv, read_normals, read_pidx, read_xyz
from adafit.data.root import data_root
from adafit.data.shape import Shape


def pcpnet_dir(root: Path | None = None) -> Path:
    return (root or data_root()) / "pcpnet"


def pcpnet_names(root: Path | None = None) -> list[str]:
    """Names of the PCPNet clouds present (stems of the ``.xyz`` files)."""
    d = pcpnet_dir(root)
    return sorted(p.stem for p in d.glob("*.xyz")) if d.is_dir() else []


def load_pcpnet(name: str, root: Path | None = None) -> Shape:
    """A PCPNet cloud with whatever of ``.normals``, ``.curv``, ``.pidx`` exists beside it."""
    d = pcpnet_dir(root)
    xyz = d / f"{name}.xyz"
    if not xyz.is_file():
        have = ", ".join(pcpnet_names(root)) or "none"
        raise ValueError(
            f"PCPNet shape {name!r}: expected {xyz}, got no such file (present: {have}); "
            f"fetch the archive ({PCPNET_URL}) with `python -m adafit.data.download`"
        )
    pts = read_xyz(xyz)
    opt = {}
    for suffix, reader, key in ((".normals", read_normals, "normals"), (".curv", read_curv, "curvatures"), (".pidx", read_pidx, "test_idx")):
        f = d / f"{name}{suffix}"
        if f.is_file():
            opt[key] = reader(f)
    if "normals" in opt and len(opt["normals"]) != len(pts):
        raise ValueError(f"{d / (name + '.normals')}: expected {len(pts)} normals (one per point), got {len(opt['normals'])}")
    return Shape(name, pts, meta={"source": str(xyz)}, **opt)
