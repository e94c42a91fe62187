"""What ``--shape`` names: a benchmark mesh, an authentic PCPNet cloud, or a user's file (a point cloud, a mesh,
or a survey file: LAS/LAZ/COPC, E57).

Importing this module is cheap (numpy only): the readers, the benchmark and the PCPNet files are imported when a
source is made, so that :func:`check_shape` can refuse a bad path before any heavy import.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from adafit.data.io import CLOUD_SUFFIXES, MESH_SUFFIXES
from adafit.data.survey import SURVEY_SUFFIXES, survey_suffix

if TYPE_CHECKING:
    from adafit.data.survey import SurveyCloud

#: Suffixes of the files ``--shape`` takes.
FILE_SUFFIXES = tuple(dict.fromkeys((*CLOUD_SUFFIXES, *SURVEY_SUFFIXES, *MESH_SUFFIXES)))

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
    viewpoint_from : where the viewpoint came from (``file``, ``given``, ``scan``), or None
    survey : the survey file's every dimension, header and CRS (:class:`adafit.data.survey.SurveyCloud`) for a
        LAS/LAZ/COPC/E57 input, else None; its rows are the file's, ``rows`` maps this source's rows to them
    rows : (n,) the survey row of each of ``points`` (after a class filter), or None when they are the same rows
    notes : what the file held that was not used (e.g. a non-finite PCD VIEWPOINT), for the report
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
    survey: SurveyCloud | None = field(default=None, repr=False)
    rows: np.ndarray | None = None
    notes: tuple = ()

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

    def subset(self, keep: np.ndarray) -> Source:
        """The source restricted to the rows ``keep`` ((n,) bool or indices): points and every per-point field;
        ``rows`` then maps each kept point to its survey row. The truth (a mesh, reference points) stays whole."""
        keep = np.flatnonzero(keep) if np.asarray(keep).dtype == bool else np.asarray(keep)

        def rows_of(a):
            return None if a is None or np.ndim(a) != 2 or len(a) != len(self.points) else a[keep]

        vp = self.viewpoint if self.viewpoint is None or self.viewpoint.ndim == 1 else self.viewpoint[keep]
        return replace(self, points=self.points[keep], normals=rows_of(self.normals), colors=rows_of(self.colors),
                       viewpoint=vp, rows=keep if self.rows is None else self.rows[keep])

    def input_rows(self, index: np.ndarray) -> np.ndarray:
        """The file's rows of this source's rows ``index`` (the survey rows after a class filter)."""
        return index if self.rows is None else self.rows[index]

    def with_viewpoint(self, viewpoint) -> Source:
        """A copy whose sensor position is ``viewpoint``: three finite numbers (``--viewpoint x y z``)."""
        vals = list(viewpoint)
        try:
            vp = np.array([float(v) for v in vals], dtype=np.float64)
        except (TypeError, ValueError):
            vp = None
        if vp is None or vp.shape != (3,) or not np.isfinite(vp).all():
            raise ValueError(f"viewpoint: expected three finite numbers x y z, got {' '.join(map(str, vals)) or 'nothing'}")
        return replace(self, viewpoint=vp, viewpoint_from="given")


def as_source(source, *, n_points: int = 100_000, truth_from_file: bool = False) -> Source:
    """What the jobs' ``run`` takes as a :class:`Source`: a Source as it is, an (n, 3) array (rows as scanned: NaN
    rows and duplicates allowed), an Open3D or trimesh cloud, or a name or path (:func:`resolve_shape`)."""
    if isinstance(source, Source):
        return source
    if isinstance(source, (str, Path)):
        return resolve_shape(str(source), n_points=n_points, truth_from_file=truth_from_file)
    if hasattr(source, "points") and not isinstance(source, np.ndarray):  # Open3D PointCloud, trimesh PointCloud
        colors = None
        if hasattr(source, "has_colors") and source.has_colors():
            colors = np.round(np.asarray(source.colors) * 255).astype(np.uint8)
        source = np.asarray(source.points if not hasattr(source, "vertices") else source.vertices)
        pts = np.asarray(source, dtype=np.float64)
        return Source("cloud", "array", pts, colors=colors,
                      reference=pts[np.isfinite(pts).all(axis=1)] if truth_from_file else None)
    arr = np.asarray(source)
    if arr.dtype.kind not in "fiu" or arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"points: expected an (n, 3) array of real numbers, got shape {arr.shape} of {arr.dtype}")
    pts = arr.astype(np.float64)
    return Source("cloud", "array", pts, reference=pts[np.isfinite(pts).all(axis=1)] if truth_from_file else None)


def available_shapes() -> list[str]:
    """Names ``--shape`` accepts besides file paths: benchmark meshes, then PCPNet clouds present."""
    from adafit.data.benchmark import SPLITS, Benchmark
    from adafit.data.pcpnet import pcpnet_names

    bench = Benchmark()
    present = pcpnet_names()
    aliases = [a for a, target in PCPNET_ALIASES.items() if target in present]
    others = [n for n in present if n not in PCPNET_ALIASES.values()]
    return [n for sp in SPLITS for n in bench.names(sp)] + aliases + others


def _named_shape(spec: str) -> bool:
    """Whether ``spec`` names a benchmark mesh or a PCPNet cloud under the data root (a directory listing only)."""
    from adafit.data.root import data_root

    try:
        root = data_root()
    except ValueError:
        return False
    if spec.lower() in PCPNET_ALIASES or (root / "pcpnet" / f"{spec}.xyz").is_file():
        return True
    meshes = root / "meshes"
    return meshes.is_dir() and any(p.stem == spec for d in meshes.iterdir() if d.is_dir() for p in d.iterdir())


def check_shape(spec: str) -> Path | None:
    """What ``--shape`` names, checked without reading anything: the file's path, or None for a shape name.

    A value with a file suffix (:data:`FILE_SUFFIXES`), a ``/``, or that exists is a path: it must be an existing
    file with one of those suffixes. A value with another suffix must name a benchmark or PCPNet shape. Raises a
    ``ValueError`` naming the value otherwise (cheap: the command lines call it before their heavy imports).
    """
    path = Path(spec)
    known = survey_suffix(path) is not None or path.suffix.lower() in FILE_SUFFIXES
    if not (known or "/" in spec or (path.suffix and path.exists())):
        if path.suffix and not _named_shape(spec):
            raise ValueError(f"shape: expected a file ending in {' '.join(FILE_SUFFIXES)} or a shape name, got {spec!r} "
                             f"(unknown suffix {path.suffix!r})")
        return None
    if not path.exists():
        raise ValueError(f"shape: expected an existing file, got {spec!r} (no such file)")
    if not path.is_file():
        raise ValueError(f"shape: expected an existing file, got {spec!r} (not a regular file)")
    if not known:
        raise ValueError(f"shape: expected a file ending in {' '.join(FILE_SUFFIXES)}, got {spec!r} "
                         f"(unknown suffix {path.suffix!r})")
    return path


def survey_source(path: Path, *, truth_from_file: bool = False) -> Source:
    """A :class:`Source` of a LAS/LAZ/COPC/E57 file (:func:`adafit.data.survey.read_survey`): its points, colours,
    per-point scan positions (E57) as the viewpoint, and every dimension in ``survey``."""
    from adafit.data.survey import read_survey

    cloud = read_survey(path)
    suf = survey_suffix(path)
    name = path.name[: -len(suf)] if suf else path.stem
    ref = cloud.points if truth_from_file else None
    return Source(name, f"{cloud.format.upper()} file", cloud.points, reference=ref, colors=cloud.colors,
                  viewpoint=cloud.viewpoint, viewpoint_from=None if cloud.viewpoint is None else "file", survey=cloud)


def resolve_shape(spec: str, *, n_points: int = 100_000, seed: int = 0, truth_from_file: bool = False) -> Source:
    """A :class:`Source` for a benchmark name, a PCPNet name (``netsuke``, ``Liberty100k``) or a file path.

    A point file has no truth, unless ``truth_from_file`` (synthetic noise is to be added: the file's
    own points are then the truth).
    """
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 16:
        raise ValueError(f"n_points: expected at least 16 points to sample from a mesh, got {n_points!r}")
    path = check_shape(spec)
    if path is not None:
        from adafit.data.io import read_mesh, read_scan

        if survey_suffix(path) is not None:
            return survey_source(path, truth_from_file=truth_from_file)
        if path.suffix.lower() in MESH_SUFFIXES and path.suffix.lower() != ".ply" or _ply_has_faces(path):
            from adafit.data.benchmark import sample_surface

            mesh = read_mesh(path)
            v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
            pts, nrm, _ = sample_surface(v, f, n_points, np.random.default_rng(seed))
            return Source(path.stem, "mesh file", pts, nrm, mesh=(v, f))
        scan = read_scan(path)
        ref = None
        if truth_from_file:
            ref = scan.points[np.isfinite(scan.points).all(axis=1)]
        return Source(path.stem, "point file", scan.points, scan.normals, reference=ref, colors=scan.colors,
                      viewpoint=scan.viewpoint, viewpoint_from=None if scan.viewpoint is None else "file", notes=scan.notes)
    from adafit.data.benchmark import SPLITS, Benchmark
    from adafit.data.download import PCPNET_URL
    from adafit.data.pcpnet import load_pcpnet, pcpnet_names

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
        raise ValueError(f"shape {spec}: the PCPNet cloud {pcp}.xyz is not under the data root; fetch the archive "
                         f"({PCPNET_URL}) with `python -m adafit.data.download`")
    raise ValueError(f"shape: unknown shape {spec!r}; expected a file path or one of: {', '.join(available_shapes())}")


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
    from adafit.constants import NOISE_LEVELS

    if noise in (None, "none", 0, 0.0):
        return 0.0
    if isinstance(noise, str) and noise in NOISE_LEVELS:
        return NOISE_LEVELS[noise]
    try:
        w = float(noise)
    except (TypeError, ValueError):
        raise ValueError(f"noise: expected low, med, high or a number in [0, 1], got {noise!r}") from None
    if not 0 <= w <= 1:
        raise ValueError(f"noise: expected a width in [0, 1] of the longest bounding-box side, got {w}")
    return w


def noisy_points(points: np.ndarray, noise, seed: int) -> np.ndarray:
    """The benchmark's noise on a cloud (uniform per coordinate, ``noise`` x the longest side wide)."""
    from adafit.data.benchmark import uniform_noise

    w = noise_width(noise)
    if w == 0:
        return points
    finite = np.isfinite(points).all(axis=1)
    if finite.all():
        return uniform_noise(points, w, np.random.default_rng(seed))
    out = points.copy()  # a scan's NaN rows stay NaN (the cleaning stage drops them)
    out[finite] = uniform_noise(points[finite], w, np.random.default_rng(seed))
    return out
