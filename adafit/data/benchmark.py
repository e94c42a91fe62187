"""The PCPNet-protocol mesh benchmark: clouds with exact ground truth sampled from the meshes
under ``<data root>/meshes/{train,test,extra_train,val}``.

For every mesh, deterministically from ``seed`` and the mesh's name:

1. **Normalise**: translate the bounding-box centre to the origin, scale to a unit diagonal.
2. **Subdivide** (only the meshes listed in ``subdivide``): Loop subdivision until the mesh has at
   least ``subdivide_min_faces`` faces. These are coarse organic/smooth meshes whose face normals
   jump by several degrees between faces; their GT surface becomes the smooth Loop surface. CAD
   meshes are never subdivided (their flat faces and sharp edges are the truth).
3. **Sample** ``n_points`` points uniformly by area; each point's GT normal is its face's exact normal.
4. **Test indices**: ``n_test`` distinct indices drawn uniformly.
5. **Variants** (the six columns of PCPNet's table):

   - ``none``: the clean cloud;
   - ``low``/``med``/``high``: every coordinate moved by independent uniform noise on
     ``[-w L / 2, +w L / 2]``, ``L`` the longest side of the clean cloud's bounding box,
     ``w`` = 0.01 / 0.05 / 0.1 (PCPNet's file suffixes; the authentic high-noise armadillo matches
     this model, see ``results/benchmark.md``). Same point order and test indices as ``none``.
   - ``stripes``: the clean cloud, split into ``stripes`` slabs of equal width along the longest
     bounding-box axis; points in every second slab are kept with probability ``density_min_keep``,
     the others always.
   - ``gradient``: the clean cloud, each point kept with probability falling linearly from 1 at
     the minimum to ``density_min_keep`` at the maximum of the longest bounding-box axis.

   Density variants get their own ``n_test`` test indices, drawn uniformly from the kept points.

Generated once into ``<cache>/benchmark/<hash of the config>/`` and reused.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from adafit.cli import cli_main, make_parser
from adafit.constants import LABELS, TABLE_COLUMNS
from adafit.data.io import atomic_path, read_mesh
from adafit.data.root import PROJECT_ROOT, cache_root, data_root
from adafit.data.shape import Shape
from adafit.geometry.labels import nearest_reference_normals
from adafit.geometry.surface_distance import sample_surface
from adafit.geometry.transform import linear_map, random_stretch

log = logging.getLogger(__name__)

#: Mesh folders under ``<data root>/meshes``: ``train``/``test`` (the PCPNet-protocol split),
#: ``extra_train`` (more training shapes from other collections) and ``val`` (model selection only,
#: never trained on).
SPLITS = ("train", "test", "extra_train", "val")
#: Splits a data root may lack (then they have no shapes).
OPTIONAL_SPLITS = ("extra_train", "val")
VARIANTS = TABLE_COLUMNS
NOISE_VARIANTS = ("none", "low", "med", "high")


@dataclass(frozen=True)
class BenchmarkConfig:
    """How the benchmark is generated."""

    n_points: int = 100_000
    """Points sampled per mesh."""
    n_test: int = 5000
    """Evaluation points per cloud."""
    seed: int = 20211011
    """Base seed; each mesh and variant derives its own from it and its name."""
    noise: dict = field(default_factory=lambda: {"low": 0.01, "med": 0.05, "high": 0.1})
    """Full width of the uniform noise range per coordinate, as a fraction of the longest bbox side."""
    density_min_keep: float = 0.1
    """Lowest keep probability of the density variants."""
    stripes: int = 8
    """Number of slabs of the ``stripes`` variant."""
    subdivide_min_faces: int = 30000
    """Loop-subdivide the listed meshes until they have at least this many faces."""
    subdivide: tuple = ()
    """Names of the meshes to subdivide."""

    @classmethod
    def from_yaml(cls, path: str | Path = PROJECT_ROOT / "configs" / "benchmark.yaml") -> BenchmarkConfig:
        raw = yaml.safe_load(Path(path).read_text()) or {}
        known = set(cls.__dataclass_fields__)
        extra = set(raw) - known
        if extra:
            raise ValueError(f"{path}: unknown benchmark setting(s) {sorted(extra)}; expected some of {sorted(known)}")
        raw["subdivide"] = tuple(raw.get("subdivide", ()))
        return cls(**raw)

    def digest(self) -> str:
        return hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:10]


def mesh_files(split: str, root: Path | None = None) -> dict[str, Path]:
    """Mesh files of a split by shape name (file stem)."""
    if split not in SPLITS:
        raise ValueError(f"benchmark split: expected one of {SPLITS}, got {split!r}")
    d = (root or data_root()) / "meshes" / split
    if not d.is_dir() and split in OPTIONAL_SPLITS:
        return {}
    if not d.is_dir():
        raise ValueError(f"benchmark: expected a directory of meshes at {d}, got none")
    return {p.stem: p for p in sorted(d.iterdir()) if p.is_file() and not p.name.startswith(".")}


def shape_names(split: str) -> list[str]:
    """Names of the benchmark shapes of a split."""
    return list(mesh_files(split))


def _rng(seed: int, *keys: str) -> np.random.Generator:
    return np.random.default_rng([seed, *(zlib.crc32(k.encode()) for k in keys)])


def normalise_mesh(mesh):
    """Copy of ``mesh`` with its bounding-box centre at the origin and a unit diagonal."""
    m = mesh.copy()
    lo, hi = m.bounds
    m.apply_translation(-(lo + hi) / 2)
    m.apply_scale(1.0 / float(np.linalg.norm(hi - lo)))
    return m


def longest_side(points: np.ndarray) -> float:
    """L, the longest bounding-box side of (n, 3) points: the scale of the benchmark's noise widths."""
    return float((points.max(0) - points.min(0)).max())


def uniform_noise(points: np.ndarray, width: float, rng: np.random.Generator) -> np.ndarray:
    """Points moved per coordinate by U(-w L/2, w L/2), L the longest bounding-box side (:func:`longest_side`)."""
    return points + rng.uniform(-0.5, 0.5, size=points.shape) * (width * longest_side(points))


def density_keep_mask(points: np.ndarray, kind: str, rng: np.random.Generator, *, min_keep: float, stripes: int) -> np.ndarray:
    """Boolean (n,) mask of the points kept by the ``stripes`` or ``gradient`` density variant."""
    lo, hi = points.min(0), points.max(0)
    axis = int(np.argmax(hi - lo))
    t = (points[:, axis] - lo[axis]) / (hi[axis] - lo[axis])
    if kind == "gradient":
        keep_p = 1.0 - (1.0 - min_keep) * t
    elif kind == "stripes":
        band = np.minimum((t * stripes).astype(int), stripes - 1)
        keep_p = np.where(band % 2 == 1, min_keep, 1.0)
    else:
        raise ValueError(f"density variant: expected 'stripes' or 'gradient', got {kind!r}")
    return rng.random(len(points)) < keep_p


def draw_variant(points: np.ndarray, normals: np.ndarray, test_idx: np.ndarray, variant: str,
                 config: BenchmarkConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One realisation of ``variant`` from the clean cloud: ``(points, normals, test_idx)``.

    points, normals : (n, 3) the clean samples and their GT normals; test_idx : (m,) int the clean
    cloud's test indices. Noise variants keep the point order and ``test_idx``; density variants
    keep a subset and draw their own ``min(n_test, kept)`` test indices from it.
    """
    if variant == "none":
        return points, normals, test_idx
    if variant in config.noise:
        return uniform_noise(points, config.noise[variant], rng), normals, test_idx
    if variant not in VARIANTS:
        raise ValueError(f"benchmark variant: expected one of {VARIANTS}, got {variant!r}")
    keep = density_keep_mask(points, variant, rng, min_keep=config.density_min_keep, stripes=config.stripes)
    kept = int(keep.sum())
    idx = np.sort(rng.choice(kept, size=min(config.n_test, kept), replace=False))
    return points[keep], normals[keep], idx


def _check_variant_and_labels(variant: str, labels: str) -> None:
    if variant not in VARIANTS:
        raise ValueError(f"benchmark variant: expected one of {VARIANTS}, got {variant!r}")
    if labels not in LABELS:
        raise ValueError(f"benchmark labels: expected one of {LABELS}, got {labels!r}")


class Benchmark:
    """The generated benchmark under one config, with lazy generation and a cache."""

    def __init__(self, config: BenchmarkConfig | None = None, *, root: Path | None = None, cache: Path | None = None):
        self.config = config or BenchmarkConfig.from_yaml()
        self.root = root or data_root()
        self.dir = (cache or cache_root()) / "benchmark" / self.config.digest()

    def names(self, split: str) -> list[str]:
        return list(mesh_files(split, self.root))

    def split_of(self, name: str) -> str:
        for split in SPLITS:
            if name in mesh_files(split, self.root):
                return split
        raise ValueError(
            f"benchmark shape: expected one of {', '.join(n for sp in SPLITS for n in self.names(sp))}, got {name!r}"
        )

    def _shape_dir(self, name: str) -> Path:
        return self.dir / self.split_of(name) / name

    def is_generated(self, name: str) -> bool:
        return (self._shape_dir(name) / "done.json").is_file()

    def generate(self, name: str) -> float:
        """Generate (or find cached) all variants of one shape; returns the seconds spent."""
        if self.is_generated(name):
            return 0.0
        t0 = time.perf_counter()
        cfg = self.config
        split = self.split_of(name)
        mesh = normalise_mesh(read_mesh(mesh_files(split, self.root)[name]))
        subdivided = 0
        if name in cfg.subdivide:
            import trimesh

            v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
            while len(f) < cfg.subdivide_min_faces:
                v, f = trimesh.remesh.subdivide_loop(v, f, iterations=1)
                subdivided += 1
            mesh = normalise_mesh(trimesh.Trimesh(v, f, process=False))
        rng = _rng(cfg.seed, name, "sample")
        pts, nrm, _ = sample_surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), cfg.n_points, rng)
        test_idx = np.sort(_rng(cfg.seed, name, "test").choice(cfg.n_points, size=cfg.n_test, replace=False))
        out = self._shape_dir(name)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / "mesh.ply") as tmp:
            mesh.export(tmp)
        for variant in VARIANTS:
            v_pts, v_nrm, v_idx = draw_variant(pts, nrm, test_idx, variant, cfg, _rng(cfg.seed, name, variant))
            with atomic_path(out / f"{variant}.npz") as tmp, open(tmp, "wb") as fh:
                np.savez(fh, points=v_pts.astype(np.float32), normals=v_nrm.astype(np.float32), test_idx=v_idx)
        info = {"name": name, "split": split, "faces": len(mesh.faces), "loop_subdivisions": subdivided,
                "seconds": round(time.perf_counter() - t0, 2)}
        with atomic_path(out / "done.json") as tmp:
            tmp.write_text(json.dumps(info, indent=1))
        return info["seconds"]

    def load(self, name: str, variant: str = "none", *, with_mesh: bool = False, labels: str = "sample") -> Shape:
        """One benchmark cloud as a :class:`Shape` (generated on first use), with the GT normals
        named by ``labels`` (one of :data:`LABELS`; the benchmark scores ``sample``)."""
        _check_variant_and_labels(variant, labels)
        self.generate(name)
        d = self._shape_dir(name)
        with np.load(d / f"{variant}.npz") as z:
            pts, nrm, idx = z["points"].astype(np.float64), z["normals"].astype(np.float64), z["test_idx"]
        if labels == "nearest_clean" and variant in self.config.noise:
            with np.load(d / "none.npz") as z:
                nrm = nearest_reference_normals(pts, z["points"].astype(np.float64), z["normals"].astype(np.float64))
        mesh = read_mesh(d / "mesh.ply") if with_mesh else None
        return Shape(f"{name}/{variant}", pts, nrm, idx, mesh=mesh,
                     meta={"benchmark": self.config.digest(), "shape": name, "variant": variant, "labels": labels})

    def redraw(self, name: str, variant: str, draw: int, *, labels: str = "sample", stretch: float = 0.0) -> Shape:
        """A fresh realisation of one cloud's ``variant`` (new noise or a new density mask, the same
        clean samples), number ``draw``: deterministic in the config's seed, the name, the variant
        and ``draw``. ``labels`` as in :meth:`load`. With ``stretch`` > 0 the clean samples are first
        stretched along random orthogonal axes (:func:`~adafit.geometry.transform.random_stretch`,
        normals mapped exactly), so each draw is also a new shape. Training uses it to see new noise
        every epoch; the benchmark itself scores only the stored realisation (:meth:`load`)."""
        _check_variant_and_labels(variant, labels)
        if draw < 0:
            raise ValueError(f"benchmark redraw: expected a draw number >= 0, got {draw}")
        clean = self.load(name, "none")
        rng = _rng(self.config.seed, name, variant, f"redraw {draw}")  # never the stored realisation's stream
        c_pts, c_nrm = clean.points, clean.normals
        if stretch > 0:
            c_pts, c_nrm = linear_map(c_pts, c_nrm, random_stretch(rng, stretch))
        pts, nrm, idx = draw_variant(c_pts, c_nrm, clean.test_idx, variant, self.config, rng)
        if labels == "nearest_clean" and variant in self.config.noise:
            nrm = nearest_reference_normals(pts, c_pts, c_nrm)
        return Shape(f"{name}/{variant}", pts, nrm, idx, meta={"benchmark": self.config.digest(), "shape": name,
                     "variant": variant, "labels": labels, "draw": draw, "stretch": stretch})

    def mesh(self, name: str):
        """The normalised (and, where configured, subdivided) GT mesh of a shape."""
        self.generate(name)
        return read_mesh(self._shape_dir(name) / "mesh.ply")


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = make_parser("python -m adafit.data.benchmark", "Generate the mesh benchmark (cached).", examples=[
        "python -m adafit.data.benchmark --split test --report results/benchmark.md"])
    ap.add_argument("--split", choices=(*SPLITS, "all"), default="all")
    ap.add_argument("--report", type=Path, default=None, help="write a Markdown summary (per-shape facts and timing)")
    args = ap.parse_args(argv)
    bench = Benchmark()
    splits = SPLITS if args.split == "all" else (args.split,)
    names = [n for s in splits for n in bench.names(s)]
    t0 = time.perf_counter()
    spent = 0.0
    for n in tqdm(names, desc="benchmark", unit="shape"):
        spent += bench.generate(n)
    print(f"benchmark {bench.config.digest()} at {bench.dir}: {len(names)} shapes, "
          f"generated in {spent:.1f} s (this call {time.perf_counter() - t0:.1f} s)")
    if args.report is not None:
        write_report(bench, names, spent, args.report)
    return 0


def write_report(bench: Benchmark, names: list[str], spent: float, path: Path) -> None:
    """Markdown table of the generated shapes: faces after subdivision, points per variant, seconds."""
    import platform

    rows, generated = [], 0.0
    for n in names:
        info = json.loads((bench._shape_dir(n) / "done.json").read_text())
        generated += float(info["seconds"])
        counts = []
        for v in ("stripes", "gradient"):
            with np.load(bench._shape_dir(n) / f"{v}.npz") as z:
                counts.append(len(z["points"]))
        rows.append(f"| {info['split']} | {n} | {info['faces']} | {info['loop_subdivisions']} | {counts[0]} | {counts[1]} | {info['seconds']} |")
    md = ["# The mesh benchmark", "",
          f"Command: `python -m adafit.data.benchmark --split all --report {path}`  ",
          f"Machine: {platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}  ",
          f"Config digest {bench.config.digest()} (configs/benchmark.yaml); the protocol is documented in adafit/data/benchmark.py.",
          "", f"Generation: **{generated:.1f} s** for {len(names)} meshes (each: 100,000 points, 6 variants), the sum of the "
          f"times recorded when each was generated (the seconds column); this call took {spent:.1f} s, cached clouds reused.", "",
          "Coarse organic and smooth meshes (listed under `subdivide` in the config) are Loop-subdivided until they "
          f"have at least {bench.config.subdivide_min_faces} faces: their face normals jump by several degrees from "
          "face to face, so exact face normals of the raw mesh would make the ground truth itself faceted and charge a "
          "smooth estimate for the facets. The subdivided mesh is the ground-truth surface for every method (normals and "
          "reconstruction alike). CAD meshes are never subdivided: their flat faces and sharp edges are the truth.", "",
          "| split | shape | faces (after Loop) | Loop steps | stripes points | gradient points | seconds |",
          "|---|---|---|---|---|---|---|"] + rows
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    sys.exit(main())
