"""The results index pages (evaluation/index_page.py) and the normals table's worst-points page
(evaluation.normals.worst_points_page): links resolve, text is escaped, and the pages open in headless Chromium
without console errors (skipped without chromium, as the report page's browser tests)."""

from __future__ import annotations

import json
import urllib.parse
from pathlib import Path

import numpy as np
import pytest

from evaluation import index_page as ip
from tests.pipelines.test_report_page import _Links, browse, chromium, console_lines  # noqa: F401 (a fixture)

EVIL = 'scan <b>&"x\'</b>'


def fake_real_scans(tmp_path: Path) -> tuple[list[dict], Path, Path]:
    """Two scans' rows as evaluation.real_scans writes them: one with its run page on disk, one without; and a
    third that failed."""
    runs = tmp_path / "outputs" / "real_scans"
    (runs / "mug").mkdir(parents=True)
    (runs / "mug" / "report.html").write_text("<!DOCTYPE html><html><body>run</body></html>")
    ok = {"exit_status": 0, "input_rows": 307200, "points": 209259,
          "cleaning": {"removed": {"non_finite": 97920, "duplicates": 0, "outliers": 21}},
          "orientation": {"method": "viewpoint", "viewpoint_from": "file"},
          "support": {"invented_area": 0.0, "data_coverage": 0.9991}, "open3d": {"invented_area": 0.46, "data_coverage": 0.9993}}
    rows = [{"scan": "mug.pcd", **ok}, {"scan": EVIL + ".pcd", **ok},
            {"scan": "broken.pcd", "exit_status": 2, "error": "expected <points>"}]
    results = tmp_path / "results"
    results.mkdir()
    (results / "real_scans.md").write_text("# table\n")
    return rows, results, runs


def hrefs(page: Path) -> list[str]:
    links = _Links()
    links.feed(page.read_text())
    assert links.srcs == []  # nothing loaded from elsewhere
    return links.hrefs


def test_index_page_links_only_existing_files_and_escapes_text(tmp_path):
    rows, results, runs = fake_real_scans(tmp_path)
    page = ip.real_scans_index(rows, results / "real_scans.html", runs, source=results / "real_scans.md")
    text = page.read_text()
    found = hrefs(page)
    assert sorted(found) == ["../outputs/real_scans/mug/report.html", "real_scans.md"]
    for h in found:  # relative to the page, every one resolves
        assert not urllib.parse.urlsplit(h).scheme and not h.startswith("/")
        assert (page.parent / urllib.parse.unquote(h)).is_file(), h
    assert "<b>" not in text and "scan &lt;b&gt;&amp;&quot;x&#x27;&lt;/b&gt;.pcd" in text
    assert "expected &lt;points&gt;" in text
    assert text.count(": not here</span>") == 2  # the evil scan's and the failed scan's pages were never written
    assert "1 of 3 run pages are on this machine." in text and "outputs/ is not" in text
    assert "97,920 NaN rows, 21 outliers" in text and '<td class="num">0.00%</td>' in text
    assert "http://" not in text and "https://" not in text


def test_generic_index_page_cells(tmp_path):
    target = tmp_path / "deep" / "a b" / "report.html"
    target.parent.mkdir(parents=True)
    target.write_text("x")
    page = ip.write_index_page(tmp_path / "res" / "t.html", title="<t>", columns=["name", "value", "runs"],
                               rows=[["a&b", 1.5, [ip.Link("one", target), ip.Link("<two>", tmp_path / "nope.html")]],
                                     ["c", "0.03% / 99.75%", ip.Link("three", target)]],
                               intro=["<intro>"], source=tmp_path / "missing.md", outputs_note=False)
    text = page.read_text()
    assert "<title>&lt;t&gt;</title>" in text and "<p>&lt;intro&gt;</p>" in text and "a&amp;b" in text
    assert hrefs(page) == ["../deep/a%20b/report.html"] * 2  # the source .md is not there: not linked
    assert "&lt;two&gt;: not here" in text and "2 of 3 run pages" in text and "outputs/ is not" not in text
    assert '<td class="num">0.03% / 99.75%</td>' in text and '<td class="num">1.5</td>' in text
    empty = ip.write_index_page(tmp_path / "e.html", title="e", columns=["a"], rows=[]).read_text()
    assert "no rows" in empty and "No run pages are linked." in empty


def test_reconstruction_and_lidar_index_pages(tmp_path):
    runs = tmp_path / "outputs" / "reconstruction" / "t"
    (runs / "med" / "ball").mkdir(parents=True)
    (runs / "med" / "ball" / "report.html").write_text("x")
    cell = {"rmse": 0.00256, "orientation_agreement": 0.9996, "seconds": 12.0}
    res = {"reconstruction": {"none": {"pca": {"ball": {**cell, "rmse": 9e-5}}, "gt": {}, "reference": {}},
                              "med": {"pca": {"ball": cell}, "gt": {}, "reference": {"ball": {"rmse": 0.00323}}}}}
    page = ip.reconstruction_index(res, tmp_path / "results" / "t.html", runs, noise_label={"med": "med noise"})
    text = page.read_text()
    assert hrefs(page) == ["../outputs/reconstruction/t/med/ball/report.html"]
    assert "pca: RMSE / diagonal" in text and "reference: RMSE / diagonal" in text and "gt: RMSE" not in text
    assert "0.00009" in text and "0.00323" in text and "med noise" in text and "99.96%" in text
    assert "1 of 2 run pages" in text
    assert "not written" in ip.reconstruction_index(res, tmp_path / "n.html", None).read_text()

    lidar_runs = tmp_path / "outputs" / "lidar"
    (lidar_runs / "a.laz-denoised").mkdir(parents=True)
    (lidar_runs / "a.laz-denoised" / "report.html").write_text("x")
    row = {"file": "a.laz", "exit_status": 0, "input_rows": 10, "points": 9, "crs": "NAD83", "orientation": "up",
           "viewpoint_from": None, "invented_area": 0.0002, "data_coverage": 0.9995, "facing": None, "ground_up": 1.0}
    page = ip.lidar_index([row], tmp_path / "results" / "lidar.html", lidar_runs)
    assert hrefs(page) == ["../outputs/lidar/a.laz-denoised/report.html"]
    assert "reconstruction: not here" in page.read_text()


def test_rebuild_from_a_results_file(tmp_path):
    rows, results, _ = fake_real_scans(tmp_path)
    (results / "real_scans.json").write_text(json.dumps(rows))
    assert ip.main(["real_scans", "--results", str(results), "--outputs", str(tmp_path / "outputs")]) == 0
    assert (results / "real_scans.html").is_file()
    assert "../outputs/real_scans/mug/report.html" in hrefs(results / "real_scans.html")
    assert ip.main(["lidar", "--results", str(results), "--outputs", str(tmp_path / "outputs")]) == 2  # no lidar.json


class _Bench:
    """Two shapes of a stand-in benchmark: planes whose test points have known angle errors."""

    def __init__(self):
        self.errors = {"flat": np.zeros(400), "bent": np.linspace(0, 60, 400)}

    def names(self, split):
        return list(self.errors)

    def load(self, name, variant="none"):
        from adafit.data.shape import Shape

        g = np.stack(np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1, 20)), -1).reshape(-1, 2)
        pts = np.column_stack([g, np.zeros(len(g))])
        return Shape(f"{name}/{variant}", pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), np.arange(0, 800, 2),
                     meta={"shape": name, "variant": variant})


def worst_page(tmp_path, monkeypatch):
    from evaluation import normals as ev

    bench = _Bench()

    def fake_normals(b, s, method, k, **kw):  # normals tilted by the shape's known errors about the x axis
        a = np.radians(bench.errors[s.meta["shape"]])
        return np.column_stack([np.zeros_like(a), np.sin(a), np.cos(a)])

    monkeypatch.setattr(ev, "cached_normals", fake_normals)
    row = ev.worst_points_page("adafit-lite", "test", tmp_path / "outputs" / "test", bench=bench)
    return row, ev


def test_worst_points_page_marks_the_worst_share(tmp_path, monkeypatch):
    row, _ = worst_page(tmp_path, monkeypatch)
    assert row["shape"] == "bent" and row["worst"] == 4 and row["points"] == 400  # the worst shape, its worst 1%
    assert row["p99"] == pytest.approx(np.quantile(np.linspace(0, 60, 400), 0.99))
    text = Path(row["page"]).read_text()
    assert "No mesh in this run." in text and "unoriented angle error (°)" in text
    assert "worst 1% (error &gt;= 59.4°): 4 points; shown: all." in text and "(drawn larger)" in text
    page = ip.adafit_index([row], tmp_path / "results" / "adafit.html", model="adafit-lite")
    assert hrefs(page) == ["../outputs/test/report.html"]


def test_pages_in_a_browser(chromium, tmp_path, monkeypatch):  # noqa: F811 (the fixture)
    from PIL import Image

    from pipelines import report_page as rp

    rows, results, runs = fake_real_scans(tmp_path)
    page = ip.real_scans_index(rows, results / "real_scans.html", runs, source=results / "real_scans.md")
    dom, err = browse(chromium, page, None)
    assert "Real scans" in dom and "<td>mug.pcd</td>" in dom and console_lines(err) == []

    row, _ = worst_page(tmp_path, monkeypatch)
    shot = tmp_path / "worst.png"
    dom, err = browse(chromium, Path(row["page"]), shot)
    assert 'data-state="ready"' in dom and "data-errors=" not in dom and console_lines(err) == []
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    view = img[:, : img.shape[1] - 384]
    marked = (np.abs(view - np.array(rp.INVENTED_RGB)).max(2) < 40).sum()
    assert marked > 4 * 9  # the four worst points, each drawn as a square of several pixels
    drawn = (np.abs(view - np.array(rp.BACKGROUND_RGB)).max(2) > 25).mean()
    assert 0.002 < drawn < 0.5, drawn  # 400 points of a few pixels each, not a blank view
