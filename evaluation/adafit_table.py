"""AdaFit against the classical baselines on the test and validation splits, in one run:
``python -m evaluation.adafit_table [--models adafit-lite runs/NAME/best.pt ...]``.

The classical rows: PCA and jet at the k chosen on the train split by ``python -m evaluation.baselines``
(read from ``results/baselines.json``), the same with ``k="auto"``, PCA at the best single k of a grid,
and (marked as such) the oracle: PCA at the best k of each column. Writes ``results/adafit.md`` (+ JSON), and for
the first model, per split, a 3D page of the shape it errs most on, its test points coloured by angle error with the
worst 1% marked (``outputs/normals/<name>/<split>/report.html``: :func:`evaluation.normals.worst_points_page`), indexed
by ``results/adafit.html`` (``--no-pages``: none; ``--pages-only``: those alone, from the results file already there).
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
from evaluation.normals import evaluate, machine_line, method_label, split_gate, split_precision, split_smooth, worst_points_page
from evaluation.report import command_line


def _selection(epoch: dict) -> float:
    """The selection figure of one logged epoch (older logs have only the per-variant values)."""
    from adafit.training.trainer import selection_figure

    val = epoch.get("val_rms_deg")
    return selection_figure(val) if val else float("nan")


def model_spec(model: str) -> tuple[str, int | None]:
    """``"adafit-lite@512"`` -> ``("adafit-lite", 512)`` (the support of the model's patch, ``k`` of
    :func:`adafit.normals.estimate_normals`); anything not ending in ``@`` and digits -> ``(model, None)``, the
    model's default."""
    name, at, k = model.rpartition("@")
    return (name, int(k)) if at and k.isdigit() else (model, None)


def model_card(model: str) -> str:
    """One line on how a checkpoint was trained (from its own metadata)."""
    name, k = model_spec(model)
    if k is not None:
        return f"`{model}`: `{name}` with its patch spanning its {k} nearest points on every cloud"
    base, smooth = split_smooth(model)
    if smooth != "never":
        return f"`{model}`: `{base}` with its normals filtered on noisy clouds (`smooth=\"auto\"`, adafit.normals)"
    name, gate = split_gate(base)
    if isinstance(gate, float):
        return (f"`{model}`: `{name}` with its gate on, the network only where PCA's neighbourhood is thick "
                f"(`gate={gate:g}`, adafit.gate)")
    name, precision = split_precision(base)
    if precision != "float32":
        return f"`{model}`: `{name}` with its network's layers in {precision} (`precision=\"{precision}\"`)"
    path = resolve_checkpoint(model)
    ck = read_checkpoint(path)
    m, t = ck["config"]["model"], ck["config"]["train"]
    loss = AdaFitConfig.from_dict(ck["config"], where=str(path)).loss.normal  # older checkpoints: the default
    hist = ck.get("history") or [{}]
    return (f"`{model}` ({path.name}): scales {m['scales']}, offsets {'on' if m['use_offsets'] else 'off'}, "
            f"CSA {'on' if m['use_csa'] else 'off'}{', fine branch on' if m.get('use_fine_branch') else ''}, normal loss {loss}, epoch {ck.get('epoch')} of {t['epochs']}, "
            f"{ck.get('wall_seconds', 0) / 60:.0f} min of training, validation mean of per-variant RMS {_selection(hist[-1]):.2f}° at its last epoch")


def _columns(names: list[str], total: int) -> str:
    """``"2 of 6 columns (none, stripes)"``; no list when empty (``none`` is also a column's name)."""
    return f"{len(names)} of {total} columns" + (f" ({', '.join(names)})" if names else "")


def update_cards(models: list[str], tables: dict, source: str, card_dir: Path | None = None) -> None:
    """Write each shipped model's figures (per split: RMS angle error per column and their mean) into its card
    ``<card_dir>/<name>.json`` (default: the shipped checkpoints' folder); checkpoints given by path have no card
    and are left alone. A split this run did not score keeps the card's figures, and a card whose figures this run
    leaves as they were is not rewritten (its ``source`` keeps naming the table that made them)."""
    from adafit.model.registry import CHECKPOINT_DIR

    for model in models:
        card_path = Path(card_dir or CHECKPOINT_DIR) / f"{model}.json"
        if not card_path.is_file():
            continue
        card = json.loads(card_path.read_text())
        old = {k: v for k, v in card.get("benchmark", {}).items() if k != "source"}
        new = {**old, **{sp: {**{c: round(t.value(model, c), 2) for c in t.columns}, "mean": round(t.average(model), 2)}
                         for sp, t in tables.items()}}
        if new == old:
            continue
        card["benchmark"] = {"source": source, **new}
        with atomic_path(card_path) as tmp:
            tmp.write_text(json.dumps(card, indent=1))


def split_section(split: str, models: list[str], classical: list, oracle_ks: list[int], bench: Benchmark, bar):
    """The table of one split, the oracle row (PCA at its best k per column, read off ``oracle_ks``) and the
    comparison lines; returns Markdown lines, the JSON-able results and the table."""
    methods = [model_spec(m) for m in models] + classical
    table = evaluate(methods, split, bench=bench, on_job=lambda *a: bar.update(1))
    grid = evaluate([("pca", k) for k in oracle_ks], split, bench=bench, on_job=lambda *a: bar.update(1))
    oracle = {c: min(grid.value(lab, c) for lab in grid.cells) for c in table.columns}
    oracle_k = {c: min(grid.cells, key=lambda lab: grid.value(lab, c)) for c in table.columns}
    oracle_avg = sum(oracle.values()) / len(oracle)
    single = min(grid.cells, key=grid.average)
    labels = list(table.cells)
    avg = {lab: table.average(lab) for lab in labels[len(models):]}
    avg[single] = grid.average(single)
    best_label = min(avg, key=avg.get)
    lines = [f"Oracle (PCA at the best k of each column among {oracle_ks}, chosen on this split's own truth, not a "
             "method a user can run): " + ", ".join(f"{c} {oracle[c]:.2f} ({oracle_k[c]})" for c in table.columns) +
             f"; average {oracle_avg:.2f}. Best single k of that grid: {single}, average {grid.average(single):.2f}.", ""]
    for lab in labels[: len(models)]:
        ratio = table.average(lab) / avg[best_label]
        cols = [c for c in table.columns
                if table.value(lab, c) < min(min(table.value(b, c) for b in labels[len(models):]), grid.value(single, c))]
        below_oracle = [c for c in table.columns if table.value(lab, c) < oracle[c]]
        lines.append(f"- **{lab}**: average {table.average(lab):.2f}° = {ratio:.3f} x the best classical average "
                     f"({best_label}, {avg[best_label]:.2f}°), {table.average(lab) / grid.average(single):.3f} x PCA at the best "
                     f"single k; lower than every classical row in {_columns(cols, len(table.columns))}; "
                     f"lower than the oracle in {_columns(below_oracle, len(table.columns))}.")
    n_shapes = len(bench.names(split))
    md = [f"## {split} split ({n_shapes} shapes)", "", table.to_markdown(), "", *lines, ""]
    return md, {"table": table.to_json(), "oracle": oracle, "oracle_k": oracle_k, "best_single_k": single,
                "best_single_k_average": grid.average(single)}, table


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(prog="python -m evaluation.adafit_table", description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["adafit-lite"], help="shipped model names or checkpoint paths")
    ap.add_argument("--splits", nargs="+", default=["test", "val"], choices=["test", "val"])
    ap.add_argument("--classical", nargs="+", default=None,
                    help="only these classical rows, by label (e.g. 'pca (k=auto)' 'pca (k=auto), smoothed'); default: all")
    ap.add_argument("--oracle-ks", nargs="+", type=int, default=[16, 32, 64, 128, 256, 512])
    ap.add_argument("--baselines", type=Path, default=PROJECT_ROOT / "results" / "baselines.json")
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "results")
    ap.add_argument("--name", default="adafit")
    ap.add_argument("--pages", type=Path, default=None,
                    help="where the worst-points pages go (default: outputs/normals/<name> beside --out)")
    ap.add_argument("--no-pages", action="store_true", help="write no worst-points pages nor the index page")
    ap.add_argument("--pages-only", action="store_true",
                    help="only the worst-points pages and their index, from --out/<name>.json (no table is run)")
    args = ap.parse_args(argv)
    pages_dir = args.pages or args.out.resolve().parent / "outputs" / "normals" / args.name
    if args.pages_only:
        src = args.out / f"{args.name}.json"
        if not src.is_file():
            raise ValueError(f"--pages-only: expected {src}, run the table first")
        write_pages(args.models[0], args.splits, json.loads(src.read_text()), pages_dir, args.out, args.name)
        return 0
    t0 = time.perf_counter()
    if not args.baselines.is_file():
        raise ValueError(f"{args.baselines}: expected the baseline result, run `python -m evaluation.baselines` first")
    chosen = json.loads(args.baselines.read_text())["chosen_k"]
    classical = [("pca", chosen["pca"]), ("jet", chosen["jet"]), ("pca", "auto"), ("jet", "auto"), ("pca+smooth", "auto"),
                 ("jet+smooth", "auto")]
    if cgal_available():
        classical += [("cgal-jet", chosen["jet"])]
    if args.classical is not None:
        known = {method_label(m, k) for m, k in classical}
        unknown = sorted(set(args.classical) - known)
        if unknown:
            raise ValueError(f"--classical: expected some of {sorted(known)}, got {unknown}")
        classical = [(m, k) for m, k in classical if method_label(m, k) in args.classical]
    cards = [model_card(m) for m in args.models]
    bench = Benchmark()
    total = sum(len(bench.names(sp)) * 6 * (len(args.models) + len(classical) + len(args.oracle_ks)) for sp in args.splits)
    bar = tqdm(total=total, unit="cloud")
    sections, data, tables = [], {}, {}
    for sp in args.splits:
        md, data[sp], tables[sp] = split_section(sp, args.models, classical, args.oracle_ks, bench, bar)
        sections += md
    bar.close()
    md = ["# AdaFit on the mesh benchmark: test and validation splits", "",
          f"Command: `{command_line('python -m evaluation.adafit_table', argv)}`  ",
          f"Machine: {machine_line()}  ",
          f"All rows from the same run ({(time.perf_counter() - t0) / 60:.1f} min; cached normals reused). Fixed classical "
          f"k chosen on the train split ({', '.join(f'{m} k={k}' for m, k in chosen.items())}, see baselines.md); "
          "`k=auto` from each cloud's measured noise (rule read off the train split, research/reports/auto_k.md). AdaFit rows "
          "take their default support, `k=\"auto\"` (research/reports/adafit_support_train.md, _val.md); `NAME@512` rows "
          "the trained 512-point patch alone. The val split "
          "(meshes/val, other collections) is for model selection and never trained on. RMS unoriented angle error (°), "
          "5,000 test points per shape, averaged over the split's shapes.", "",
          "Models:", ""] + [f"- {c}" for c in cards] + [""] + sections + [
          f"![PGP curves, {args.splits[0]} split]({args.name}_pgp.png)", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / f"{args.name}.md") as tmp:
        tmp.write_text("\n".join(md))
    with atomic_path(args.out / f"{args.name}.json") as tmp:
        tmp.write_text(json.dumps({"machine": machine_line(), "models": cards, **data}, indent=1))
    update_cards(args.models, tables, f"results/{args.name}.md")
    from evaluation.report import plot_pgp

    plot_pgp(tables[args.splits[0]], args.out / f"{args.name}_pgp.png")
    if not args.no_pages:
        write_pages(args.models[0], args.splits, data, pages_dir, args.out, args.name)
    print("\n".join(md))
    return 0


def write_pages(model: str, splits: list[str], data: dict, pages_dir: Path, out: Path, name: str) -> Path:
    """The worst-points page of ``model`` on each split (the shape with its highest no-noise RMS in ``data``, the
    results JSON) and their index ``out/<name>.html``."""
    from evaluation.index_page import adafit_index

    base, k = model_spec(model)
    label = method_label(base, k)
    rows = []
    for sp in splits:
        per_shape = (data.get(sp, {}).get("table", {}).get("methods", {}).get(label, {}).get("per_shape", {}).get("none"))
        rows.append(worst_points_page(base, sp, pages_dir / sp, k=k, per_shape=per_shape or None))
        print(f"{sp}: {rows[-1]['page']}", file=sys.stderr, flush=True)
    return adafit_index(rows, out / f"{name}.html", source=out / f"{name}.md", model=label)


if __name__ == "__main__":
    sys.exit(main())
