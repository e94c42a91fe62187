"""The open-surface check on the clouds the reconstruction chain orients:
``python -m research.studies.open_surface_check [--shapes beetle ...] [--noise med] [--set KEY=VALUE ...]``.

For each shape, the cloud the chain hands to orientation (noisy, then denoised as the config says)
with its normals: the vote consistency the open-surface check thresholds (``orient.min_vote_consistency``,
below it a component is oriented by MST), whether the mesh is watertight, and the share of points the
chain's orientation (``orient.*``: ``exterior`` in the preset) and plain ``mst`` get right against GT. One row per ``--set`` variant (the preset
alone first). Writes ``research/reports/{--name}.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from adafit.cli import cli_main
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.orientation import orient_normals
from evaluation.normals import machine_line
from evaluation.orientation import largest_component_consistency
from evaluation.reconstruction import markdown_table
from evaluation.report import command_line
from pipelines.cache import StageCache
from pipelines.config import PipelineConfig
from pipelines.source import noisy_points, resolve_shape
from pipelines.stages import noise_decision, stage_denoise, stage_normals, stage_orient


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.open_surface_check", description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", nargs="+", default=["beetle", "bunny", "camelhead"], help="benchmark meshes (with GT normals)")
    ap.add_argument("--noise", default="med", choices=["none", "low", "med", "high"])
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", action="append",
                    help="a variant's overrides of the preset (repeat --set for several variants)")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies")
    ap.add_argument("--name", default="open_surface_check")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    preset = PipelineConfig.from_yaml()
    variants = [[]] + [v for v in args.set if v]
    cache = StageCache()
    rows = []
    for shape in args.shapes:
        src = resolve_shape(shape)
        if src.normals is None or src.mesh is None:
            raise ValueError(f"--shapes: expected benchmark meshes with GT normals, got {shape!r}")
        closed = "closed" if trimesh.Trimesh(*src.mesh, process=False).is_watertight else "open"
        for over in variants:
            cfg = preset.override(over)
            points = noisy_points(src.points, None if args.noise == "none" else args.noise, 0)
            normals = stage_normals(cache, points, cfg.normals)
            if noise_decision(points, cfg.denoise).denoise:
                points, normals = stage_denoise(cache, points, normals, cfg.normals, cfg.denoise)
            gt = src.normals  # the denoising moves points but keeps their order
            oriented = {"chain": stage_orient(cache, points, normals, cfg.orient),
                        "mst": orient_normals(points, normals, method="mst", k=cfg.orient.k).normals}
            score = {m: float(np.mean((o * gt).sum(1) > 0)) for m, o in oriented.items()}
            rows.append([shape, closed, " ".join(over) or "preset", f"{largest_component_consistency(points, normals, cfg.orient.k):.4f}",
                         f"{100 * score['chain']:.2f}", f"{100 * score['mst']:.2f}"])
    md = ["# The open-surface check on the chain's clouds", "",
          f"Command: `{command_line('python -m research.studies.open_surface_check', argv)}`  ",
          f"Machine: {machine_line()}  ",
          f"One run, {(time.perf_counter() - t0) / 60:.1f} min. Noise {args.noise} (seed 0), normals and denoising as "
          f"configs/pipelines.yaml with the variant's overrides. A component whose vote consistency is under "
          f"{preset.orient.min_vote_consistency} is oriented by MST (the chain column then equals the MST one).", "",
          "Values: vote consistency of the largest kNN component; % of points oriented as GT.", ""]
    md += markdown_table(["shape", "mesh", "variant", "vote consistency", "chain %", "mst %"], rows)
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / f"{args.name}.md") as tmp:
        tmp.write_text("\n".join(md + [""]))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
