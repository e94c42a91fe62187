"""Estimate normals of a point-cloud file: ``python -m adafit.estimate cloud.ply --out out.ply``.

The file is cleaned first, as the jobs clean it (non-finite rows, duplicates, near duplicates and outliers out,
never thinned); the output holds the kept points with their unoriented normals and colours. A survey file
(LAS/LAZ/COPC/E57) can be written back as LAS/LAZ (``--out scan.laz``, the default for one): every dimension of the
kept rows, the input's point format, scale, offset and VLRs, and the normals as the extra bytes ``NormalX``,
``NormalY``, ``NormalZ`` (PDAL's names).
"""

from __future__ import annotations

import sys
from pathlib import Path

from adafit.cli import cli_main, make_parser, with_flag


def check_input(path: Path) -> str | None:
    """Refuse a missing file or one of an unknown suffix (cheap: before the heavy imports); returns its survey suffix
    (``.las``, ``.laz``, ``.copc.laz``, ``.e57``) or None."""
    from adafit.data.io import CLOUD_SUFFIXES, MESH_SUFFIXES, require_regular_file
    from adafit.data.survey import SURVEY_SUFFIXES, survey_suffix

    require_regular_file(path, "point-cloud file")
    suf = survey_suffix(path)
    known = (*CLOUD_SUFFIXES, *SURVEY_SUFFIXES, *MESH_SUFFIXES)
    if suf is None and path.suffix.lower() not in known:
        raise ValueError(f"{path}: expected a file ending in {' '.join(dict.fromkeys(known))}, got suffix {path.suffix!r}")
    return suf


def default_output(path: Path, survey: str | None) -> Path:
    """``<input>_normals.ply``; for a survey input ``<input>_normals.las`` (a LAS input) or ``.laz`` (the others)."""
    if survey is None:
        return path.with_name(f"{path.stem}_normals.ply")
    return path.with_name(f"{path.name[: -len(survey)]}_normals{'.las' if survey == '.las' else '.laz'}")


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = make_parser("python -m adafit.estimate", __doc__, script="adafit-normals", examples=[
        "python -m adafit.estimate scan.pcd --out scan_normals.ply",
        "python -m adafit.estimate scan.xyz --method pca --k auto",
        "python -m adafit.estimate tile.laz --out tile_normals.laz   # every LAS dimension + NormalX/Y/Z",
    ])
    ap.add_argument("input", type=Path,
                    help=".xyz, .ply, .pcd, .pts, .npy, .las, .laz, .copc.laz, .e57 or a mesh file (its vertices)")
    ap.add_argument("--method", default=None,
                    help="the shipped AdaFit model (default, adafit.normals.NormalsConfig), pca, jet, open3d, cgal-jet, "
                         "or a checkpoint path")
    ap.add_argument("--k", default=None,
                    help="neighbourhood size or auto (default: the method's own; for AdaFit the points its patch is "
                         "drawn from, at least 512)")
    ap.add_argument("--smooth", default=None,
                    help="filter the normals over 256 neighbours: auto (default; only on a cloud whose noise fills such "
                         "a neighbourhood), always or never")
    ap.add_argument("--gate", default=None,
                    help="AdaFit models: z (default 3, as chosen on train): the network only where PCA's neighbourhood "
                         "is thicker than the cloud's typical one by more than z fluctuations, and at every point of a "
                         "noisy cloud; or never: the network at every point")
    ap.add_argument("--precision", default=None,
                    help="AdaFit models: the network's layers in float32 (default), bfloat16 (CPU; faster where the "
                         "CPU has bfloat16 dot products) or auto (bfloat16 where it has them)")
    ap.add_argument("--classes", default=None,
                    help="survey input: ASPRS classes to keep, 2,6 or ground,building (default: every class but the "
                         "noise classes 7 and 18)")
    ap.add_argument("--no-clean", action="store_true",
                    help="take the file as it is: non-finite rows or duplicates are then an error")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--batch-size", type=int, default=None, help="patches per batch (default: per method)")
    ap.add_argument("--out", type=Path, default=None,
                    help="output .ply/.pcd/.xyz, or .las/.laz for a survey input (default: <input>_normals.ply, "
                         "for a survey input <input>_normals.las/.laz)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    survey = check_input(args.input)  # a missing file or a bad suffix ends here, before torch is imported
    out = args.out or default_output(args.input, survey)
    if out.resolve() == args.input.resolve():
        raise ValueError(f"--out: expected a path other than the input, got {out}")
    if out.is_dir():
        raise ValueError(f"--out: expected a file path, got the folder {out}")
    from adafit.data.survey import survey_suffix

    out_survey = survey_suffix(out)
    if out_survey in (".copc.laz", ".e57"):
        raise ValueError(f"--out: expected a .las or .laz survey output (COPC and E57 are not written), got {out}")
    classes = None
    if args.classes is not None:
        if survey is None:
            raise ValueError(f"--classes: keeps ASPRS classes of a survey file; expected a .las, .laz, .copc.laz or "
                             f".e57 input, got {args.input}")
        from adafit.data.survey import parse_classes

        try:
            classes = parse_classes(args.classes)
        except ValueError as exc:
            raise ValueError(f"--classes: {exc}") from None
    if out_survey is not None and survey is None:
        raise ValueError(f"--out: a LAS/LAZ output keeps a survey file's dimensions; expected a .las, .laz, .copc.laz "
                         f"or .e57 input, got {args.input}")

    from tqdm import tqdm

    from adafit.data.io import read_scan, write_cloud
    from adafit.geometry.cleaning import clean_cloud
    from adafit.normals import NormalsConfig, estimate_normals
    from adafit.settings import build

    given = {"method": args.method, "k": args.k, "smooth": args.smooth, "gate": args.gate, "precision": args.precision}
    try:
        cfg = build(NormalsConfig, {n: v for n, v in given.items() if v is not None}, "normals")
    except ValueError as exc:
        raise ValueError(with_flag(str(exc), {f"normals.{n}": n for n in given})) from None
    cloud = None
    if survey is not None:
        from adafit.data.survey import read_survey

        cloud = read_survey(args.input)
        rows, colors = cloud.points, cloud.colors
    else:
        scan = read_scan(args.input)
        rows, colors = scan.points, scan.colors
    import numpy as np

    index = np.arange(len(rows))
    if cloud is not None and "classification" in cloud.dims:
        from adafit.data.survey import class_filter

        try:
            keep, counts = class_filter(cloud.dims["classification"], classes)
        except ValueError as exc:
            raise ValueError(f"--classes: {exc}") from None
        index = np.flatnonzero(keep)
        if not args.quiet:
            print(f"classes: kept {counts['kept']}, dropped {counts['dropped'] or 'none'} (class: points)", file=sys.stderr)
    elif classes is not None:
        raise ValueError(f"--classes: expected a survey file with a classification, {args.input} has none")
    points = rows[index]
    if not args.no_clean:
        cleaned = clean_cloud(points, max_points=0)
        # a survey file's rows exactly as stored
        points = points[cleaned.index] if cloud is not None else cleaned.points
        index = index[cleaned.index]
        removed = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in cleaned.removed.items() if v) or "nothing"
        if not args.quiet:
            print(f"cleaning: {len(rows)} rows, removed {removed}; {len(points)} points kept", file=sys.stderr)
    colors = None if colors is None else colors[index]
    with tqdm(total=len(points), unit="pt", unit_scale=True, disable=args.quiet, desc=cfg.method, file=sys.stderr) as bar:
        normals = estimate_normals(points, cfg.method, k=cfg.k, smooth=cfg.smooth, gate=cfg.gate, device=args.device,
                                   precision=cfg.precision,
                                   batch_size=args.batch_size, progress=bar.update)
    if out_survey is not None:
        from adafit.data.survey import write_las

        write_las(out, cloud, points, index, normals=normals)
    else:
        write_cloud(out, points, normals, colors)
    if not args.quiet:
        print(f"wrote {len(points)} points with {cfg.method} normals to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
