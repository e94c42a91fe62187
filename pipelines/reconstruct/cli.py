"""``python -m pipelines.reconstruct``: the command line of :func:`pipelines.reconstruct.run`, apart from it (the tiled
job it hands surveys to imports ``run``, never this)."""

from __future__ import annotations

from pathlib import Path

from adafit.cli import cli_main
from pipelines.cli import (
    COMMON_FLAGS,
    StderrProgress,
    check_out_dir,
    config_from_args,
    flag_errors,
    goes_tiled,
    job_parser,
    shape_input,
    split_tile_args,
    tiled_job_args,
)
from pipelines.reconstruct import run, write_outputs
from pipelines.source import check_shape

#: reconstruct's own flags and the setting each sets (besides :data:`pipelines.cli.COMMON_FLAGS`).
FLAGS = {**COMMON_FLAGS, "denoise": "denoise.mode", "rounds": "denoise.rounds", "orient": "orient.method",
         "depth": "poisson.depth", "samples": "eval.samples"}


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = job_parser("python -m pipelines.reconstruct", __doc__, script="adafit-reconstruct", examples=[
        "python -m pipelines.reconstruct --shape netsuke --noise med      # a benchmark shape, scored against its truth",
        "python -m pipelines.reconstruct --shape scan.pcd --out out/scan  # your scan: mesh.ply, report.md, pictures",
        "python -m pipelines.reconstruct --shape room.ply --viewpoint 0 0 1.5 --set poisson.depth=10",
        "python -m pipelines.reconstruct --shape tile.laz --classes ground,building  # mesh.ply + mesh.prj (the CRS)",
    ])
    ap.add_argument("--denoise", dest="denoise", action="store_const", const="always", default=None,
                    help="denoise.mode=always (default auto: when the noise test finds the cloud noisy)")
    ap.add_argument("--no-denoise", dest="denoise", action="store_const", const="never", help="denoise.mode=never")
    ap.add_argument("--rounds", default=None, help="denoise.rounds")
    ap.add_argument("--orient", default=None, help="orient.method: auto, viewpoint, exterior, mst, up or reference")
    ap.add_argument("--depth", default=None, help="poisson.depth (1-12)")
    ap.add_argument("--samples", default=None, help="eval.samples")
    args = ap.parse_args(argv)
    args.shape, surveys, shape = shape_input(args.shape)
    if surveys is None:
        check_shape(args.shape)  # a bad path or suffix ends here, before the heavy imports
    check_out_dir(args.out, surveys or [shape])
    tile_size, tile_sets = split_tile_args(args)
    cfg = config_from_args(args, FLAGS)
    if surveys is not None:
        if tile_size == "never":
            raise ValueError("--tile never: a folder, glob or list of survey files runs in tiles")
        return _main_tiled(args, shape, tile_size, tile_sets, cfg, source=surveys)
    if goes_tiled(shape, tile_size, cfg, tile_sets):
        return _main_tiled(args, shape, tile_size, tile_sets, cfg)
    with flag_errors(args, FLAGS):
        result = run(args.shape, viewpoint=args.viewpoint, noise=args.noise, seed=args.seed, n_points=args.points,
                     config=cfg, progress=StderrProgress(args.quiet), cache=not args.no_cache)
    out = write_outputs(result, args.out, inputs=(shape,) if shape.is_file() else (), report_page=not args.no_report_page)
    r = result.report
    line = f"{r.shape}: invented area {100 * r.invented_area:.2f}%, data coverage {100 * r.data_coverage:.2f}%"
    if r.distance is not None:
        d, agree = r.distance, r.orientation_agreement
        line += (f"; RMSE {d['rmse']:.5f} (truth->mesh {d['gt_to_rec']['rmse']:.5f}, mesh->truth "
                 f"{d['rec_to_gt']['rmse']:.5f}) of the diagonal, coverage {d['coverage']:.3f}, orientation agreement "
                 f"{'n/a' if agree is None else f'{100 * agree:.2f}%'}")
    print(f"{line}; wrote {out}")
    return 0


def _main_tiled(args, shape: Path, tile, tile_sets: list[str], cfg, source=None) -> int:
    from pipelines.tiled import run_tiled, summary_line

    tcfg, out, say = tiled_job_args(args, shape, tile, tile_sets, cfg, job="reconstruct", one_grid=ONE_GRID_FLAGS)
    print(summary_line(run_tiled(shape if source is None else source, out, config=tcfg, scheduler=args.scheduler, workers=args.workers,
                                 progress=say, report_page=not args.no_report_page,
                                 worker_memory=args.worker_memory)))
    return 0


#: Flags of the one-grid chain that a tiled run does not take (each tile's settings are the tiled job's).
ONE_GRID_FLAGS = ("noise", "viewpoint", "depth", "rounds", "orient", "samples", "denoise", "k", "config")
