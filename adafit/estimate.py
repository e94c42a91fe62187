"""Estimate normals of a point-cloud file: ``python -m adafit.estimate cloud.ply --out out.ply``.

The file is cleaned first, as the jobs clean it (non-finite rows, duplicates, near duplicates and outliers out,
never thinned); the output holds the kept points with their unoriented normals and colours.
"""

from __future__ import annotations

import sys
from pathlib import Path

from adafit.cli import cli_main, make_parser, with_flag


@cli_main
def main(argv: list[str] | None = None) -> int:
    from adafit.normals import SMOOTH_CHOICES, NormalsConfig

    defaults = NormalsConfig()
    ap = make_parser("python -m adafit.estimate", __doc__, script="adafit-normals", examples=[
        "python -m adafit.estimate scan.pcd --out scan_normals.ply",
        "python -m adafit.estimate scan.xyz --method pca --k auto",
    ])
    ap.add_argument("input", type=Path, help=".xyz, .ply, .pcd, .pts, .npy or a mesh file (its vertices)")
    ap.add_argument("--method", default=defaults.method,
                    help=f"{defaults.method} (the shipped AdaFit model, default), pca, jet, open3d, cgal-jet, "
                         "or a checkpoint path")
    ap.add_argument("--k", default=defaults.k,
                    help="neighbourhood size or auto (default: the method's own; for AdaFit the points its patch is "
                         "drawn from, at least 512)")
    ap.add_argument("--smooth", choices=SMOOTH_CHOICES, default=defaults.smooth,
                    help=f"filter the normals over 256 neighbours: auto (only on a cloud whose noise fills such a "
                         f"neighbourhood), always or never (default {defaults.smooth})")
    ap.add_argument("--no-clean", action="store_true",
                    help="take the file as it is: non-finite rows or duplicates are then an error")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--batch-size", type=int, default=None, help="patches per batch (default: per method)")
    ap.add_argument("--out", type=Path, default=None, help="output .ply/.pcd/.xyz (default: <input>_normals.ply)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    out = args.out or args.input.with_name(f"{args.input.stem}_normals.ply")
    if out.resolve() == args.input.resolve():
        raise ValueError(f"--out: expected a path other than the input, got {out}")
    if out.is_dir():
        raise ValueError(f"--out: expected a file path, got the folder {out}")

    from tqdm import tqdm

    from adafit.data.io import read_scan, write_cloud
    from adafit.geometry.cleaning import clean_cloud
    from adafit.normals import estimate_normals
    from adafit.settings import build

    try:
        cfg = build(NormalsConfig, {"method": args.method, "k": args.k, "smooth": args.smooth}, "normals")
    except ValueError as exc:
        raise ValueError(with_flag(str(exc), {f"normals.{n}": n for n in ("method", "k", "smooth")})) from None
    scan = read_scan(args.input)
    points, colors = scan.points, scan.colors
    if not args.no_clean:
        cleaned = clean_cloud(points, max_points=0)
        points = cleaned.points
        colors = None if colors is None else colors[cleaned.index]
        removed = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in cleaned.removed.items() if v) or "nothing"
        if not args.quiet:
            print(f"cleaning: {len(scan.points)} rows, removed {removed}; {len(points)} points kept", file=sys.stderr)
    with tqdm(total=len(points), unit="pt", unit_scale=True, disable=args.quiet, desc=cfg.method, file=sys.stderr) as bar:
        normals = estimate_normals(points, cfg.method, k=cfg.k, smooth=cfg.smooth, device=args.device,
                                   batch_size=args.batch_size, progress=bar.update)
    write_cloud(out, points, normals, colors)
    if not args.quiet:
        print(f"wrote {len(points)} points with {cfg.method} normals to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
