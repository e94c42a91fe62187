"""Estimate normals of a point-cloud file: ``python -m adafit.estimate cloud.ply --method adafit-lite --out out.ply``."""

from __future__ import annotations

import sys
from pathlib import Path

from adafit.cli import cli_main, k_argument, make_parser


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    from adafit.data.io import read_cloud, write_cloud
    from adafit.normals import estimate_normals

    ap = make_parser("python -m adafit.estimate", __doc__, script="adafit-normals", examples=[
        "python -m adafit.estimate scan.pcd --out scan_normals.ply",
        "python -m adafit.estimate scan.xyz --method pca --k auto",
    ])
    ap.add_argument("input", type=Path, help=".xyz, .ply, .pcd, .pts, .npy or a mesh file (its vertices)")
    ap.add_argument("--method", default="adafit-lite", help="adafit-lite, adafit, pca, jet, open3d, cgal-jet, ...")
    ap.add_argument("--k", type=k_argument, default=None,
                    help="neighbourhood size of the classical methods, or auto; for AdaFit models how many nearest "
                         "points their patch spans (at least its size; default auto: wider on very noisy clouds)")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--batch-size", type=int, default=None, help="patches per batch (default: per method)")
    ap.add_argument("--smooth", choices=("auto", "always", "never"), default="auto",
                    help="filter the normals over 256 neighbours: auto (default) only on a cloud whose noise "
                         "dominates such a neighbourhood, always, or never")
    ap.add_argument("--out", type=Path, default=None, help="output .ply/.pcd/.xyz (default: <input>_normals.ply)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    out = args.out or args.input.with_name(f"{args.input.stem}_normals.ply")
    if out.resolve() == args.input.resolve():
        raise ValueError(f"--out: expected a path other than the input, got {out}")
    points, _ = read_cloud(args.input)
    with tqdm(total=len(points), unit="pt", unit_scale=True, disable=args.quiet, desc=args.method) as bar:
        normals = estimate_normals(points, args.method, k=args.k, device=args.device,
                                   batch_size=args.batch_size, progress=bar.update,
                                   smooth=None if args.smooth == "never" else args.smooth)
    write_cloud(out, points, normals)
    if not args.quiet:
        print(f"wrote {len(points)} points with {args.method} normals to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
