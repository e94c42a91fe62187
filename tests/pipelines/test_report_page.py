"""The 3D report page (pipelines/report_page.py): colour mapping, decimation, the page's contents, and the page
in a real browser: Chromium headless, WebGL through ANGLE on SwiftShader (``--use-angle=swiftshader``; the older
``--use-gl=swiftshader`` makes the GPU process restart and the page lose its context). The browser tests are
skipped where no ``chromium`` is installed (``scripts/setup_browser.sh`` installs Debian's)."""

from __future__ import annotations

import re
import shutil
import subprocess
import urllib.parse
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from pipelines import report_page as rp

WINDOW = (1200, 800)
PANEL_PX = 380  # the panel's width (report_page.CSS): the view is the window's left part


def sphere_run(tmp_path: Path, subdivisions: int = 4):
    """A unit sphere coloured by height (-1 .. 1) whose cap above z = 0.6 is invented, a cloud on it with
    normals (those with x > 0.8 flipped), two files to link, and the page written with the camera on +x, z up."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    invented = v[f].mean(1)[:, 2] > 0.6
    pts = np.asarray(trimesh.sample.sample_surface(m, 2000, seed=0)[0])
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    flipped = pts[:, 0] > 0.8
    (tmp_path / "mesh.ply").write_text("ply\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "report.json").write_text("{}")
    page = rp.write_report_page(
        tmp_path, title="sphere <test>", mesh_vertices=v, mesh_faces=f, mesh_values=v[:, 2], value_label="height",
        value_unit="m", vmin=-1, vmax=1, invented_mask=invented, points=pts, normals=np.where(flipped[:, None], -nrm, nrm),
        flipped=flipped, figures={"invented area": "20.2%", "nested": {"rmse": 0.00123, "n": 5}},
        stage_seconds={"load": 0.5, "poisson": 1.25}, links=["mesh.ply", "sub/report.json"],
        tiles=[{"name": "west", "bounds": (-1, -1, 0, 1), "figures": {"faces": 10}, "link": "mesh.ply"},
               {"name": "east", "bounds": (0, -1, 1, 1), "figures": {"faces": 12}}],
        camera={"direction": (1, 0, 0), "up": (0, 0, 1)}, visible=["mesh", "invented"])
    return page, v, f, invented


# ---------------------------------------------------------------------------------------------------------------
# colours, decimation, page contents (no browser)


def test_value_colors_map_the_range_onto_viridis():
    c = rp.value_colors([0.0, 10.0, 5.0, -3.0, 99.0, np.nan], 0.0, 10.0)
    assert c.dtype == np.uint8 and c.shape == (6, 3)
    assert tuple(c[0]) == tuple(rp.VIRIDIS[0]) and tuple(c[1]) == tuple(rp.VIRIDIS[-1])
    assert tuple(c[2]) == tuple(rp.VIRIDIS[8])  # the middle of the range: the middle stop
    assert tuple(c[3]) == tuple(c[0]) and tuple(c[4]) == tuple(c[1])  # clipped at both ends
    assert tuple(c[5]) == rp.MISSING_RGB
    quarter = rp.value_colors([2.5], 0.0, 10.0)[0]  # stop 4 exactly
    assert tuple(quarter) == tuple(rp.VIRIDIS[4])
    # the bar is drawn from the same stops, left (vmin) to right (vmax)
    css = rp.colour_bar_css()
    assert css.startswith("linear-gradient(to right, #440154 0.00%") and css.endswith("#fde725 100.00%)")


def test_colour_range_defaults():
    vals = np.linspace(0, 100, 1001)
    assert rp.colour_range(vals) == (0.0, pytest.approx(98.0))
    assert rp.colour_range(vals, vmax=5.0) == (0.0, 5.0)
    lo, hi = rp.colour_range(np.linspace(-1, 1, 101))
    assert lo == pytest.approx(-0.96) and hi == pytest.approx(0.96)
    assert rp.colour_range([]) == (0.0, 1.0)
    assert rp.colour_range([3.0, 3.0], vmin=3.0) == (3.0, 6.0)  # a flat range still has a width


def test_decimation_keeps_the_invented_region_where_it_was():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=5)  # 20,480 faces
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    invented = v[f].mean(1)[:, 2] > 0.5
    dv, df, dvals, dmask, how = rp.decimate(v, f, v[:, 2], invented, 3000)
    assert len(df) <= 3000 and len(df) > 1000 and "vertex clustering" in how
    z = dv[df].mean(1)[:, 2]
    assert dmask[z > 0.6].all() and not dmask[z < 0.4].any()  # one clustering voxel of slack at the edge
    assert np.abs(dvals - dv[:, 2]).max() < 0.1  # the values follow the nearest original vertex
    same = rp.decimate(v, f, None, None, 10**6)
    assert same[4] == "none" and same[1] is f or np.array_equal(same[1], f)


def test_page_is_self_contained_and_states_its_samples(tmp_path):
    page, _, f, invented = sphere_run(tmp_path, subdivisions=3)
    text = page.read_text()
    assert page == tmp_path / "report.html" and not list(tmp_path.glob(".report-*"))
    hosts = {urllib.parse.urlsplit(u).hostname for u in re.findall(r"https?://[^\s\"'<>)]+", text)}
    assert hosts <= {"www.w3.org"}, hosts  # XML namespace names inside three.js, never fetched
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)
    assert f"Mesh: {len(f):,} faces; all shown." in text and f"Invented area: {int(invented.sum()):,}" in text
    assert "Cloud: 2,000 points; shown: all." in text and "flipped against the truth" in text
    assert "sphere &lt;test&gt;" in text and "<test>" not in text
    assert page.stat().st_size < 2e6


def test_page_without_mesh_or_cloud_says_what_is_missing(tmp_path):
    page = rp.write_report_page(tmp_path, title="empty", mesh_vertices=np.zeros((0, 3)), mesh_faces=np.zeros((0, 3)),
                                mesh_values=np.zeros(0), value_label="d", value_unit="m", figures={}, stage_seconds={},
                                links=[])
    text = page.read_text()
    assert "No mesh in this run (the mesh has no faces)." in text and "No cloud in this run." in text
    assert "No per-vertex or per-point figure" in text
    with pytest.raises(ValueError, match="relative"):
        rp.write_report_page(tmp_path, title="x", links=["../elsewhere.ply"])
    with pytest.raises(ValueError, match="one value per vertex"):
        rp.write_report_page(tmp_path, title="x", mesh_vertices=np.zeros((3, 3)), mesh_faces=[[0, 1, 2]],
                             mesh_values=[1.0])


def test_large_runs_are_sampled_within_budget(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50_000, 3))
    page = rp.write_report_page(tmp_path, title="cloud", points=pts, point_values=np.linalg.norm(pts, axis=1),
                                value_label="radius", normals=pts, max_points=5000, max_normals=1000)
    text = page.read_text()
    assert "Cloud: 50,000 points; shown: a uniform sample of 5,000." in text
    assert "Normals: 1,000 glyphs of 50,000 points" in text
    assert page.stat().st_size < 1.0e6 + 5000 * 9 * 1.4


# ---------------------------------------------------------------------------------------------------------------
# in a real browser


@pytest.fixture(scope="module")
def chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("no chromium on this machine (scripts/setup_browser.sh installs Debian's package)")
    return exe


def browse(exe: str, page: Path, shot: Path | None, *extra: str, fragment: str = "") -> tuple[str, str]:
    """Open ``page`` headless with the network blocked; (DOM after load, stderr with the console's messages)."""
    args = [exe, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--disable-gpu-sandbox", f"--window-size={WINDOW[0]},{WINDOW[1]}", "--hide-scrollbars",
            "--force-device-scale-factor=1", "--virtual-time-budget=8000", "--enable-logging=stderr", "--v=0",
            "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9", "--no-first-run",
            "--user-data-dir=" + str(page.parent / ".chromium"), *extra, "--dump-dom"]
    if shot is not None:
        args.append(f"--screenshot={shot}")
    run = subprocess.run([*args, page.as_uri() + fragment], check=False, capture_output=True, text=True, timeout=90)
    shutil.rmtree(page.parent / ".chromium", ignore_errors=True)
    assert "<html" in run.stdout, run.stderr[-2000:]
    return run.stdout, run.stderr


def console_lines(stderr: str) -> list[str]:
    """The page's console messages, less the GL driver's performance notes (SwiftShader's readback for the
    screenshot), which no page can avoid."""
    lines = [ln for ln in stderr.splitlines() if ":CONSOLE" in ln]
    return [ln for ln in lines if not ("GL Driver Message" in ln and "Performance" in ln)]


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.hrefs, self.srcs = [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "a" and "href" in a:
            self.hrefs.append(a["href"])
        if "src" in a:
            self.srcs.append(a["src"])


def test_page_in_a_browser(chromium, tmp_path):
    from PIL import Image

    page, *_ = sphere_run(tmp_path)
    shot = tmp_path / "shot.png"
    dom, err = browse(chromium, page, shot)
    assert 'data-state="ready"' in dom, (re.findall(r'data-state="[^"]*"', dom), err[-3000:])
    assert "data-errors=" not in dom, re.findall(r'data-errors="[^"]*"', dom)
    assert console_lines(err) == []

    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[:2] == (WINDOW[1], WINDOW[0])
    view = img[:, : WINDOW[0] - PANEL_PX - 4]
    mesh = np.abs(view - np.array(rp.BACKGROUND_RGB)).max(2) > 25
    share = mesh.mean()
    assert 0.3 < share < 0.9, share  # the fitted sphere fills a good part of the view, not all of it
    ys, xs = np.nonzero(mesh)
    cy, cx, radius = (ys.min() + ys.max()) / 2, (xs.min() + xs.max()) / 2, (ys.max() - ys.min()) / 2
    assert abs(cx - view.shape[1] / 2) < 0.05 * view.shape[1] and abs(cy - WINDOW[1] / 2) < 0.05 * WINDOW[1]
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    pink = mesh & (r > 90) & (r > g + 60) & (r > b + 30)  # the invented colour, lit or in shade; viridis has none
    iy = np.nonzero(pink)[0]
    assert pink.sum() > 0.05 * mesh.sum()
    assert iy.max() < cy - 0.4 * radius  # only in the cap (z > 0.6, seen from the side: the top)
    top = mesh[: int(cy - 0.85 * radius)]
    assert pink[: int(cy - 0.85 * radius)].sum() > 0.8 * top.sum()
    # the value colours where the heights put them: low (purple-blue) at the bottom, high (green) under the cap
    band = slice(int(cx - 0.2 * radius), int(cx + 0.2 * radius))
    low = view[int(cy + 0.65 * radius): int(cy + 0.75 * radius), band].reshape(-1, 3)
    high = view[int(cy - 0.45 * radius): int(cy - 0.35 * radius), band].reshape(-1, 3)
    assert (low[:, 2] > low[:, 1] + 20).mean() > 0.9 and (low[:, 2] > low[:, 0]).mean() > 0.9
    assert (high[:, 1] > high[:, 2] + 40).mean() > 0.9 and (high[:, 1] > high[:, 0] + 40).mean() > 0.9

    links = _Links()
    links.feed(page.read_text())
    assert sorted(set(links.hrefs)) == ["mesh.ply", "sub/report.json"]
    for h in links.hrefs:
        assert (tmp_path / urllib.parse.unquote(h)).is_file(), h
    assert links.srcs == []  # nothing loaded from elsewhere: the viewer and the data are inside the page


def test_page_without_webgl_shows_the_figures(chromium, tmp_path):
    page, *_ = sphere_run(tmp_path, subdivisions=2)
    dom, err = browse(chromium, page, None, "--disable-webgl", "--disable-3d-apis")
    assert 'data-state="no-webgl"' in dom and "has no WebGL" in dom
    assert 'id="figures"' in dom and "20.2%" in dom
    assert "data-errors=" not in dom and console_lines(err) == []


def test_job_pages_from_duck_typed_results(tmp_path):
    """page_for_reconstruction / page_for_denoise read the jobs' result fields (here stand-ins with those fields)."""
    from types import SimpleNamespace as NS

    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    pts = v * 1.01
    nrm = v.copy()
    nrm[:5] *= -1  # five normals against the truth mesh's outward faces
    src = NS(normals=None, rows=None, mesh=(v, f), viewpoint=None, viewpoint_from=None)
    report = NS(shape="ball", kind="benchmark mesh", input_rows=len(pts), points=len(pts), spacing=0.1, denoised=False,
                orientation={"method": "exterior"}, invented_area=0.2, data_coverage=0.99, support_trimmed_area=0.0,
                distance=None, rmse=None, orientation_agreement=None, mesh={"vertices": len(v), "faces": len(f)},
                config={"poisson": {"depth": 9}, "normals": {"method": "adafit-lite"}}, survey=None,
                stage_seconds={"load": 0.1, "poisson": 0.2})
    to_data = np.where(v[:, 2] > 0.7, 9.0, 0.5)
    result = NS(mesh=NS(vertices=v, faces=f), support=NS(mesh_to_data=to_data), per_vertex=None, points=pts,
                normals=nrm, colors=None, index=np.arange(len(pts)), source=src, report=report)
    (tmp_path / "mesh.ply").write_text("ply\n")
    page = rp.page_for_reconstruction(result, tmp_path, ["mesh.ply", "render.png"])
    text = page.read_text()
    assert 'href="mesh.ply"' in text and "render.png" not in text  # only the files that exist are linked
    assert "No truth for this input" in text and "flipped against the truth: 5 (" in text
    assert f"Invented area: {int((to_data[f].mean(1) > 5).sum()):,} of {len(f):,} faces" in text

    drep = NS(shape="ball", kind="benchmark mesh", input_rows=len(pts), points=len(pts), noise_width=0.01,
              orientation="exterior", cleaning={"spacing": 0.1}, methods=["lu:pca"], distance_mode=None,
              results={"noisy input": {"seconds": 0.0, "thickness": 1.0},
                       "lu:pca": {"moved_mean": 0.5, "moved_p95": 1.0, "seconds": 2.5}})
    dres = NS(points=pts, normals=None, colors=None, index=np.arange(len(pts)), noisy=pts + 0.01, source=src,
              report=drep)
    text = rp.page_for_denoise(dres, tmp_path / "d", ["denoised.ply"]).read_text()
    assert "displacement (spacings)" in text and "noisy input" in text and "lu:pca gives no normals." in text
    assert "2.50 s" in text and "No mesh in this run." in text


def test_pages_for_run_folders_written_before_the_page(tmp_path):
    """page_from_run_folder: a reconstruction's and a denoising's folder (their files, their report.json) get a page
    that says it was made afterwards and what it cannot show; a folder without report.json gets none."""
    import json

    import trimesh

    from adafit.data.io import write_ply

    m = trimesh.creation.icosphere(subdivisions=3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    keep = v[:, 2] < 0.5  # the cloud covers all but the cap: the cap is invented
    pts = v[keep] * 1.001
    run = tmp_path / "run"
    run.mkdir()
    write_ply(run / "mesh.ply", v, faces=f)
    write_ply(run / "points_with_normals.ply", pts, normals=pts, colors=np.full((len(pts), 3), 200, dtype=np.uint8))
    spacing = 0.05
    report = {"shape": "ball", "kind": "point file", "input_rows": len(pts), "points": len(pts), "spacing": spacing,
              "denoised": False, "invented_area": 0.1, "data_coverage": 1.0, "support_trimmed_area": 0.0,
              "distance": None, "rmse": None, "orientation_agreement": None,
              "orientation": {"method": "viewpoint", "viewpoint": [0.0, 0.0, 5.0], "viewpoint_from": "argument"},
              "mesh": {"vertices": len(v), "faces": len(f)}, "config": {"poisson": {"depth": 8}},
              "stage_seconds": {"load": 0.1, "poisson": 0.4}}
    (run / "report.json").write_text(json.dumps(report))
    page = rp.page_from_run_folder(run)
    text = page.read_text()
    assert page == run / "report.html" and "made afterwards from the run folder" in text
    far = (nearest_distance(pts, v) / spacing)[f].mean(1) > 5
    assert far.any() and f"Invented area: {int(far.sum()):,} of {len(f):,} faces" in text
    assert 'href="mesh.ply"' in text and 'href="report.json"' in text and 'href="report.html"' not in text
    assert '"direction":[' in text and "0.40 s" in text

    dn = tmp_path / "denoised"
    dn.mkdir()
    write_ply(dn / "denoised.ply", pts, normals=pts)
    (dn / "report.json").write_text(json.dumps({
        "shape": "ball", "kind": "point file", "input_rows": len(pts), "points": len(pts), "methods": ["lu:pca"],
        "cleaning": {"spacing": spacing}, "results": {"noisy input": {"seconds": 0.0}, "lu:pca": {"moved_mean": 0.3,
                                                                                                   "seconds": 2.5}},
        "outputs": {"lu:pca": str(dn / "denoised.ply")}}))
    text = rp.page_from_run_folder(dn).read_text()
    assert "No mesh in this run." in text and "not stored in the run folder" in text and "2.50 s" in text
    assert f"Cloud: {len(pts):,} points; shown: all." in text and 'href="denoised.ply"' in text
    assert rp.page_from_run_folder(tmp_path / "nothing") is None


def nearest_distance(points, queries):
    from scipy.spatial import cKDTree

    return cKDTree(points).query(queries)[0]


def test_marked_points_have_their_own_colour_and_swatch(tmp_path):
    pts = np.random.default_rng(0).normal(size=(300, 3))
    page = rp.write_report_page(tmp_path, title="marks", points=pts, point_values=pts[:, 0],
                                extra_points={"worst": pts[:3], "all": pts}, extra_colors={"worst": (230, 0, 126)},
                                visible=["points", "extra0"])
    text = page.read_text()
    assert '"color":"#e6007e"' in text and '"color":null' in text and "worst (drawn larger)" in text
    assert 'data-layer="extra0" checked' in text and 'data-layer="extra1">' in text
