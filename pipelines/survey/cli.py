"""The tiled job's command line (``python -m pipelines.tiled``), apart from the jobs' ``run`` functions."""

from __future__ import annotations

import sys
from pathlib import Path

from pipelines.config import TileConfig
from pipelines.survey.cluster import worker_memory_limit
from pipelines.survey.job import run_tiled
from pipelines.survey.report import summary_line


def main(argv: list[str] | None = None) -> int:
    return _main(argv)


def _cli():
    from adafit.cli import cli_main, make_parser

    @cli_main
    def entry(argv=None):
        import pipelines.survey

        ap = make_parser("python -m pipelines.tiled", pipelines.survey.__doc__, script="python -m pipelines.tiled", examples=[
            "python -m pipelines.tiled --shape block.laz --out out/block",
            "python -m pipelines.tiled --shape block.laz --out out/block --workers 4 --set budget=100000",
            "python -m pipelines.tiled --shape block.laz --out out/block --scheduler tcp://127.0.0.1:8786",
        ])
        ap.add_argument("--shape", required=True, nargs="+",
                        help="a .las, .laz or .npy (n, 3) file, a folder of LAS/LAZ files, a quoted glob or several files")
        ap.add_argument("--out", type=Path, required=True, help="output folder")
        ap.add_argument("--workers", type=int, default=None,
                        help="local cluster workers, one thread each (default: one per core of this machine)")
        ap.add_argument("--worker-memory", default="auto",
                        help="each local worker's memory limit, e.g. 4GB (default auto: the machine's shared by the workers)")
        ap.add_argument("--scheduler", default=None, help="address of a running Dask scheduler, e.g. tcp://127.0.0.1:8786")
        ap.add_argument("--store", type=Path, default=None, help="folder of tile stores (default .cache/tiles)")
        ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="tile settings, e.g. budget=100000 normals=pca")
        ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
        ap.add_argument("--no-report-page", action="store_true", help="do not write report.html")
        ap.add_argument("--denoise", action="store_true",
                        help="denoise instead (pipelines.survey.denoise): denoised.las/.laz of every point, no mesh")
        args = ap.parse_args(argv)
        from pipelines.cli import check_out_dir, shape_input

        args.shape, surveys, shape = shape_input(args.shape)
        check_out_dir(args.out, surveys or [shape])  # an unwritable or wrong --out ends here, before any work
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers: expected at least 1, got {args.workers}")
        worker_memory_limit(args.worker_memory)
        raw = TileConfig().to_dict()
        from adafit.settings import apply_assignments

        cfg = TileConfig.from_dict(apply_assignments(raw, [a.removeprefix("tile.") for a in args.set]))
        say = None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
        if args.denoise:
            from pipelines.survey.denoise import run_tiled_denoise as runner
            from pipelines.survey.denoise import summary_line as line
        else:
            runner, line = run_tiled, summary_line
        res = runner(surveys or args.shape, args.out, config=cfg, scheduler=args.scheduler, workers=args.workers,
                     store_root=args.store, progress=say, report_page=not args.no_report_page,
                     worker_memory=args.worker_memory)
        print(line(res))
        return 0

    return entry


def _main(argv):
    return _cli()(argv)
