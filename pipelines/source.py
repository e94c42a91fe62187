"""What ``--shape`` names: a benchmark mesh, an authentic PCPNet cloud, or a user's file."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from adafit.constants import NOISE_LEVELS
from adafit.data.benchmark import SPLITS, Benchmark, sample_surface, uniform_noise
from adafit.data.download import PCPNET_URL
from adafit.data.io import MESH_SUFFIXES, read_mesh, read_scan
from adafit.data.pcpnet import load_pcpnet, pcpnet_names

#: PCPNet shapes the paper reconstructs; named without their ``100k`` suffix on the command line.
PCPNET_ALIASES = {"netsuke": "netsuke100k", "liberty": "Liberty100k", "column": "column100k"}


@dataclass
class Source:
    """A cloud to process and the truth to score it against.

    points : (n, 3) the input cloud as read (before ``--noise``; a scan's NaN rows and duplicates kept)
    normals : (n, 3) GT normals or None
    mesh : GT surface as (vertices, faces) or None
    reference : (r, 3) reference points of the true surface when there is no mesh, or None
    colors : (n, 3) uint8 colours of the points, or None
    viewpoint : (3,) sensor position, (n, 3) one per point, or None when unknown
    viewpoint_from : where the viewpoint came from (``file``, ``--viewpoint``, ``scan``), or None
    """

    name: str
    kind: str
    points: np.ndarray
    normals: np.ndarray | None = None
    mesh: tuple | None = None
    reference: np.ndarray | None = None
    colors: np.ndarray | None = None
    viewpoint: np.ndarray | None = None
    viewpoint_from: str | None = None

    @property
    def diagonal(self) -> float:
        """Bounding-box diagonal of the finite points."""
        p = self.points[np.isfinite(self.points).all(axis=1)]
        return float(np.linalg.norm(p.max(0) - p.min(0))) if len(p) else 0.0

    @property
    def has_truth(self) -> bool:
        return self.mesh is not None or self.reference is not None

    def translated(self, offset) -> Source:
        """The same source with every coordinate (points, truth, viewpoint) moved by ``offset`` (3,)."""
        off = np.asarray(offset, dtype=np.float64)
        mesh = None if self.mesh is None else (np.asarray(self.mesh[0], dtype=np.float64) + off, self.mesh[1])
        return replace(self, points=self.points + off, mesh=mesh,
                       reference=None if self.reference is None else self.reference + off,
                       viewpoint=None if self.viewpoint is None else self.viewpoint + off)

    def with_viewpoint(self, viewpoint) -> Source:
        """A copy whose sensor position is ``viewpoint``: three finite numbers (``--viewpoint x y z``)."""
        vals = list(viewpoint)
        try:
            vp = np.array([float(v) for v in vals], dtype=np.float64)
        except (TypeError, ValueError):
            vp = None
        if vp is None or vp.shape != (3,) or not np.isfinite(vp).all():
            raise ValueError(f"--viewpoint: expected three finite numbers x y z, got {' '.join(map(str, vals)) or 'nothing'}")
        return replace(self, viewpoint=vp, viewpoint_from="--viewpoint")


def available_shapes() -> list[str]:
    """Names ``--shape`` accepts besides file paths: benchmark meshes, then PCPNet clouds present."""
    bench = Benchmark()
    present = pcpnet_names()
    aliases = [a for a, target in PCPNET_ALIASES.items() if target in present]
    others = [n for n in present if n not in PCPNET_ALIASES.values()]
    return [n for sp in SPLITS for n in bench.names(sp)] + aliases + others


def resolve_shape(spec: str, *, n_points: int = 100_000, seed: int = 0, truth_from_file: bool = False) -> Source:
    """A :class:`Source` for a benchmark name, a PCPNet name (``netsuke``, ``Liberty100k``) or a file path.

    A point file has no truth, unless ``truth_from_file`` (synthetic noise is to be added: the file's
    own points are then the truth).
    """
    path = Path(spec)
    if path.suffix and (path.exists() or "/" in spec):
        if not path.is_file():
            raise ValueError(f"--shape: expected an existing file, got {spec!r} (no such file)")
        if path.suffix.lower() in MESH_SUFFIXES and path.suffix.lower() != ".ply" or _ply_has_faces(path):
            mesh = read_mesh(path)
            v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
            pts, nrm, _ = sample_surface(v, f, n_points, np.random.default_rng(seed))
            return Source(path.stem, "mesh file", pts, nrm, mesh=(v, f))
        scan = read_scan(path)
        ref = None
        if truth_from_file:
            ref = scan.points[np.isfinite(scan.points).all(axis=1)]
        return Source(path.stem, "point file", scan.points, scan.normals, reference=ref, colors=scan.colors,
                      viewpoint=scan.viewpoint, viewpoint_from=None if scan.viewpoint is None else "file")
    bench = Benchmark()
    if spec in [n for sp in SPLITS for n in bench.names(sp)]:
        s = bench.load(spec, "none")
        m = bench.mesh(spec)
        return Source(spec, "benchmark mesh", s.points, s.normals, mesh=(np.asarray(m.vertices), np.asarray(m.faces)))
    pcp = PCPNET_ALIASES.get(spec.lower(), spec)
    if pcp in pcpnet_names():
        s = load_pcpnet(pcp)
        return Source(spec, "PCPNet cloud", s.points, s.normals, reference=s.points)
    if spec.lower() in PCPNET_ALIASES:
        raise ValueError(f"--shape {spec}: the PCPNet cloud {pcp}.xyz is not under the data root; fetch the archive "
                         f"({PCPNET_URL}) with `python -m adafit.data.download`")
    raise ValueError(f"--shape: unknown shape {spec!r}; expected a file path or one of: {', '.join(available_shapes())}")


def _ply_has_faces(path: Path) -> bool:
    if path.suffix.lower() != ".ply":
        return False
    with open(path, "rb") as fh:
        head = fh.read(4096)
    for line in head.split(b"\n"):
        if line.startswith(b"element face"):
            return int(line.split()[-1]) > 0
        if line.strip() == b"end_header":
            break
    return False


def noise_width(noise: str | float | None) -> float:
    """``low``/``med``/``high`` or a number -> the width of the uniform range (fraction of the longest side)."""
    if noise in (None, "none", 0, 0.0):
        return 0.0
    if isinstance(noise, str) and noise in NOISE_LEVELS:
        return NOISE_LEVELS[noise]
    try:
        w = float(noise)
    except (TypeError, ValueError):
        raise ValueError(f"--noise: expected low, med, high or a number in [0, 1], got {noise!r}") from None
    if not 0 <= w <= 1:
        raise ValueError(f"--noise: expected a width in [0, 1] of the longest bounding-box side, got {w}")
    return w


def noisy_points(points: np.ndarray, noise, seed: int) -> np.ndarray:
    """The benchmark's noise on a cloud (uniform per coordinate, ``noise`` x the longest side wide)."""
    w = noise_width(noise)
    if w == 0:
        return points
    finite = np.isfinite(points).all(axis=1)
    if finite.all():
        return uniform_noise(points, w, np.random.default_rng(seed))
    out = points.copy()  # a scan's NaN rows stay NaN (the cleaning stage drops them)
    out[finite] = uniform_noise(points[finite], w, np.random.default_rng(seed))
    return out
