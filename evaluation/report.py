"""Tables in the layout of AdaFit's Table 1 (rows: methods; columns: the six benchmark variants
and their average) as Markdown and JSON, PGP curves and per-point error maps as PNG."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adafit.constants import TABLE_COLUMN_TITLES, TABLE_COLUMNS
from adafit.data.io import atomic_path, save_figure
from evaluation.metrics import PGP_THRESHOLDS, pgp_auc, pgp_curve


@dataclass
class NormalTable:
    """RMS angle errors: ``cells[method][column][shape]`` in degrees, plus pooled errors for PGP."""

    columns: tuple = TABLE_COLUMNS
    cells: dict = field(default_factory=dict)
    pooled: dict = field(default_factory=dict)  # method -> column -> (all test errors,) for the PGP curve

    def add(self, method: str, column: str, shape: str, rms_deg: float, errors: np.ndarray) -> None:
        self.cells.setdefault(method, {}).setdefault(column, {})[shape] = float(rms_deg)
        self.pooled.setdefault(method, {}).setdefault(column, []).append(np.asarray(errors, dtype=np.float32))

    def value(self, method: str, column: str) -> float:
        """Average over shapes of the per-shape RMS (a cell of the table)."""
        vals = list(self.cells[method].get(column, {}).values())
        return float(np.mean(vals)) if vals else float("nan")

    def average(self, method: str) -> float:
        return float(np.mean([self.value(method, c) for c in self.columns]))

    def auc(self, method: str, column: str | None = None) -> float:
        cols = self.columns if column is None else (column,)
        errs = np.concatenate([e for c in cols for e in self.pooled[method][c]])
        return pgp_auc(pgp_curve(errs))

    def to_markdown(self, *, title: str = "") -> str:
        head = ["Method"] + [TABLE_COLUMN_TITLES.get(c, c) for c in self.columns] + ["Average", "PGP AUC"]
        lines = ([f"### {title}", ""] if title else []) + ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        best = {c: min(self.value(m, c) for m in self.cells) for c in self.columns}
        best_avg = min(self.average(m) for m in self.cells)
        for m in self.cells:
            row = [m]
            for c in self.columns:
                v = self.value(m, c)
                row.append(f"**{v:.2f}**" if np.isclose(v, best[c]) else f"{v:.2f}")
            a = self.average(m)
            row.append(f"**{a:.2f}**" if np.isclose(a, best_avg) else f"{a:.2f}")
            row.append(f"{self.auc(m):.3f}")
            lines.append("| " + " | ".join(row) + " |")
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict:
        return {
            "columns": list(self.columns),
            "methods": {
                m: {
                    "columns": {c: self.value(m, c) for c in self.columns},
                    "average": self.average(m),
                    "pgp_auc": self.auc(m),
                    "per_shape": self.cells[m],
                }
                for m in self.cells
            },
        }

    def write(self, out_dir: Path, stem: str, *, title: str = "", preamble: str = "") -> list[Path]:
        out_dir.mkdir(parents=True, exist_ok=True)
        md, js, png = out_dir / f"{stem}.md", out_dir / f"{stem}.json", out_dir / f"{stem}_pgp.png"
        with atomic_path(md) as tmp:
            tmp.write_text(preamble + self.to_markdown(title=title))
        with atomic_path(js) as tmp:
            tmp.write_text(json.dumps(self.to_json(), indent=1))
        plot_pgp(self, png)
        return [md, js, png]


def plot_pgp(table: NormalTable, path: Path) -> None:
    """PGP curves (share of test points under each angle threshold), one panel per column."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = table.columns
    fig, axes = plt.subplots(1, len(cols), figsize=(3.2 * len(cols), 3.2), dpi=90, sharey=True)
    for ax, c in zip(np.atleast_1d(axes), cols):
        for m in table.cells:
            errs = np.concatenate(table.pooled[m][c])
            ax.plot(PGP_THRESHOLDS, pgp_curve(errs), label=m)
        ax.set_title(TABLE_COLUMN_TITLES.get(c, c), fontsize=9)
        ax.set_xlabel("angle threshold (°)")
        ax.set_xlim(0, 90)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("share of test points")
    np.atleast_1d(axes)[-1].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def plot_error_map(points: np.ndarray, errors: np.ndarray, path: Path, *, title: str = "", vmax: float = 60.0) -> None:
    """Per-point angle errors on the points, three orthographic views, as a PNG.

    points : (m, 3); errors : (m,) degrees.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(10, 3.6), dpi=90)
    for ax, (i, j, name) in zip(axes, ((0, 1, "xy"), (0, 2, "xz"), (1, 2, "yz"))):
        order = np.argsort(points[:, 3 - i - j])  # paint far points first
        sc = ax.scatter(points[order, i], points[order, j], c=errors[order], s=2, cmap="inferno", vmin=0, vmax=vmax)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
        ax.axis("off")
    fig.colorbar(sc, ax=axes, shrink=0.8, label="angle error (°)")
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def command_line(prog: str, argv: list[str] | None) -> str:
    """The command a report was made with, as a shell would take it back: ``prog`` (e.g. ``python -m
    evaluation.normals``) and its arguments (``argv``; the process's own when None), each quoted where needed."""
    import shlex
    import sys

    return " ".join([prog, shlex.join(argv if argv is not None else sys.argv[1:])]).rstrip()


def report_header(title: str, prog: str, argv: list[str] | None, doc: str) -> list[str]:
    """The first lines of a Markdown report: its title, the exact command (``prog`` and the arguments it was
    run with) and the body of the module docstring ``doc`` up to its ``Writes`` sentence."""
    return [f"# {title}", "", f"Command: `{command_line(prog, argv)}`", "", doc.split("\n\n", 1)[1].split("Writes")[0].strip(), ""]


def write_study(out: Path, lines: list[str], data) -> None:
    """A study's Markdown ``lines`` to ``out`` and its JSON-serialisable ``data`` beside it (``out`` with the suffix
    ``.json``), each written whole or not at all."""
    with atomic_path(out) as tmp:
        tmp.write_text("\n".join(lines))
    with atomic_path(out.with_suffix(".json")) as tmp:
        tmp.write_text(json.dumps(data, indent=1))
