"""AdaFit against the classical baselines on the test split, in one run:
``python -m evaluation.adafit_table [--models adafit-lite runs/adafit-lite-no-offsets/best.pt ...]``.

The classical rows use the k chosen on the train split by ``python -m evaluation.baselines``
(read from ``results/baselines.json``). Writes ``results/adafit.md`` (+ JSON, PGP PNG) with the
issue's targets checked: the average against 0.75 x the best classical average, and every column.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from adafit.baselines import cgal_available
from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT
from adafit.model.checkpoint import read_checkpoint
from adafit.model.config import AdaFitConfig
from adafit.model.registry import resolve_checkpoint
from evaluation.normals import evaluate, machine_line


def model_card(model: str) -> str:
    """One line on how a checkpoint was trained (from its own metadata)."""
    path = resolve_checkpoint(model)
    ck = read_checkpoint(path)
    m, t = ck["config"]["model"], ck["config"]["train"]
    loss = AdaFitConfig.from_dict(ck["config"], where=str(path)).loss.normal  # older checkpoints: the default
    hist = ck.get("history") or [{}]
    return (f"`{model}` ({path.name}): scales {m['scales']}, offsets {'on' if m['use_offsets'] else 'off'}, "
            f"CSA {'on' if m['use_csa'] else 'off'}{', fine branch on' if m.get('use_fine_branch') else ''}, normal loss {loss}, epoch {ck.get('epoch')} of {t['epochs']}, "
            f"{ck.get('wall_seconds', 0) / 60:.0f} min of training, validation RMS {hist[-1].get('val_rms_deg', {}).get('all', float('nan')):.2f}°")


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m evaluation.adafit_table", description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["adafit-lite"], help="shipped model names or checkpoint paths")
    ap.add_argument("--baselines", type=Path, default=PROJECT_ROOT / "results" / "baselines.json")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "results")
    ap.add_argument("--name", default="adafit")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if not args.baselines.is_file():
        raise ValueError(f"{args.baselines}: expected the baseline result, run `python -m evaluation.baselines` first")
    base = json.loads(args.baselines.read_text())
    chosen = base["chosen_k"]
    classical = [("pca", chosen["pca"]), ("jet", chosen["jet"]), ("open3d", chosen["pca"])]
    if cgal_available():
        classical += [("cgal-pca", chosen["pca"]), ("cgal-jet", chosen["jet"])]
    methods = [(m, None) for m in args.models] + classical
    cards = [model_card(m) for m in args.models]
    bench = Benchmark()
    bar = tqdm(total=len(methods) * len(bench.names("test")) * 6, unit="cloud")
    table = evaluate(methods, "test", bench=bench, on_job=lambda *a: bar.update(1))
    bar.close()
    labels = list(table.cells)
    classical_labels = labels[len(args.models):]
    best_label = min(classical_labels, key=table.average)
    all_k = base["test"]["methods"]  # every classical row of baselines.md, at every k
    lines = []
    for lab in labels[: len(args.models)]:
        beat_all = [c for c in table.columns if table.value(lab, c) < min(r["columns"][c] for r in all_k.values())]
        ratio = table.average(lab) / table.average(best_label)
        cols = [c for c in table.columns if table.value(lab, c) < min(table.value(b, c) for b in classical_labels)]
        lines.append(f"- **{lab}**: average {table.average(lab):.2f}° = {ratio:.3f} x the best classical average "
                     f"({best_label}, {table.average(best_label):.2f}°; target <= 0.75); lower than every classical "
                     f"row in {len(cols)} of {len(table.columns)} columns ({', '.join(cols) or 'none'}); lower than "
                     f"every row of baselines.md, at every k (18/112/450), in {len(beat_all)} columns "
                     f"({', '.join(beat_all) or 'none'}).")
    md = ["# AdaFit on the mesh benchmark (test split)", "",
          f"Command: `python -m evaluation.adafit_table {' '.join(argv if argv is not None else sys.argv[1:])}`  ",
          f"Machine: {machine_line()}  ",
          f"All rows from the same run ({(time.perf_counter() - t0) / 60:.1f} min; cached normals reused). Classical k "
          f"chosen on the train split ({', '.join(f'{m} k={k}' for m, k in chosen.items())}, see baselines.md). "
          "RMS unoriented angle error (°), 5,000 test points per shape, averaged over the 12 test shapes.", "",
          "Models:", ""] + [f"- {c}" for c in cards] + ["", table.to_markdown(), "Targets:", ""] + lines + [
          "", f"![PGP curves]({args.name}_pgp.png)", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / f"{args.name}.md") as tmp:
        tmp.write_text("\n".join(md))
    with atomic_path(args.out / f"{args.name}.json") as tmp:
        tmp.write_text(json.dumps({"machine": machine_line(), "models": cards, "table": table.to_json()}, indent=1))
    from evaluation.report import plot_pgp

    plot_pgp(table, args.out / f"{args.name}_pgp.png")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
