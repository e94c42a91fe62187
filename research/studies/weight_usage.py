"""Which neighbours AdaFit's fit actually uses: ``python -m research.studies.weight_usage [--models ...] [--split val]``.

For each model and benchmark variant, over the scored points of the split's shapes: the effective
number of fitted points, (sum w)^2 / sum w^2 of the predicted weights (128 when the weights are equal,
1 when one point carries them all), the share of the total weight on the nearest 16, 32 and 64 of
the 128 fitted points (16 / 32 / 64 of 128 when the weights are equal), and the mean offset length
in units of the patch radius; for a model with ``adaptive_ridge``, the geometric mean of the predicted
ridge penalties of the jet's quadratic and cubic terms (0 is the plain jet, 1 weighs a term's penalty
like its own data, much above 1 drops the term). Then the RMS angle error (degrees, mean over shapes)
as the model runs, and with every patch's Cascaded Scale Aggregation context (the pooled features of the
larger scales) replaced by that of another patch of the same cloud: the difference is how much the fit
relies on the large scales. Writes ``research/reports/weight_usage.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from adafit.cli import cli_main
from adafit.constants import TABLE_COLUMNS
from adafit.data.benchmark import Benchmark
from adafit.data.io import write_lines
from adafit.data.root import PROJECT_ROOT
from adafit.geometry.patches import extract_patches
from adafit.model.checkpoint import load_model
from adafit.model.fit import adafit_forward
from adafit.model.registry import resolve_checkpoint
from evaluation.metrics import angle_errors, rms
from evaluation.normals import machine_line
from evaluation.report import report_header

NEAREST = (16, 32, 64)


def derangement(n: int, rng: np.random.Generator) -> np.ndarray:
    """A random permutation of ``range(n)`` with no fixed point (n >= 2): one random cycle.

    Returns
    -------
    perm : (n,) int
        ``perm[i] != i`` for every i.
    """
    if n < 2:
        raise ValueError(f"a derangement needs n >= 2, got n={n}")
    order = rng.permutation(n)
    perm = np.empty(n, dtype=np.int64)
    perm[order] = np.roll(order, -1)
    return perm


def weight_usage(model: str, split: str, variant: str, bench: Benchmark) -> dict:
    """The figures of one model on one split and variant (means over the scored points)."""
    net, cfg, _ = load_model(resolve_checkpoint(model), device="cpu")
    net.eval()
    k = cfg.model.scales[0]
    eff, near, offs, ridges = [], {n: [] for n in NEAREST}, [], []
    rms_shape, rms_swapped = [], []
    swap = {"perm": None}

    def swap_context(_module, _inputs, output):  # a forward hook: the pooled context of another patch
        return output if swap["perm"] is None else output[swap["perm"]]

    hooks = [m.register_forward_hook(swap_context) for m in net.csa_pool]
    rng = np.random.default_rng(0)
    with torch.inference_mode():
        for shape in bench.names(split):
            s = bench.load(shape, variant)
            tree = cKDTree(s.points)
            err, err_swapped = [], []
            for st in range(0, len(s.test_idx), 256):
                q = s.test_idx[st:st + 256]
                p = extract_patches(s.points, q, k, tree=tree, dtype=torch.float32).points
                swap["perm"] = None
                out = adafit_forward(net, p, check=False, neighbour_normals=False)
                err.append(angle_errors(out.normals.double().numpy(), s.normals[q]))
                if hooks and len(q) > 1:
                    swap["perm"] = torch.from_numpy(derangement(len(q), rng))
                    swapped = adafit_forward(net, p, check=False, neighbour_normals=False)
                    err_swapped.append(angle_errors(swapped.normals.double().numpy(), s.normals[q]))
                w = out.weights.double()
                eff.append((w.sum(1) ** 2 / (w**2).sum(1)).numpy())
                for n in NEAREST:
                    near[n].append((w[:, :n].sum(1) / w.sum(1)).numpy())
                offs.append(out.offsets.double().norm(dim=-1)[:, 1:].mean(1).numpy())
                if out.ridge is not None:
                    ridges.append(out.ridge.double().log().numpy())
            rms_shape.append(rms(np.concatenate(err)))
            if err_swapped:
                rms_swapped.append(rms(np.concatenate(err_swapped)))
    for h in hooks:
        h.remove()
    return {"fitted": int(w.shape[1]), "effective": float(np.concatenate(eff).mean()),
            **{f"nearest_{n}": float(np.concatenate(v).mean()) for n, v in near.items()},
            "offset": float(np.concatenate(offs).mean()), "rms": float(np.mean(rms_shape)),
            "ridge": np.exp(np.concatenate(ridges).mean(0)).tolist() if ridges else None,
            "rms_swapped": float(np.mean(rms_swapped)) if rms_swapped else None}


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.weight_usage", description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["adafit-lite", "runs/adafit-lite-density300-no-csa/last.pt",
                                                     "adafit-lite-v2", "adafit-lite-v1"])
    ap.add_argument("--split", default="val")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies" / "weight_usage.md")
    args = ap.parse_args(argv)
    bench = Benchmark()
    t0 = time.perf_counter()
    md = report_header("Which neighbours the fit uses", "python -m research.studies.weight_usage", argv, __doc__)
    for model in args.models:
        rows = {v: weight_usage(model, args.split, v, bench) for v in TABLE_COLUMNS}
        fitted = next(iter(rows.values()))["fitted"]
        has_ridge = next(iter(rows.values()))["ridge"] is not None
        md += [f"## `{model}` ({args.split} split, {fitted} fitted points)", "",
               "| variant | effective points | weight on nearest 16 | nearest 32 | nearest 64 | mean offset "
               + ("| ridge, quadratic / cubic " if has_ridge else "") + "| RMS° | RMS°, another patch's CSA context |",
               "|---|---|---|---|---|---|---|---|" + ("---|" if has_ridge else "")]
        for v, r in rows.items():
            ridge = f"{' / '.join(f'{x:.3g}' for x in r['ridge'])} | " if has_ridge else ""
            md.append(f"| {v} | {r['effective']:.1f} | {100 * r['nearest_16']:.1f}% | {100 * r['nearest_32']:.1f}% | "
                      f"{100 * r['nearest_64']:.1f}% | {r['offset']:.4f} | {ridge}{r['rms']:.2f} | "
                      + ("no CSA |" if r["rms_swapped"] is None else f"{r['rms_swapped']:.2f} |"))
        md.append("")
        print(f"{model}: " + ", ".join(f"{v} {r['effective']:.1f}" for v, r in rows.items()), file=sys.stderr, flush=True)
    md.insert(3, f"Machine: {machine_line()}; {(time.perf_counter() - t0) / 60:.1f} min.")
    print(f"wrote {write_lines(args.out, md)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
