"""One index page per results file: ``results/<name>.html`` beside ``results/<name>.md``, a table of the shapes or
scans with their figures, each row linking to its run's own 3D page (``report.html``, :mod:`pipelines.report_page`).

The page is one self-contained file that opens from disk with no network (no scripts but a few lines that sort the
table on a click of its header). Links are relative to the page; a run page that is not on this machine is shown as
plain text, "not here". ``results/`` is committed and ``outputs/`` (where the run folders are) is not, so the links
resolve on the machine that ran the table; the page says so.

The tables' ``main()`` write their page after their ``.md`` (:func:`real_scans_index`, :func:`lidar_index`,
:func:`reconstruction_index`, :func:`virtual_scans_index`, :func:`adafit_index`); ``python -m evaluation.index_page
real_scans lidar ...`` writes them again from ``results/<name>.json`` and the run folders already there, running
nothing (``--pages`` first writes a ``report.html`` into each run folder that has none, from its files:
:func:`pipelines.report_page.page_from_run_folder`).
"""

from __future__ import annotations

import argparse
import html
import json
import os
import re
import sys
import urllib.parse
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from adafit.data.root import PROJECT_ROOT

RUN_PAGE = "report.html"
OUTPUTS_NOTE = ("results/ is committed and outputs/ is not: the links into outputs/ resolve on the machine that ran "
                "the table, where its run folders are. Elsewhere they show as \"not here\"; rerunning the command "
                "writes them.")


@dataclass(frozen=True)
class Link:
    """A cell's link: ``text`` shown, ``target`` a file (absolute, or relative to the working directory)."""

    text: str
    target: Path


def _href(target: Path, page: Path) -> str:
    rel = os.path.relpath(Path(target).resolve(), Path(page).resolve().parent)
    return urllib.parse.quote(Path(rel).as_posix())


def _cell(value, page: Path, counts: dict) -> str:
    esc = html.escape
    if isinstance(value, Link):
        value = [value]
    if isinstance(value, list | tuple):
        parts = []
        for lk in value:
            if not isinstance(lk, Link):
                parts.append(esc(str(lk)))
                continue
            counts["links"] += 1
            if Path(lk.target).is_file():
                counts["found"] += 1
                parts.append(f'<a href="{_href(lk.target, page)}">{esc(lk.text)}</a>')
            else:
                parts.append(f'<span class="missing" title="{esc(str(lk.target))}">{esc(lk.text)}: not here</span>')
        return " &middot; ".join(parts)
    return esc("" if value is None else str(value))


CSS = """
body{font:14px/1.4 system-ui,-apple-system,"Segoe UI",sans-serif;color:#222;margin:18px 24px;max-width:1400px}
h1{font-size:19px;margin:0 0 8px}p{margin:4px 0}.small{font-size:12.5px;color:#555}
table{border-collapse:collapse;margin-top:12px}th,td{padding:3px 8px;border-bottom:1px solid #e2e2e2;text-align:left;
vertical-align:top}th{background:#f1f1f4;cursor:pointer;user-select:none;position:sticky;top:0}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}.missing{color:#999}
tr:hover td{background:#fafae6}a{color:#1656a8}
"""

SORT_JS = """
document.querySelectorAll('table.index th').forEach(function (th, col) {
  th.addEventListener('click', function () {
    var body = th.closest('table').tBodies[0], rows = Array.prototype.slice.call(body.rows);
    var dir = th.dataset.dir === 'asc' ? -1 : 1;
    th.dataset.dir = dir === 1 ? 'asc' : 'desc';
    function key(r) { var t = r.cells[col] ? r.cells[col].textContent.trim() : '';
      var n = parseFloat(t.replace(/[,%]/g, '')); return isNaN(n) ? t.toLowerCase() : n; }
    rows.sort(function (a, b) { var x = key(a), y = key(b);
      if (typeof x !== typeof y) { x = String(x); y = String(y); } return x < y ? -dir : x > y ? dir : 0; });
    rows.forEach(function (r) { body.appendChild(r); });
  });
});
"""


_NUMBER = re.compile(r"^(n/a|[-+]?[\d,]*\.?\d+(e[-+]?\d+)?%?)( / (n/a|[-+]?[\d,]*\.?\d+(e[-+]?\d+)?%?))?$")


def _numeric(text: str) -> bool:
    """A cell of a number, a percentage or two of them ("0.03% / 99.75%"): right-aligned."""
    return bool(_NUMBER.match(text.strip()))


def write_index_page(page: Path, *, title: str, columns: Sequence[str], rows: Iterable[Sequence], intro: Sequence[str] = (),
                     source: Path | None = None, outputs_note: bool = True) -> Path:
    """Write the index page ``page`` (``results/<name>.html``): ``title``, the ``intro`` lines, a link to the results
    file ``source`` (its ``.md``, when it exists), and one table row per entry of ``rows``: cells are text or
    numbers, a :class:`Link`, or a list of them (several links in one cell). Every text is escaped; a link to a file
    that does not exist is shown as text ("not here"). Returns ``page``."""
    from adafit.data.io import atomic_path

    page = Path(page)
    esc = html.escape
    counts = {"links": 0, "found": 0}
    body = []
    for r in rows:
        cells = []
        for v in r:
            text = _cell(v, page, counts)
            num = not isinstance(v, Link | list | tuple) and _numeric(text)
            cells.append(f'<td class="num">{text}</td>' if num else f"<td>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    head = "".join(f'<th title="sort">{esc(str(c))}</th>' for c in columns)
    lines = [f"<p>{esc(x)}</p>" for x in intro]
    if source is not None and Path(source).is_file():
        lines.append(f'<p>The figures are those of <a href="{_href(source, page)}">{esc(Path(source).name)}</a>; '
                     "click a column's header to sort by it.</p>")
    found = (f"{counts['found']} of {counts['links']} run pages are on this machine." if counts["links"] else
             "No run pages are linked.")
    note = f'<p class="small">{esc(OUTPUTS_NOTE)} {esc(found)}</p>' if outputs_note else f'<p class="small">{esc(found)}</p>'
    text = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{esc(title)}</title>
<style>{CSS}</style>
</head><body>
<h1>{esc(title)}</h1>
{"".join(lines)}
{note}
<table class="index"><thead><tr>{head}</tr></thead>
<tbody>
{chr(10).join(body) or f'<tr><td colspan="{max(len(columns), 1)}">no rows</td></tr>'}
</tbody></table>
<script>{SORT_JS}</script>
</body></html>
"""
    page.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(page) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return page


# ---------------------------------------------------------------------------------------------------------------
# the tables' pages


CLEANING = {"non_finite": "NaN rows", "near_duplicates": "near duplicates"}


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * float(v):.2f}%"


def _num(v, fmt: str = "{:.5f}") -> str:
    return "n/a" if v is None else fmt.format(v)


def real_scans_index(rows: list[dict], page: Path, runs: Path, *, source: Path | None = None) -> Path:
    """``results/real_scans.html`` from the rows of ``results/real_scans.json`` (:mod:`evaluation.real_scans`); each
    scan's run folder is ``runs/<scan's stem>``."""
    body = []
    for r in rows:
        link = Link("3D page", Path(runs) / Path(r["scan"]).stem / RUN_PAGE)
        if r.get("exit_status", 0) != 0:
            body.append([r["scan"], f"exit {r['exit_status']}: {r.get('error', '')}", "", "", "", "", "", "", link])
            continue
        c = (r.get("cleaning") or {}).get("removed", {})
        o = r.get("orientation") or {}
        body.append([r["scan"], f"{r['input_rows']:,}", f"{r['points']:,}",
                     ", ".join(f"{n:,} {CLEANING.get(k, k.replace('_', ' '))}" for k, n in c.items() if n) or "nothing",
                     o.get("method", "") + (f" ({o['viewpoint_from']})" if o.get("viewpoint_from") else ""),
                     _pct(r["support"]["invented_area"]), _pct(r["support"]["data_coverage"]),
                     f"{_pct(r['open3d']['invented_area'])} / {_pct(r['open3d']['data_coverage'])}", link])
    return write_index_page(page, title="Real scans, as they are, with default settings", columns=[
        "scan", "rows", "points", "cleaning removed", "orientation", "invented area", "data coverage",
        "Open3D recipe: invented / coverage", "run"], rows=body, source=source, intro=[
        "Each scan of <data root>/real through pipelines.reconstruct with default settings; its run folder holds the "
        "mesh, the oriented cloud and the 3D page (the mesh coloured by its distance to the data, invented area in "
        "its own colour)."])


def lidar_index(rows: list[dict], page: Path, runs: Path, *, source: Path | None = None) -> Path:
    """``results/lidar.html`` from ``results/lidar.json`` (:mod:`evaluation.lidar`): each file's reconstruction
    (``runs/<file>``) and denoising (``runs/<file>-denoised``) pages."""
    body = []
    for r in rows:
        links = [Link("reconstruction", Path(runs) / r["file"] / RUN_PAGE),
                 Link("denoising", Path(runs) / f"{r['file']}-denoised" / RUN_PAGE)]
        if r.get("exit_status", 0) != 0:
            body.append([r["file"], f"exit {r['exit_status']}: {r.get('error', '')}", "", "", "", "", "", "", links])
            continue
        body.append([r["file"], f"{r['input_rows']:,}", f"{r['points']:,}", r.get("crs") or "none",
                     r["orientation"] + (f" ({r['viewpoint_from']})" if r.get("viewpoint_from") else ""),
                     _pct(r["invented_area"]), _pct(r["data_coverage"]), _pct(r.get("facing")), _pct(r.get("ground_up")),
                     links])
    return write_index_page(page, title="Survey files (LAS/LAZ/E57), as they are, with default settings", columns=[
        "file", "rows", "points", "CRS", "orientation (auto)", "invented area", "data coverage", "facing the scanner",
        "ground up", "runs"], rows=body, source=source, intro=[
        "Each file of <data root>/lidar through pipelines.reconstruct and pipelines.denoise with default settings; "
        "each run folder has its 3D page."])


def reconstruction_index(results: dict, page: Path, runs: Path | None, *, source: Path | None = None,
                         noise_label: dict | None = None) -> Path:
    """``results/<name>.html`` from ``results/<name>.json`` (:mod:`evaluation.reconstruction`): one row per shape
    and noise level, each normal source's RMSE, the first source's orientation agreement and seconds, and its run's
    page (``runs/<noise>/<shape>``; ``runs`` None: no run folders were written)."""
    table = results["reconstruction"]
    noise_label = noise_label or {}
    sources = list(dict.fromkeys(s for by in table.values() for s, cells in by.items() if cells))
    first = sources[0] if sources else None
    shapes = list(dict.fromkeys(sh for by in table.values() for cells in by.values() for sh in cells))
    body = []
    for sh in shapes:
        for noise, by in table.items():
            if not any(sh in by.get(s, {}) for s in sources):
                continue
            cells = [by.get(s, {}).get(sh) for s in sources]
            lead = by.get(first, {}).get(sh) or {}
            body.append([sh, noise_label.get(noise, noise)]
                        + [("error" if "error" in c else _num(c.get("rmse"))) if c else "" for c in cells]
                        + [_pct(lead.get("orientation_agreement")), _num(lead.get("seconds"), "{:.0f}"),
                           Link("3D page", Path(runs) / noise / sh / RUN_PAGE) if runs is not None else "not written"])
    return write_index_page(page, title="Surface reconstruction against the truth", columns=[
        "shape", "noise", *[f"{s}: RMSE / diagonal" for s in sources], f"{first}: orientation agreement",
        f"{first}: s", f"{first} run"], rows=body, source=source, intro=[
        "Symmetric surface-distance RMSE / the truth's diagonal per normal source; each run page shows the "
        f"{first} chain's mesh coloured by its distance to the truth, with the cloud and its normals (flipped ones "
        "marked)."])


def virtual_scans_index(rows: list[dict], page: Path, runs: Path | None, *, chains: Sequence[str],
                        source: Path | None = None) -> Path:
    """``results/virtual_scans.html`` from ``results/virtual_scans.json``'s rows: per shape and setting each chain's
    orientation agreement and RMSE, and the default chain's run page (``runs/<setting>/<shape>``)."""
    body = []
    for r in rows:
        body.append([r["shape"], r["setting"], f"{r['points']:,}"]
                    + [_pct(r[c]["orientation_agreement"]) for c in chains] + [_num(r[c]["rmse"]) for c in chains]
                    + [Link("3D page", Path(runs) / r["setting"] / r["shape"] / RUN_PAGE) if runs is not None
                       else "not written"])
    return write_index_page(page, title="Virtual scans of the test meshes", columns=[
        "shape", "views", "points", *[f"{c}: orientation" for c in chains], *[f"{c}: RMSE" for c in chains],
        "default run"], rows=body, source=source, intro=[
        "Each test mesh scanned from one or three viewpoints; the run page shows the default chain's mesh coloured by "
        "its distance to the scanned points, the invented area in its own colour, and the normals flipped against "
        "the mesh's true ones marked."])


def adafit_index(pages: list[dict], page: Path, *, source: Path | None = None, model: str = "") -> Path:
    """``results/adafit.html``: the worst-points pages of the normals table (:func:`evaluation.normals.worst_points_page`),
    one row per split: its shape and variant, RMS and worst-1% threshold, the page."""
    body = [[p["split"], p["shape"], p["variant"], f"{p['points']:,}", f"{p['rms']:.2f}", f"{p['median']:.2f}",
             f"{p['p99']:.2f}", f"{p['worst']:,}", Link("3D page", Path(p["page"]))] for p in pages]
    return write_index_page(page, title=f"Normals: where {model or 'the model'} errs most", columns=[
        "split", "shape", "variant", "test points", "RMS angle error (°)", "median (°)", "worst 1% from (°)",
        "worst 1% points", "page"], rows=body, source=source, intro=[
        "For each split, the shape on which the model's RMS angle error is highest (in the variant named): its test "
        "points coloured by their unoriented angle error, the worst 1% marked in their own colour, and the rest of the cloud in grey."])


# ---------------------------------------------------------------------------------------------------------------
# the pages again from the results files, running nothing


def rebuild(name: str, results: Path, outputs: Path, *, pages: bool = False) -> Path:
    """The index page of ``results/<name>.json`` from the run folders already under ``outputs``; with ``pages``
    first a ``report.html`` for each run folder that has none (from its files)."""
    src = results / f"{name}.json"
    if not src.is_file():
        raise ValueError(f"{src}: expected a results file (run its table first)")
    data = json.loads(src.read_text())
    md = results / f"{name}.md"
    if name == "real_scans":
        runs = outputs / "real_scans"
        folders = [runs / Path(r["scan"]).stem for r in data]
    elif name == "lidar":
        runs = outputs / "lidar"
        folders = [runs / n for r in data for n in (r["file"], f"{r['file']}-denoised")]
    elif name == "virtual_scans":
        runs = outputs / "virtual_scans"
        folders = [runs / r["setting"] / r["shape"] for r in data["rows"]]
    elif "reconstruction" in data:
        runs = outputs / "reconstruction" / name
        folders = [runs / n / sh for n, by in data["reconstruction"].items() for cells in by.values() for sh in cells]
    else:
        raise ValueError(f"{src}: expected a real_scans, lidar, virtual_scans or reconstruction results file")
    if pages:
        from pipelines.report_page import page_from_run_folder

        for f in dict.fromkeys(folders):
            if f.is_dir() and not (f / RUN_PAGE).is_file():
                print(f"{f}: writing its report.html", file=sys.stderr, flush=True)
                page_from_run_folder(f)
    page = results / f"{name}.html"
    if name == "real_scans":
        return real_scans_index(data, page, runs, source=md)
    if name == "lidar":
        return lidar_index(data, page, runs, source=md)
    if name == "virtual_scans":
        from evaluation.virtual_scans import CHAINS

        return virtual_scans_index(data["rows"], page, runs, chains=CHAINS, source=md)
    from evaluation.reconstruction import NOISE_LABEL

    return reconstruction_index(data, page, runs, source=md, noise_label=NOISE_LABEL)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.index_page", description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="+", help="results files by stem: real_scans, lidar, virtual_scans, reconstruction_default ...")
    ap.add_argument("--results", type=Path, default=PROJECT_ROOT / "results")
    ap.add_argument("--outputs", type=Path, default=PROJECT_ROOT / "outputs")
    ap.add_argument("--pages", action="store_true", help="first write report.html into run folders that have none")
    args = ap.parse_args(argv)
    for name in args.names:
        try:
            print(f"wrote {rebuild(name, args.results, args.outputs, pages=args.pages)}")
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
