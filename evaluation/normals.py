"""Normal-estimation benchmark: ``python -m evaluation.normals --method jet --k 256 --split test``.

Prints the six-column table (PCPNet convention) and writes Markdown, JSON, PGP curves and
per-point error maps (PNG). Estimated normals are cached per method, k and benchmark cloud.
"""

from __future__ import annotations

import argparse
import logging
import platform
import sys
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main, k_argument
from adafit.constants import LABELS, TABLE_COLUMNS
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT, cache_root
from adafit.data.shape import Shape
from adafit.normals import CLASSICAL, estimate_normals
from evaluation.metrics import angle_errors, rms
from evaluation.report import NormalTable, command_line, plot_error_map

log = logging.getLogger(__name__)


#: A method name ending in this is the method with ``estimate_normals(..., smooth="auto")``: ``pca+smooth``.
SMOOTH_SUFFIX = "+smooth"


def split_smooth(method: str) -> tuple[str, str]:
    """``"pca+smooth"`` -> ``("pca", "auto")``; a name without :data:`SMOOTH_SUFFIX` -> ``(name, "never")``."""
    if method.endswith(SMOOTH_SUFFIX):
        return method[: -len(SMOOTH_SUFFIX)], "auto"
    return method, "never"


#: An AdaFit model's name ending in this (before any :data:`SMOOTH_SUFFIX`) is the model with its gate on, the
#: network only where PCA's neighbourhood is thick: ``estimate_normals(..., gate=GATE_Z)``.
GATED_SUFFIX = "+gated"


def split_gate(method: str) -> tuple[str, float | str | None]:
    """``"adafit-lite+gated"`` -> ``("adafit-lite", GATE_Z)`` (the estimator's default); an AdaFit model without
    :data:`GATED_SUFFIX` -> ``(name, "never")``: the tables score the network at every point unless told; a
    classical method -> ``(name, None)``."""
    from adafit.constants import GATE_Z

    if method.endswith(GATED_SUFFIX):
        return method[: -len(GATED_SUFFIX)], GATE_Z
    return method, (None if method in CLASSICAL else "never")


#: An AdaFit model's name ending in one of these (before any :data:`GATED_SUFFIX`) runs its network in that
#: precision (``estimate_normals(..., precision=...)``); without one, float32 (the default).
PRECISION_SUFFIXES = {"+bfloat16": "bfloat16"}


def split_precision(method: str) -> tuple[str, str]:
    """``"adafit-lite+bfloat16"`` -> ``("adafit-lite", "bfloat16")``; a name without a :data:`PRECISION_SUFFIXES` one
    -> ``(name, "float32")``."""
    for suffix, precision in PRECISION_SUFFIXES.items():
        if method.endswith(suffix):
            return method[: -len(suffix)], precision
    return method, "float32"


def split_method(method: str) -> tuple[str, str, float | str | None, str]:
    """A table's method name -> (estimator name, smooth, gate, precision): ``NAME[+bfloat16][+gated][+smooth]``."""
    base, smooth = split_smooth(method)
    base, gate = split_gate(base)
    name, precision = split_precision(base)
    return name, smooth, (None if name in CLASSICAL else gate), precision


def method_label(method: str, k: int | None) -> str:
    name, smooth, gate, precision = split_method(method)
    label = name if k is None else f"{name} (k={k})"
    return (label + (f", {precision}" if precision != "float32" else "") + (f", gated (z={gate:g})" if isinstance(gate, float) else "")
            + (", smoothed" if smooth != "never" else ""))


def _method_key(method: str, k: int | None) -> str:
    base, smooth = split_smooth(method)
    if smooth != "never":
        from adafit.constants import SMOOTH_K, SMOOTH_MIN_FINE_FIGURE, SMOOTH_NOISE_GATE, SMOOTH_NOISE_K, SMOOTH_SIGMA

        # the settings are named: a changed constant must not reuse normals filtered with the old one
        return (f"{_method_key(base, k)}-smooth{SMOOTH_K}-{SMOOTH_SIGMA:g}-{SMOOTH_NOISE_K}-{SMOOTH_NOISE_GATE:g}"
                f"-{SMOOTH_MIN_FINE_FIGURE:g}")
    from adafit.normals import gate_setting, k_setting, precision_setting

    # the default k is named (it has changed), and so is the rule "auto" resolves by, which may change too
    name, _, gate, precision = split_method(base)
    setting = k_setting(name, k)
    if name in CLASSICAL:
        return f"{name}-{setting}"
    from adafit.model.registry import checkpoint_digest, resolve_checkpoint

    parts = [f"{resolve_checkpoint(name).stem}-{checkpoint_digest(name)[:10]}", setting, gate_setting(name, gate)]
    if precision_setting(name, precision) != "float32":  # float32 keeps the names of the normals cached before
        parts.append(precision_setting(name, precision))
    return "-".join(parts)


def cached_normals(bench: Benchmark, s: Shape, method: str, k: int | None, *, progress=None,
                   everywhere: bool = False) -> np.ndarray:
    """Normals at the test indices of one benchmark cloud ``s`` (from ``bench.load``), or at all its points
    with ``everywhere``, computed once and cached."""
    shape, variant = s.meta["shape"], s.meta["variant"]
    kind = "normals_all" if everywhere else "normals"
    path = cache_root() / kind / bench.config.digest() / _method_key(method, k) / shape / f"{variant}.npy"
    if path.is_file():
        return np.load(path)
    name, smooth, gate, precision = split_method(method)
    n = estimate_normals(s.points, name, k=k, query=None if everywhere else s.test_idx, progress=progress, smooth=smooth,
                         gate=gate, precision=precision)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, n.astype(np.float32))
    return n


def evaluate(
    methods: list[tuple[str, int | None]],
    split: str,
    *,
    variants: tuple = TABLE_COLUMNS,
    shapes: list[str] | None = None,
    bench: Benchmark | None = None,
    on_job=None,
    error_map_dir: Path | None = None,
    labels: str = "sample",
) -> NormalTable:
    """The table of every (method, k) over the split's shapes and ``variants``, scored against the
    GT normals named by ``labels`` (:data:`adafit.constants.LABELS`; the benchmark's own: ``sample``).

    ``on_job(label, shape, variant, seconds)`` is called after each cloud.
    """
    bench = bench or Benchmark()
    shapes = shapes or bench.names(split)
    table = NormalTable(columns=tuple(variants))
    for method, k in methods:
        label = method_label(method, k)
        for shape in shapes:
            for v in variants:
                t0 = time.perf_counter()
                s = bench.load(shape, v, labels=labels)
                n = cached_normals(bench, s, method, k)
                err = angle_errors(n, s.normals[s.test_idx])
                table.add(label, v, shape, rms(err), err)
                if error_map_dir is not None:
                    safe = label.replace(" ", "").replace("(", "_").replace(")", "").replace("=", "")
                    plot_error_map(s.points[s.test_idx], err, error_map_dir / safe / f"{shape}_{v}.png",
                                   title=f"{label}: {shape} / {v}, RMS {rms(err):.1f}°")
                if on_job is not None:
                    on_job(label, shape, v, time.perf_counter() - t0)
    return table


def worst_points_page(method: str, split: str, folder: Path, *, k: int | None = None, variant: str = "none",
                      shape: str | None = None, per_shape: dict | None = None, share: float = 0.01,
                      bench: Benchmark | None = None) -> dict:
    """The 3D page (``folder/report.html``, :func:`pipelines.report_page.write_report_page`) of where ``method``
    errs most on ``split``: the shape with the highest RMS angle error in ``variant`` (``per_shape``: shape -> RMS
    from a table already computed, else from the cached normals; or ``shape`` given), its test points coloured by
    their unoriented angle error (0 to the worst ``share``'s threshold), the worst ``share`` of them marked, the
    estimated normals as glyphs and the rest of the cloud as a grey layer. Returns the row of the index page:
    split, shape, variant, points, rms, median, p99, worst, page."""
    from pipelines.report_page import INVENTED_RGB, write_report_page

    bench = bench or Benchmark()
    label = method_label(method, k)
    if shape is None:
        if per_shape is None:
            per_shape = {}
            for sh in bench.names(split):
                s = bench.load(sh, variant)
                per_shape[sh] = rms(angle_errors(cached_normals(bench, s, method, k), s.normals[s.test_idx]))
        shape = max(per_shape, key=per_shape.get)
    s = bench.load(shape, variant)
    n = cached_normals(bench, s, method, k)
    err = angle_errors(n, s.normals[s.test_idx])
    pts = s.points[s.test_idx]
    p_share = float(np.quantile(err, 1.0 - share))
    worst = err >= p_share
    order = np.argsort(-err)[:10]
    name = f"worst {100 * share:g}% (error >= {p_share:.1f}°)"
    figures = {
        "cloud": {"split": split, "shape": shape, "variant": variant, "points": len(s.points), "test points": len(pts)},
        f"{label}: unoriented angle error (°)": {
            "RMS": round(rms(err), 3), "mean": round(float(err.mean()), 3), "median": round(float(np.median(err)), 3),
            f"{100 * (1 - share):g}% quantile": round(p_share, 3), "largest": round(float(err.max()), 3),
            f"points in the worst {100 * share:g}%": int(worst.sum())},
        "the 10 worst points": {f"{i + 1}. test point {int(s.test_idx[j]):,}": f"{err[j]:.1f}°" for i, j in enumerate(order)},
    }
    if per_shape:
        figures[f"RMS per shape ({variant}, °)"] = {sh: round(float(v), 2) for sh, v in
                                                   sorted(per_shape.items(), key=lambda kv: -kv[1])}
    page = write_report_page(
        folder, title=f"{label}: where it errs most on the {split} split ({shape}, {variant})", points=pts,
        point_values=err, value_label="unoriented angle error", value_unit="°", vmin=0.0, vmax=max(p_share, 1.0),
        normals=n, extra_points={name: pts[worst], "the whole cloud": s.points}, extra_colors={name: INVENTED_RGB},
        figures=figures, visible=["points", "extra0"], notes=[
            f"The benchmark's {len(pts):,} test points of {shape} ({variant}) coloured by the angle between "
            f"{label}'s normal and the true one (unoriented, as the table scores it), the worst {100 * share:g}% "
            "marked in their own colour; the whole cloud is a grey layer, and the glyphs are the estimated normals. "
            "The table scores normals on clouds: there is no mesh here."])
    return {"split": split, "shape": shape, "variant": variant, "points": len(pts), "rms": rms(err),
            "median": float(np.median(err)), "p99": p_share, "worst": int(worst.sum()), "page": str(page)}


def machine_line() -> str:
    import os

    import torch

    from adafit.inference import native_bfloat16

    n = torch.get_num_threads()
    return (f"{platform.node() or 'machine'}: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}, torch {torch.__version__} ({n} thread{'' if n == 1 else 's'}), "
            f"bfloat16 dot products: {'yes' if native_bfloat16() else 'no'}")


def parse_methods(methods: list[str], ks: list[int] | None) -> list[tuple[str, int | None]]:
    out = []
    for m in methods:
        if split_smooth(m)[0] in CLASSICAL:
            from adafit.normals import DEFAULT_K

            out += [(m, k) for k in (ks or [DEFAULT_K[split_smooth(m)[0]]])]
        else:
            out.append((m, None))
    return out


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m evaluation.normals", description=__doc__.splitlines()[0])
    ap.add_argument("--method", nargs="+", default=["pca"], help="pca jet open3d cgal-jet ... or a trained model")
    ap.add_argument("--k", nargs="+", type=k_argument, default=None, help="neighbourhood size(s) of the classical methods, or auto")
    ap.add_argument("--split", choices=("train", "test", "val", "extra_train"), default="test")
    ap.add_argument("--variants", nargs="+", choices=TABLE_COLUMNS, default=list(TABLE_COLUMNS))
    ap.add_argument("--shapes", nargs="+", default=None, help="restrict to these benchmark shapes")
    ap.add_argument("--labels", choices=LABELS, default="sample",
                    help="score against each sample's own normal (the benchmark) or, on noisy clouds, the nearest clean sample's")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "outputs" / "normals")
    ap.add_argument("--name", default=None, help="file stem of the report (default from the methods)")
    ap.add_argument("--error-maps", action="store_true", help="write a per-point error PNG per cloud")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    bench = Benchmark()
    methods = parse_methods(args.method, args.k)
    shapes = args.shapes or bench.names(args.split)
    for s in shapes:
        if bench.split_of(s) != args.split:
            raise ValueError(f"--shapes: {s!r} is in the {bench.split_of(s)} split, not {args.split}")
    total = len(methods) * len(shapes) * len(args.variants)
    bar = tqdm(total=total, unit="cloud", disable=args.quiet)

    def on_job(label, shape, v, dt):
        bar.set_postfix_str(f"{label} {shape}/{v}", refresh=False)
        bar.update(1)

    t0 = time.perf_counter()
    table = evaluate(methods, args.split, variants=tuple(args.variants), shapes=shapes, bench=bench, on_job=on_job,
                     error_map_dir=(args.out / "error_maps") if args.error_maps else None, labels=args.labels)
    bar.close()
    name = args.name or "_".join(m for m, _ in methods) + f"_{args.split}" + ("" if args.labels == "sample" else f"_{args.labels}")
    pre = (f"Command: `{command_line('python -m evaluation.normals', argv)}`  \n"
           f"Machine: {machine_line()}  \nBenchmark: {bench.config.digest()}, split {args.split}, "
           f"{len(shapes)} shapes; RMS unoriented angle error (°) over 5,000 test points per shape, averaged over shapes"
           + ("" if args.labels == "sample" else ", against the nearest clean sample's normal on noisy clouds") + ". "
           f"Wall time {time.perf_counter() - t0:.0f} s (cached normals are reused).\n\n")
    files = table.write(args.out, name, title=f"Normal estimation, {args.split} split", preamble=pre)
    print(table.to_markdown())
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


if __name__ == "__main__":
    sys.exit(main())
