"""What the two jobs' command lines share: the common flags, flags -> config, progress on stderr.

The CLI layer turns flags into a :class:`~pipelines.config.PipelineConfig` and calls the jobs' ``run``; no
``argparse.Namespace`` goes deeper. A library error names a setting (``setting poisson.depth: ...``); when the
value came from a flag, the CLI names the flag too.

Importing this module is cheap: ``--help`` and a bad ``--shape`` (:func:`pipelines.source.check_shape`) are answered
before the jobs import torch, scipy or Open3D.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from adafit.cli import make_parser, with_flag

if TYPE_CHECKING:
    from pipelines.config import PipelineConfig
    from pipelines.stages import ProgressEvent


def job_parser(prog: str, doc: str | None, *, script: str, examples: list[str]) -> argparse.ArgumentParser:
    """A parser with the flags both jobs take."""
    ap = make_parser(prog, doc, script=script, examples=examples)
    ap.add_argument("--shape", nargs="+", default=["netsuke"],
                    help="a file (.pcd .ply .xyz .pts .npy .las .laz .copc.laz .e57, or a mesh), a benchmark mesh or a "
                         "PCPNet name; or a survey as delivered, run in tiles: a folder of LAS/LAZ files, a quoted glob "
                         "('tiles/*.laz') or several files")
    ap.add_argument("--classes", default=None,
                    help="input.classes: LAS/LAZ classes to keep, codes or names (2,6 or ground,building); default: "
                         "every class but low/high noise (7, 18)")
    ap.add_argument("--noise", default=None, help="synthetic noise: low, med, high or a width (fraction of the longest side)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the synthetic noise")
    ap.add_argument("--points", type=int, default=100_000, help="points sampled from a mesh given by path")
    ap.add_argument("--viewpoint", nargs="+", default=None, metavar="X",
                    help="position x y z (input coordinates) of the sensor that recorded the cloud: normals are "
                         "turned toward it")
    ap.add_argument("--normals", default=None, help="normals.method: adafit-lite (default), pca, jet, open3d, ... or reference")
    ap.add_argument("--k", default=None, help="normals.k: neighbourhood size or auto")
    ap.add_argument("--config", type=Path, default=None, help="a YAML preset of settings (e.g. configs/pipelines.yaml)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="any setting (pipelines/config.py), e.g. poisson.depth=10 denoise.k=30")
    ap.add_argument("--out", type=Path, default=None, help="output folder")
    ap.add_argument("--no-cache", action="store_true", help="recompute every stage")
    ap.add_argument("--no-report-page", action="store_true", help="write no report.html (the 3D page)")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ap.add_argument("--tile", default="auto",
                    help="LAS/LAZ surveys: auto (default: in tiles over Dask above clean.max_points points, every point "
                         "kept), a tile size in the file's units (always in tiles), or never (one cloud, thinned)")
    ap.add_argument("--workers", type=int, default=None,
                    help="tiled runs: local Dask workers, one thread each (default: one per core of this machine)")
    ap.add_argument("--worker-memory", default="auto",
                    help="tiled runs: each local worker's memory limit, e.g. 4GB (default auto: the machine's shared)")
    ap.add_argument("--scheduler", default=None, help="tiled runs: address of a running Dask scheduler (tcp://host:port)")
    return ap


def split_tile_args(args: argparse.Namespace) -> tuple[float | str, list[str]]:
    """``--tile`` checked (auto, never or a size > 0) and the ``--set tile.*`` assignments taken out of ``args.set``."""
    value = args.tile
    if value in ("auto", "never"):
        size: float | str = value
    else:
        try:
            size = float(value)
        except ValueError:
            size = float("nan")
        if not (math.isfinite(size) and size > 0):
            raise ValueError(f"--tile: expected auto, never or a tile size > 0 (the file's units), got {value!r}")
    tile_sets = [a for a in args.set if a.startswith("tile.")]
    args.set = [a for a in args.set if not a.startswith("tile.")]
    return size, tile_sets


def shape_input(values) -> tuple[str, list[Path] | None, Path]:
    """``--shape``'s values as (the one value, None, its path) for one file or shape name, or (the first file, the
    survey files, a path naming them: their folder) for a folder, a glob or a list of LAS/LAZ files, which run in
    tiles (:func:`pipelines.survey.read.resolve_inputs`; its errors name the value)."""
    from pipelines.survey.read import resolve_inputs

    values = [values] if isinstance(values, (str, Path)) else list(values)
    surveys = resolve_inputs(values if len(values) > 1 else values[0])
    if surveys is None:
        return str(values[0]), None, Path(values[0])
    parents = {p.resolve().parent for p in surveys}
    label = Path(values[0]) if len(values) == 1 and Path(values[0]).is_dir() else \
        (next(iter(parents)) if len(parents) == 1 else Path("survey"))
    return str(surveys[0]), surveys, label


def goes_tiled(shape: Path, tile, cfg, tile_sets: list[str]) -> bool:
    """Whether a job's command line hands its input to the tiled job: a LAS/LAZ file with ``--tile METRES``, or with
    ``--tile auto`` above ``clean.max_points`` points (its header's count). Tile settings on a one-cloud run, or
    ``--tile METRES`` on another input, are refused."""
    from adafit.data.survey import survey_suffix

    tiled = False
    if tile != "never" and survey_suffix(shape) in (".las", ".laz", ".copc.laz"):
        if tile != "auto":
            tiled = True
        else:
            import laspy

            try:
                with laspy.open(shape) as reader:
                    count = int(reader.header.point_count)
            except (laspy.errors.LaspyException, OSError):
                count = 0  # the one-cloud reader reports what is wrong with the file
            tiled = 0 < cfg.clean.max_points < count
    elif tile not in ("auto", "never"):
        raise ValueError(f"--tile {tile:g}: tiles a LAS/LAZ survey file, got {shape}")
    if tile_sets and not tiled:
        raise ValueError(f"--set {tile_sets[0]}: tile settings apply to a tiled run (a LAS/LAZ above clean.max_points "
                         f"points, or --tile METRES), this one is one cloud")
    return tiled


def tiled_job_args(args: argparse.Namespace, shape: Path, tile, tile_sets: list[str], cfg, *, job: str,
                   one_grid: tuple[str, ...]):
    """(TileConfig, out folder, progress) of a job handing ``shape`` to the tiled job: ``--tile``'s size, the
    classes and ``--normals``, then ``--set tile.*``; one-cloud flags and settings are refused by name."""
    import sys

    from adafit.data.root import PROJECT_ROOT
    from adafit.settings import apply_assignments
    from pipelines.config import TileConfig
    from pipelines.survey.cluster import worker_memory_limit

    for name in one_grid:
        if getattr(args, name, None) not in (None, False):
            raise ValueError(f"--{name}: applies to a one-cloud run; {shape.name} is processed in tiles "
                             f"(--tile never: one cloud, thinned; --set tile.<name>=... sets the tiles' settings)")
    other = [a for a in args.set if a.split("=")[0].strip() not in ("clean.max_points", "input.classes")]
    if other:
        raise ValueError(f"--set {other[0]}: a tiled run takes tile.<name>=... settings (pipelines.tiled.TileConfig), "
                         "and of the one-cloud settings only clean.max_points and input.classes")
    raw = TileConfig().to_dict()
    if tile != "auto":
        raw["size"] = float(tile)
    if cfg.input.classes is not None:
        raw["classes"] = ",".join(str(c) for c in cfg.input.classes)
    if args.normals is not None:
        raw["normals"] = args.normals
    tcfg = TileConfig.from_dict(apply_assignments(raw, [a.removeprefix("tile.") for a in tile_sets]))
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers: expected at least 1, got {args.workers}")
    worker_memory_limit(args.worker_memory)
    out = args.out or PROJECT_ROOT / "outputs" / job / f"{shape.name.split('.')[0]}_tiled"
    say = None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    if say:
        say(f"{shape.name}: above clean.max_points={cfg.clean.max_points:,} points" if tile == "auto" else
            f"{shape.name}: --tile {tile:g}")
        say("every point, in tiles over Dask (pipelines.tiled; --tile never thins to one cloud instead)")
    return tcfg, out, say


#: Common flags and the setting each one sets.
COMMON_FLAGS = {"normals": "normals.method", "k": "normals.k", "classes": "input.classes"}


def config_from_args(args: argparse.Namespace, flags: dict[str, str]) -> PipelineConfig:
    """The preset (``--config``, else the defaults), then ``--set``, then the flags (``flags``: attribute -> setting;
    a flag left unset changes nothing). A bad value is reported with the flag that gave it."""
    from pipelines.config import PipelineConfig

    if args.points < 16:
        raise ValueError(f"--points: expected at least 16 points to sample from a mesh, got {args.points}")
    preset = PipelineConfig() if args.config is None else PipelineConfig.from_yaml(args.config)
    given = {setting: getattr(args, attr) for attr, setting in flags.items() if getattr(args, attr, None) is not None}
    assignments = [*args.set, *(f"{k}={_yaml_value(v)}" for k, v in given.items())]
    try:
        return preset.override(assignments)
    except ValueError as exc:
        raise ValueError(with_flag(str(exc), {s: a for a, s in flags.items() if s in given})) from None


@contextmanager
def flag_errors(args: argparse.Namespace, flags: dict[str, str]) -> Iterator[None]:
    """Name the flag in a job's ``ValueError`` about a setting a flag gave (``--classes (setting input.classes):
    ...``), as :func:`config_from_args` does for bad values."""
    try:
        yield
    except ValueError as exc:
        given = {s: a for a, s in flags.items() if getattr(args, a, None) is not None}
        raise ValueError(with_flag(str(exc), given)) from None


def _yaml_value(v) -> str:
    return str(v).lower() if isinstance(v, bool) else str(v)


def check_out_dir(out: Path | None, inputs: list[Path]) -> None:
    """Refuse, before any work, an ``--out`` that is an existing file, lies in a folder that cannot be written, or
    is one of the inputs."""
    if out is None:
        return
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: expected a folder, got an existing file {out}")
    parent = out if out.is_dir() else next((p for p in out.absolute().parents if p.exists()), Path("/"))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"--out: expected a folder that can be written, {parent} is not writable")
    for inp in inputs:
        if inp.exists() and out.resolve() == inp.resolve():
            raise ValueError(f"--out: expected a folder other than the input, got {out}")


class StderrProgress:
    """The CLIs' ``progress`` callback: a tqdm bar while a counted stage runs, then ``stage: x.x s`` on stderr."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.bar = None

    def __call__(self, ev: ProgressEvent) -> None:
        if self.quiet:
            return
        if ev.seconds is not None:
            if self.bar is not None:
                self.bar.close()
                self.bar = None
            print(f"{ev.stage:>10}: {ev.seconds:.1f} s", file=sys.stderr)
            return
        if ev.total is None:
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=ev.total, desc=f"{ev.stage:>10}", unit="pt", unit_scale=True, leave=False,
                            mininterval=1.0, file=sys.stderr)
        self.bar.n = min(ev.done, ev.total)
        self.bar.update(0)
