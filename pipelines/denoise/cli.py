"""``python -m pipelines.denoise``: the command line of :func:`pipelines.denoise.run`, apart from it (the tiled
job it hands surveys to imports ``run``, never this)."""

from __future__ import annotations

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
from pipelines.denoise import default_methods, run, write_outputs
from pipelines.source import check_shape

#: denoise's own flags and the setting each sets (besides :data:`pipelines.cli.COMMON_FLAGS`).
FLAGS = {**COMMON_FLAGS, "rounds": "denoise.rounds", "iterations": "denoise.iterations"}


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = job_parser("python -m pipelines.denoise", __doc__, script="adafit-denoise", examples=[
        "python -m pipelines.denoise                                   # netsuke with the benchmark's medium noise",
        "python -m pipelines.denoise --shape scan.ply --out out/scan   # your file as it is: denoised.ply, report.md",
        "python -m pipelines.denoise --shape fandisk --noise high --methods lu:adafit-lite lu:pca",
        "python -m pipelines.denoise --shape tile.laz --out out/tile   # denoised.laz: every dimension + NormalX/Y/Z",
    ])
    ap.add_argument("--methods", nargs="+", default=None, help="lu:<normals>, cgal-jet-smooth, cgal-bilateral")
    ap.add_argument("--rounds", default=None, help="denoise.rounds")
    ap.add_argument("--iterations", default=None, help="denoise.iterations")
    args = ap.parse_args(argv)
    args.shape, surveys, shape = shape_input(args.shape)
    is_file = surveys is not None or check_shape(args.shape) is not None  # a bad path or suffix ends here
    check_out_dir(args.out, surveys or [shape])
    tile_size, tile_sets = split_tile_args(args)
    cfg = config_from_args(args, FLAGS)
    if surveys is not None and tile_size == "never":
        raise ValueError("--tile never: a folder, glob or list of survey files runs in tiles")
    if surveys is not None or goes_tiled(shape, tile_size, cfg, tile_sets):
        from pipelines.survey.denoise import run_tiled_denoise, summary_line

        tcfg, out, say = tiled_job_args(args, shape, tile_size, tile_sets, cfg, job="denoise",
                                        one_grid=("noise", "viewpoint", "rounds", "iterations", "methods", "k", "config"))
        print(summary_line(run_tiled_denoise(surveys or shape, out, config=tcfg, scheduler=args.scheduler, workers=args.workers,
                                             progress=say, report_page=not args.no_report_page,
                                             worker_memory=args.worker_memory)))
        return 0
    # a user's file is denoised as it is; the benchmark's shapes get its medium noise unless told otherwise
    noise = args.noise if args.noise is not None else (None if is_file else "med")
    methods = args.methods or (None if is_file else default_methods(cfg.normals.method))
    with flag_errors(args, FLAGS):
        result = run(args.shape, viewpoint=args.viewpoint, noise=noise, seed=args.seed, n_points=args.points,
                     methods=methods, config=cfg, progress=StderrProgress(args.quiet), cache=not args.no_cache)
    out = write_outputs(result, args.out, inputs=(shape,) if shape.is_file() else (), report_page=not args.no_report_page)
    report = result.report
    if not args.quiet:
        if report.distance_mode is not None:
            print(f"{report.shape}: point-to-surface distance ({report.distance_mode}), / diagonal")
            for m, r in report.results.items():
                print(f"  {m:>18}: mean {r['mean']:.5f}  RMSE {r['rmse']:.5f}  Chamfer {r['chamfer']:.5f}  ({r['seconds']} s)")
        for m, r in report.results.items():
            if m == "noisy input":
                continue
            print(f"{report.shape}, {m}: moved, in the input's units ({r['seconds']} s)")
            for label, c in r["classes"].items():
                held = sum(c.get("held", {}).values())
                print(f"  {label:>20}: {c['points']:,} points, median {c['moved_median']:.4g}, p99 {c['moved_p99']:.4g}, "
                      f"max {c['moved_max']:.4g}; {held:,} held")
    print(f"wrote {out}")
    return 0
