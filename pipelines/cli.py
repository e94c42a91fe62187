"""What the two jobs' command lines share: the common flags, flags -> config, progress on stderr.

The CLI layer turns flags into a :class:`~pipelines.config.PipelineConfig` and calls the jobs' ``run``; no
``argparse.Namespace`` goes deeper. A library error names a setting (``setting poisson.depth: ...``); when the
value came from a flag, the CLI names the flag too.

Importing this module is cheap: ``--help`` and a bad ``--shape`` (:func:`pipelines.source.check_shape`) are answered
before the jobs import torch, scipy or Open3D.
"""

from __future__ import annotations

import argparse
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
    ap.add_argument("--shape", default="netsuke",
                    help="a file (.pcd .ply .xyz .pts .npy .las .laz .copc.laz .e57, or a mesh), a benchmark mesh or a "
                         "PCPNet name")
    ap.add_argument("--classes", default=None,
                    help="input.classes: LAS/LAZ classes to keep, codes or names (2,6 or ground,building); default: "
                         "every class but low/high noise (7, 18)")
    ap.add_argument("--noise", default=None, help="synthetic noise: low, med, high or a width (fraction of the longest side)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the synthetic noise")
    ap.add_argument("--points", type=int, default=100_000, help="points sampled from a mesh given by path")
    ap.add_argument("--viewpoint", nargs="+", default=None, metavar="X",
                    help="sensor position x y z (input coordinates): normals are turned toward it")
    ap.add_argument("--normals", default=None, help="normals.method: adafit-lite (default), pca, jet, open3d, ... or reference")
    ap.add_argument("--k", default=None, help="normals.k: neighbourhood size or auto")
    ap.add_argument("--config", type=Path, default=None, help="a YAML preset of settings (e.g. configs/pipelines.yaml)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="any setting (pipelines/config.py), e.g. poisson.depth=10 denoise.k=30")
    ap.add_argument("--out", type=Path, default=None, help="output folder")
    ap.add_argument("--no-cache", action="store_true", help="recompute every stage")
    ap.add_argument("--no-report-page", action="store_true", help="write no report.html (the 3D page)")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return ap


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
