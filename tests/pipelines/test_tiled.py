"""The tiled job over dask.distributed (pipelines/tiled.py): the same mesh whatever the workers, an external
cluster, a worker killed mid-run, a scheduler that does not answer, a failing tile named. 127.0.0.1 only."""

from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.pipelines.test_report_page import chromium  # noqa: F401 (a fixture)

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[2]
SETTINGS = ["budget=5000", "normals=pca"]


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    from adafit.data.synthetic_survey import write_block

    d = tmp_path_factory.mktemp("block")
    write_block(d / "block.laz", 20_000, seed=5)
    return d / "block.laz"


def _cfg():
    from pipelines.tiled import TileConfig

    return TileConfig(budget=5000, normals="pca")


def _read_mesh(path):
    import trimesh

    m = trimesh.load(path, process=False)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces)


def _same_mesh(a, b):
    (va, fa), (vb, fb) = a, b
    assert len(fa) == len(fb) and len(va) == len(vb)
    sa, sb = va[np.lexsort(va.T[::-1])], vb[np.lexsort(vb.T[::-1])]
    assert np.abs(sa - sb).max() <= 1e-9


@pytest.fixture(scope="module")
def local_one(block, tmp_path_factory):
    from pipelines.tiled import run_tiled

    out = tmp_path_factory.mktemp("one") / "run"
    return run_tiled(block, out, config=_cfg(), workers=1, store_root=out.parent / "store")


def test_two_and_eight_workers_give_the_one_worker_mesh(block, local_one, tmp_path):
    """1, 2 and 8 one-thread workers (8 on these 2 cores: the tasks, the cut and output tasks and the tileset's
    parents land on workers in other orders) write the same mesh and the same tiles."""
    from pipelines.tiled import run_tiled

    two = run_tiled(block, tmp_path / "run", config=_cfg(), workers=2, store_root=tmp_path / "store")
    assert local_one.grid.n_tiles >= 4
    _same_mesh(local_one.mesh(), two.mesh())
    eight = run_tiled(block, tmp_path / "run8", config=_cfg(), workers=8, store_root=tmp_path / "store8")
    assert eight.report["tiles_cached"] == 0
    _same_mesh(local_one.mesh(), eight.mesh())
    for t in json.loads((local_one.out / "tiles.json").read_text())["tiles"]:
        if t.get("mesh"):
            _same_mesh(_read_mesh(local_one.out / t["mesh"]), _read_mesh(eight.out / t["mesh"]))
    assert sorted(p.name for p in (eight.out / "3dtiles" / "tiles").iterdir()) == \
        sorted(p.name for p in (local_one.out / "3dtiles" / "tiles").iterdir())
    # what was written: float64 mesh in input coordinates, per-tile files, tiles.json with the CRS
    v, f = _read_mesh(local_one.out / "mesh.ply")
    _same_mesh((v, f), two.mesh())
    assert v[:, 0].min() > 499_990 and v[:, 1].min() > 5_399_990
    tiles = json.loads((local_one.out / "tiles.json").read_text())
    assert len(tiles["tiles"]) == local_one.grid.n_tiles
    assert "UTM zone 32N" in tiles["crs_wkt"]
    for t in tiles["tiles"]:
        assert (local_one.out / t["mesh"]).is_file() and (local_one.out / t["points"]).is_file()
    page = (local_one.out / "report.html").read_text()  # the 3D page, with the tile grid's overview
    assert "Tiled reconstruction" in page and page.count("tile c") >= local_one.grid.n_tiles
    r = local_one.report
    assert r["points_reconstructed"] > 0.99 * r["kept_rows"]  # every point, no thinning
    assert r["data_coverage"] > 0.99 and r["invented_area"] < 0.01
    # seams: the zipper leaves (almost) nothing open on the cuts and doubles no sheet
    s = r["seams"]
    assert s["cut_length"] > 0 and s["cut_line_length"] > 0
    assert s["open_share"] < 0.02 and s["doubled_share"] <= 0.001 and r["doubled_share"] <= 0.001
    assert s["strip_faces"] > 0


def test_a_rerun_reuses_every_tile_and_gives_the_same_mesh(block, local_one):
    """Tile results are kept in the store (keyed by tile settings), so a rerun after a crash recomputes only
    the missing tiles; a join setting (weld_tol) does not invalidate them."""
    from pipelines.tiled import run_tiled

    store = local_one.out.parent / "store"
    again = run_tiled(block, None, config=_cfg(), workers=1, store_root=store)
    assert again.report["tiles_cached"] == again.report["tiles"] - again.report["tiles_skipped"] > 0
    _same_mesh(local_one.mesh(), again.mesh())
    # one tile's result lost: only that one is recomputed, the mesh is the same
    results = sorted(store.glob("*/results/*/t*.npz"))
    results[0].unlink()
    again = run_tiled(block, None, config=_cfg(), workers=1, store_root=store)
    assert again.report["tiles_cached"] == again.report["tiles"] - again.report["tiles_skipped"] - 1
    _same_mesh(local_one.mesh(), again.mesh())
    other = run_tiled(block, None, config=_cfg().updated(weld_tol=2.0), workers=1, store_root=store)
    assert other.report["tiles_cached"] == other.report["tiles"] - other.report["tiles_skipped"]


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port, proc, timeout=30.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError("dask scheduler exited")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError("dask scheduler did not start")


class _Cluster:
    def __init__(self, n_workers, tmp):
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                        "--port", str(self.port), "--dashboard-address", ":0", "--no-show"],
                                       cwd=tmp, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        _wait_port(self.port, self.procs[0])
        self.workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", self.address,
                                          "--nthreads", "1", "--nworkers", "1", "--host", "127.0.0.1",
                                          "--no-dashboard", "--local-directory", str(tmp)],
                                         cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                        for _ in range(n_workers)]
        self.procs += self.workers
        from distributed import Client

        with Client(self.address, timeout="20s") as c:
            c.wait_for_workers(n_workers, timeout=40)

    def close(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def _cli(block, out, *extra, **kw):
    return subprocess.Popen([sys.executable, "-m", "pipelines.tiled", "--shape", str(block), "--out", str(out),
                             "--store", str(out.parent / "store"), "--set", *SETTINGS, *extra],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_external_cluster_gives_the_local_mesh(block, local_one, tmp_path):
    cluster = _Cluster(2, tmp_path)
    try:
        p = _cli(block, tmp_path / "ext", "--scheduler", cluster.address)
        out, err = p.communicate(timeout=120)
    finally:
        cluster.close()
    assert p.returncode == 0, err
    assert "tile 1/" in err and "wrote" in out
    assert "dask: 2 workers, dashboard http://127.0.0.1:" in err  # the scheduler's (--dashboard-address :0)
    _same_mesh(_read_mesh(tmp_path / "ext" / "mesh.ply"), local_one.mesh())


def test_worker_killed_mid_run_still_gives_the_whole_mesh(block, local_one, tmp_path):
    cluster = _Cluster(2, tmp_path)
    try:
        p = _cli(block, tmp_path / "kill", "--scheduler", cluster.address)
        # wait until the partition is done and the tiles run, then kill one worker with SIGKILL
        lines = []
        while True:
            line = p.stderr.readline()
            assert line, "the CLI ended before any tile ran: " + "".join(lines)
            lines.append(line)
            if line.startswith("tile 1/"):
                break
        os.kill(cluster.workers[0].pid, signal.SIGKILL)
        _, err = p.communicate(timeout=120)
    finally:
        cluster.close()
    assert p.returncode == 0, "".join(lines) + err
    _same_mesh(_read_mesh(tmp_path / "kill" / "mesh.ply"), local_one.mesh())


def test_scheduler_that_does_not_answer_is_one_error_line(block, tmp_path):
    t0 = time.time()
    p = _cli(block, tmp_path / "none", "--scheduler", f"tcp://127.0.0.1:{_free_port()}")
    _, err = p.communicate(timeout=60)
    assert time.time() - t0 < 30
    assert p.returncode == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines[-1].startswith("error: --scheduler") and sum(ln.startswith("error:") for ln in lines) == 1
    assert "Traceback" not in err
    assert not (tmp_path / "none").exists()


def test_a_failing_tile_is_raised_once_naming_it(block, tmp_path):
    from pipelines.tiled import TileConfig, run_tiled

    cfg = TileConfig(budget=5000, normals="no-such-method")
    with pytest.raises(RuntimeError, match=r"^tile \d+ \(column \d+, row \d+, core x .* y .*\): ValueError") as exc:
        run_tiled(block, tmp_path / "bad", config=cfg, workers=1, store_root=tmp_path / "store")
    assert "no-such-method" in str(exc.value)
    assert not (tmp_path / "bad").exists()


def test_tiles_with_an_adafit_model_take_its_gate_and_pca_takes_none():
    from adafit.constants import GATE_Z
    from adafit.model.registry import DEFAULT_MODEL
    from pipelines.config import PipelineConfig
    from pipelines.tiled import TileConfig, tile_settings

    def normals(**tile):
        return PipelineConfig().updated(**tile_settings(TileConfig(**tile), 1.0)).normals

    assert (normals(normals="pca").method, normals(normals="pca").gate) == ("pca", None)
    assert (normals(normals="").method, normals(normals="").gate) == (DEFAULT_MODEL, GATE_Z)
    got = normals(normals="adafit-lite", gate="never")
    assert (got.method, got.gate, got.smooth) == ("adafit-lite", "never", "never")
    # every worker in float32 unless told: a tile's normals must not depend on which worker's CPU made them
    assert normals(normals="adafit-lite").precision == "float32"
    assert normals(normals="adafit-lite", precision="bfloat16").precision == "bfloat16"
    assert PipelineConfig().normals.precision == "float32"


def test_tile_settings_are_product_settings(monkeypatch):
    """A tile runs the product's own settings (orient.method up, poisson.threads 1), no patched defaults, and
    poisson.threads reaches the solver."""
    from adafit.geometry.tiling import POISSON_CELL_SPACINGS
    from pipelines import stages
    from pipelines.cache import StageCache
    from pipelines.config import PipelineConfig
    from pipelines.tiled import TileConfig, tile_settings

    s = tile_settings(TileConfig(), 2.0)
    cfg = PipelineConfig().updated(**s)
    assert cfg.orient.method == "up" and cfg.poisson.threads == 1 and cfg.poisson.lattice == POISSON_CELL_SPACINGS * 2.0
    own = PipelineConfig().updated(**tile_settings(TileConfig(depth=9), 2.0)).poisson
    assert (own.depth, own.lattice) == (9, 0.0)
    assert cfg.poisson.support_trim == 1.5 and cfg.normals.method == "pca" and cfg.clean.max_points == 0
    seen = {}
    real = stages.poisson_reconstruct

    def spy(*a, **kw):
        seen.update(kw)
        return real(*a, **kw)

    monkeypatch.setattr(stages, "poisson_reconstruct", spy)
    rng = np.random.default_rng(0)
    p = rng.normal(size=(2000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    for threads, expect in ((1, 1), (0, -1)):
        pc = PipelineConfig().updated(poisson={"depth": 5, "threads": threads, "support_trim": 0.0}).poisson
        stages.stage_poisson(StageCache(enabled=False), p, p.copy(), pc)
        assert seen["threads"] == expect


def test_the_join_in_tasks_measures_what_the_whole_mesh_gives(block, local_one):
    """The join's and the outputs' tasks write each tile's final mesh (its strips included) and measure the seams
    from the faces along the cuts only; on the whole mesh (the single mesh.ply, read back) the area, the open length
    and the doubled share along the cuts are the same, the tiles' PLYs put side by side are that mesh, and each
    tile's faces are where tiles.json says they are in mesh.ply."""
    from adafit.geometry.support import _face_areas
    from adafit.geometry.tiling import tile_of
    from adafit.geometry.weld import boundary_edges, doubled_area, seam_lengths
    from pipelines.survey.output import DOUBLED_SPACINGS, near_cut

    v, f = _read_mesh(local_one.out / "mesh.ply")
    g = local_one.grid
    r = local_one.report
    local = v - np.array([g.origin[0], g.origin[1], 0.0])
    assert r["single_mesh"] and r["mesh"]["faces"] == len(f) and r["mesh"]["vertices"] == len(v)
    assert r["mesh"]["area"] == pytest.approx(float(_face_areas(v, f).sum()), rel=1e-9)
    assert seam_lengths(local, f, g)[1] == pytest.approx(r["seams"]["open_length"], rel=1e-6, abs=1e-9)
    cen = local[f].mean(axis=1)
    band = near_cut(cen, g, r["spacing"])
    share, _ = doubled_area(local, f, DOUBLED_SPACINGS * r["spacing"], samples=100_000, where=band)
    assert share == pytest.approx(r["seams"]["doubled_share"], abs=0.01)
    assert float(_face_areas(v, f[band]).sum()) == pytest.approx(r["seams"]["seam_band_area"], rel=1e-6)
    assert len(np.unique(f, axis=0)) == len(f) and np.bincount(f.ravel(), minlength=len(v)).min() > 0
    # cracks: every boundary edge of the whole mesh with both ends within half a spacing of a cut line
    e = boundary_edges(f)[:, :2]
    a, b = local[e[:, 0]], local[e[:, 1]]
    near = np.zeros(len(e), dtype=bool)
    for axis, n in ((0, g.nx), (1, g.ny)):
        for i in range(1, n):
            c = i * g.size
            near |= (np.abs(a[:, axis] - c) <= 0.5 * r["spacing"]) & (np.abs(b[:, axis] - c) <= 0.5 * r["spacing"])
    cracks = float(np.linalg.norm(b[near] - a[near], axis=1).sum())
    assert r["seams"]["crack_length"] == pytest.approx(cracks, rel=1e-9, abs=1e-9)
    assert r["seams"]["crack_length"] >= r["seams"]["open_length"] - 1e-9  # the edges on the cut planes among them
    tiles = json.loads((local_one.out / "tiles.json").read_text())["tiles"]
    tri = []
    for t in tiles:
        if not t.get("faces_in_mesh_ply"):
            continue
        a, b = t["faces_in_mesh_ply"]
        own = f[a:b - t["strip_faces"]]
        assert (tile_of(v[own].mean(axis=1), g) == t["tile"]).all()  # clipped to the core: centroids inside
        tv, tf = _read_mesh(local_one.out / t["mesh"])
        assert len(tf) == b - a and np.array_equal(np.sort(tv[tf].reshape(-1, 9), axis=0),
                                                   np.sort(v[f[a:b]].reshape(-1, 9), axis=0))
        tri.append(tv[tf])
    assert sum(len(x) for x in tri) == len(f)


def test_reconstruct_hands_a_large_survey_file_to_the_tiled_job(block, tmp_path, capsys):
    """``python -m pipelines.reconstruct`` on a LAZ above clean.max_points reconstructs every point in tiles (not a
    thinned grid), with tile settings from --set tile.*; --tile never keeps the one grid; ``pipelines.denoise``
    denoises every point in tiles; a one-grid flag or a bad --tile value is one error line, exit 2, nothing
    written."""
    base = [sys.executable, "-m", "pipelines.reconstruct", "--shape", str(block), "--quiet", "--no-report-page"]
    p = subprocess.run([*base, "--out", str(tmp_path / "auto"), "--set", "clean.max_points=15000", "tile.budget=5000",
                        "tile.normals=pca"], cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stderr
    r = json.loads((tmp_path / "auto" / "report.json").read_text())
    assert r["tiles"] >= 4 and r["points_reconstructed"] > 0.99 * r["kept_rows"] > 15000
    assert (tmp_path / "auto" / "tiles.json").is_file() and "every point" in p.stdout
    p = subprocess.run([*base, "--out", str(tmp_path / "one"), "--set", "clean.max_points=15000", "--normals", "pca",
                        "--tile", "never"], cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stderr
    one = json.loads((tmp_path / "one" / "report.json").read_text())
    assert one["points"] <= 15000 and not (tmp_path / "one" / "tiles.json").exists()  # thinned, as asked
    p = subprocess.run([sys.executable, "-m", "pipelines.denoise", "--shape", str(block), "--quiet", "--no-report-page",
                        "--out", str(tmp_path / "denoised"), "--set", "clean.max_points=15000", "tile.normals=pca"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stderr
    d = json.loads((tmp_path / "denoised" / "report.json").read_text())
    assert d["points_denoised"] > 0.99 * d["kept_rows"] > 15000 and (tmp_path / "denoised" / "denoised.laz").is_file()
    for extra, says in ((["--tile", "-3"], "--tile: expected auto, never or a tile size > 0"),
                        (["--tile", "100", "--depth", "9"], "--depth: applies to a one-cloud run"),
                        (["--tile", "100", "--set", "poisson.depth=9"], "--set poisson.depth=9: a tiled run takes"),
                        (["--tile", "100", "--worker-memory", "lots"],
                         "--worker-memory: expected auto or a size such as 4GB, got 'lots'")):
        from pipelines.reconstruct.cli import main as reconstruct_main

        code = reconstruct_main([*base[3:], "--out", str(tmp_path / "bad"), *extra])  # in this process: no start-up
        err = capsys.readouterr().err
        assert code == 2 and says in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "bad").exists()


def test_tile_normals_are_the_untiled_normals(block, local_one):
    """Every core point's normal, computed on its tile with the halo, is the normal the same chain gives on the whole
    cloud at once (the halo holds every neighbourhood the stages use): equal to float32 storage, cuts included."""
    from adafit.data.io import read_cloud
    from adafit.data.survey import read_las
    from pipelines.reconstruct import run
    from pipelines.tiled import tile_settings

    cfg = _cfg()
    whole = run(read_las(block).points, cache=False, **tile_settings(cfg, local_one.report["spacing"]))
    where = {tuple(p): i for i, p in enumerate(whole.points.tolist())}
    pts, nrm = zip(*(read_cloud(f) for f in sorted((local_one.out / "tiles").glob("*_points.ply"))))
    pts, nrm = np.vstack(pts), np.vstack(nrm)
    idx = np.array([where.get(tuple(p), -1) for p in pts.tolist()])
    assert (idx >= 0).mean() > 0.999  # the same points survive cleaning
    got, want = nrm[idx >= 0], whole.normals[idx[idx >= 0]]
    assert np.abs(got - want).max() < 1e-6


def test_a_full_disk_while_writing_the_mesh_leaves_nothing_half_written(block, local_one, tmp_path, monkeypatch, capsys):
    """The disk fills while mesh.ply is streamed: one ``failed:`` line, exit 1, no run folder and no staging left;
    a finished run folder written before is left as it was. An --out that cannot be written is refused first."""
    import errno

    from adafit.data import io
    from pipelines import tiled

    def full(self, faces):
        raise OSError(errno.ENOSPC, "No space left on device")

    done = tmp_path / "done"
    import shutil

    shutil.copytree(local_one.out, done)
    before = {p.name: p.stat().st_mtime_ns for p in done.iterdir()}
    monkeypatch.setattr(io.PlyMeshWriter, "add_faces", full)
    args = ["--shape", str(block), "--store", str(local_one.out.parent / "store"), "--set", *SETTINGS, "--quiet"]
    assert tiled.main([*args, "--out", str(tmp_path / "new")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("failed:") and "No space left" in err[0]
    assert not (tmp_path / "new").exists()
    assert tiled.main([*args, "--out", str(done)]) == 1
    assert {p.name: p.stat().st_mtime_ns for p in done.iterdir()} == before  # the finished run untouched
    assert [p.name for p in tmp_path.iterdir() if "staging" in p.name] == []
    afile = tmp_path / "afile"
    afile.write_text("")
    assert tiled.main([*args, "--out", str(afile / "run")]) == 2  # --out under a file: refused before any work
    assert "--out: expected a folder that can be written" in capsys.readouterr().err


def test_tiled_denoising_moves_every_point_as_untiled_and_writes_the_las(tmp_path):
    """Denoised in tiles (halo from the update's reach, noise levels from every tile's histograms): every kept
    point's position equals the untiled chain's (pipelines.denoise.run on the whole cloud, same settings, classes,
    vertical moves) to 1e-9 m, its normal to float32; vegetation is held in both; the LAS written
    (streamed through the input) holds every kept row once, with the input's dimensions as stored, the new
    coordinates and NormalX/Y/Z; a rerun reuses every tile."""
    import laspy

    from adafit.data.survey import read_las
    from adafit.data.synthetic_survey import write_block
    from pipelines.denoise import run
    from pipelines.survey.denoise import denoise_tile_settings, run_tiled_denoise

    block = tmp_path / "wide.laz"  # wider than the denoise halo (about 50 m here): a corner tile lacks the far side
    write_block(block, 120_000, seed=6)
    cfg = _cfg().updated(size=60.0)
    store = tmp_path / "store"
    mem = run_tiled_denoise(block, None, config=cfg, workers=2, store_root=store)
    assert mem.report["tiles"] - mem.report["tiles_skipped"] >= 9
    g = mem.grid
    assert 2 * g.size + g.halo < (g.nx * g.size)  # a corner tile's core and halo leave out the opposite tiles' cores
    cloud = read_las(block)
    whole = run(cloud.points, cache=False, classes=cloud.dims["classification"], airborne=True,
                **denoise_tile_settings(cfg))
    assert mem.report["direction"] == "vertical" and set(mem.report["noise_levels"]) == {"1", "2", "6"}
    held = mem.report["classes"]["5 high vegetation"]
    assert held["held"] == {"class not denoised": held["points"]} and held["moved_max"] == 0.0
    assert (whole.test.held == 0).mean() > 0.8  # the comparison is not one of points that never move
    order = np.argsort(whole.index)
    assert np.array_equal(mem.rows, whole.index[order])  # the same points kept
    assert np.abs(mem.points - whole.points[order]).max() < 1e-9
    assert np.abs(mem.normals - whole.normals[order]).max() < 1e-6
    res = run_tiled_denoise(block, tmp_path / "run", config=cfg, workers=1, store_root=store)
    assert res.report["tiles_cached"] == res.report["tiles"] - res.report["tiles_skipped"]
    src, back = laspy.read(block), laspy.read(tmp_path / "run" / "denoised.laz")
    assert back.header.point_format.id == src.header.point_format.id and len(back.points) == len(mem.rows)
    for dim in src.point_format.dimension_names:
        if dim not in ("X", "Y", "Z"):
            assert np.array_equal(np.asarray(back[dim]), np.asarray(src[dim])[mem.rows]), dim
    xyz = np.column_stack([np.asarray(back.x), np.asarray(back.y), np.asarray(back.z)])
    assert np.abs(xyz - mem.points).max() <= 0.5 * float(np.max(src.header.scales)) + 1e-9
    assert {"NormalX", "NormalY", "NormalZ"} <= set(back.point_format.extra_dimension_names)
    assert (tmp_path / "run" / "report.html").is_file() and "Tiled denoising" in (tmp_path / "run" / "report.md").read_text()


def test_tiled_denoising_to_a_folder_refuses_what_it_cannot_write_back(tmp_path):
    # refused before any cluster starts or any point is read: the output is LAS/LAZ, written through the input
    from pipelines.survey.denoise import run_tiled_denoise

    with pytest.raises(ValueError, match=r"expected a \.las or \.laz input, got an array \(10, 3\)"):
        run_tiled_denoise(np.zeros((10, 3)), tmp_path / "run", scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match=r"expected a \.las or \.laz input, got cloud\.npy"):
        run_tiled_denoise(tmp_path / "cloud.npy", tmp_path / "run", scheduler="tcp://127.0.0.1:1")
    assert not (tmp_path / "run").exists()


def test_the_local_cluster_has_a_worker_per_core_each_given_the_tile_chain_first():
    from pipelines.survey.cluster import TILE_MODULES, job_client

    def has_tile_modules(names=TILE_MODULES):  # sent by value (a local function): the worker imports nothing for it
        import sys

        return all(m in sys.modules for m in names)

    said = []
    with job_client(None, None, say=said.append) as client:
        workers = client.scheduler_info()["workers"]
        assert len(workers) == len(os.sched_getaffinity(0))
        assert said and said[0].startswith(f"dask: {len(workers)} workers")
        deadline = time.monotonic() + 60
        while not all(client.run(has_tile_modules).values()) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert all(client.run(has_tile_modules).values())  # imported before any tile was asked for
        assert all(v == 1 for v in client.run(lambda: int(os.environ["OMP_NUM_THREADS"])).values())


def test_worker_memory_limits_are_read_as_dask_reads_them():
    from pipelines.survey.cluster import make_client, worker_memory_limit

    assert worker_memory_limit(None) == worker_memory_limit(" Auto ") == "auto"
    assert worker_memory_limit("4GB") == 4_000_000_000 and worker_memory_limit("512MiB") == 512 * 2**20
    for bad, says in (("lots", "expected auto or a size such as 4GB, got 'lots'"),
                      ("100MB", "expected at least 256MiB for a worker, got '100MB'")):
        with pytest.raises(ValueError, match=f"--worker-memory: {says}"):
            worker_memory_limit(bad)
    with pytest.raises(ValueError, match="those of --scheduler have their own"):
        make_client("tcp://127.0.0.1:1", 2, "4GB")  # refused before any connection is tried


def test_a_tile_whose_workers_die_is_one_error_naming_it():
    # a tile that takes its worker down every time (a crash, or the nanny killing it over its memory limit): the
    # scheduler gives up after distributed.scheduler.allowed-failures deaths, and the job names the tile once
    import dask
    from distributed import Client, LocalCluster

    from adafit.geometry.tiling import TileGrid
    from pipelines.config import TileConfig
    from pipelines.survey.cluster import run_tile_tasks

    def task(store, tile, grid, cfg, spacing):  # sent by value; the worker dies in it
        import os
        import signal

        os.kill(os.getpid(), signal.SIGKILL)

    grid = TileGrid((0.0, 0.0), 10.0, 1.0, 2, 1)
    with (dask.config.set({"distributed.scheduler.allowed-failures": 0}),
          LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                       host="127.0.0.1") as cluster, Client(cluster) as client,
          pytest.raises(RuntimeError, match=r"^tile 0 \(column 0, row 0, core x .*every worker that ran it died")):
        run_tile_tasks(task, "test", grid, TileConfig(), 1.0, Path("store"), {"core": [5, 0]}, {}, lambda s: None,
                   lambda r: "", client)


def test_progress_bar_over_tiles():
    from pipelines.tiled import progress_bar

    assert progress_bar(4, 16, 30.0) == "[#####               ] 25%, 30 s, about 1 min 30 s left"
    assert progress_bar(0, 3, 0.4) == "[                    ] 0%, 0 s"
    assert progress_bar(3, 3, 7384.0) == "[####################] 100%, 2 h 3 min"
    assert progress_bar(1, 3, 61.0, width=6) == "[##    ] 33%, 1 min 1 s, about 2 min 2 s left"
    with pytest.raises(ValueError, match="expected 0 <= done <= total and total >= 1, got 5 of 4"):
        progress_bar(5, 4, 1.0)


def _write_las(path, pts, cls):
    import laspy

    hdr = laspy.LasHeader(version="1.4", point_format=6)
    hdr.scales = np.array([0.001, 0.001, 0.001])
    hdr.offsets = np.floor(pts.min(0))
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.classification = cls
    las.write(path)


def _coarse_to_fine(pts, rng):
    """A COPC-like order: a coarse, evenly spread level (one point per 16 m cell) first, then finer levels (8, 4,
    2 m cells) of the points left, then the rest; random order within a level."""
    order, left = [], np.arange(len(pts))
    for cell in (16.0, 8.0, 4.0, 2.0):
        key = np.floor(pts[left, :2] / cell).astype(np.int64)
        _, first = np.unique(key[:, 0] * 1_000_003 + key[:, 1], return_index=True)
        pick = left[first]
        order.append(rng.permutation(pick))
        left = np.setdiff1d(left, pick)
    return np.concatenate([*order, rng.permutation(left)])


def test_the_plan_measures_the_same_spacing_in_any_point_order(tmp_path):
    """The same block stored as the generator writes it, in random order, coarse-to-fine (COPC-like) and sorted by x:
    the plan's spacing is the same in all four (every point inside the windows counts) and that of the data, where
    the first chunk of a shuffled file is a thinned sample whose spacing is about sqrt(file / chunk) times coarser."""
    from adafit.data.synthetic_survey import make_points
    from adafit.geometry.support import point_spacing
    from pipelines.tiled import open_block, sample_spacing

    rng = np.random.default_rng(0)
    pts, blk = make_points(80_000, seed=1)
    _, cls = blk.height(*(pts - np.asarray(blk.origin))[:, :2].T)
    orders = {"as written": np.arange(len(pts)), "random": rng.permutation(len(pts)),
              "coarse to fine": _coarse_to_fine(pts - pts.min(0), rng), "sorted by x": np.argsort(pts[:, 0], kind="stable")}
    got = {}
    for name, order in orders.items():
        path = tmp_path / f"{name.replace(' ', '_')}.las"
        _write_las(path, pts[order], cls[order])
        got[name] = sample_spacing(open_block(path), 10_000, None)
    truth = point_spacing(pts)
    assert max(got.values()) <= 1.001 * min(got.values()), got
    assert abs(got["random"] / truth - 1) < 0.05, (got, truth)
    first_chunk = point_spacing(pts[orders["random"][:10_000]])
    assert first_chunk > 2 * truth  # what reading the first chunk of a shuffled file gives


def _split(block, folder, parts, *, crs_of=None):
    """The block's rows cut into ``parts`` LAZ files (p0.laz ...) in ``folder``, every dimension and VLR as stored."""
    import laspy

    las = laspy.read(block)
    folder.mkdir(parents=True, exist_ok=True)
    bounds = np.linspace(0, len(las.points), parts + 1).astype(int)
    for i, (a, b) in enumerate(itertools.pairwise(bounds)):
        part = laspy.LasData(las.header)
        part.points = las.points[a:b].copy()
        if crs_of is not None and i == crs_of:
            part.header.vlrs.clear()
        part.write(folder / f"p{i}.laz")
    return sorted(folder.glob("*.laz"))


def test_a_folder_of_files_gives_the_mesh_of_the_one_file_read_by_workers(block, local_one, tmp_path):
    """The block cut into 4 LAZ files, given as a folder: the workers read the files' point ranges themselves (the
    spacing's windows and the partition are tasks), and the mesh is the one file's, vertex for vertex."""
    from pipelines.tiled import run_tiled

    folder = tmp_path / "parts"
    files = _split(block, folder, 4)
    res = run_tiled(folder, tmp_path / "run", config=_cfg(), workers=2, store_root=tmp_path / "store")
    assert res.report["input_rows"] == local_one.report["input_rows"] and len(files) == 4
    sp = res.report["split"]  # the client's own work and its waiting add up to the run
    assert 0 < sp["serial_share"] < 1 and sp["waiting_on_tasks_seconds"] > 0
    assert abs(sp["client_seconds"] + sp["waiting_on_tasks_seconds"] - res.report["wall_seconds"]) < 0.05
    assert "serial share" in (tmp_path / "run" / "report.md").read_text()
    _same_mesh(_read_mesh(tmp_path / "run" / "mesh.ply"), _read_mesh(local_one.out / "mesh.ply"))


def test_survey_inputs_that_cannot_be_one_survey_are_one_line_before_any_worker(block, tmp_path, capsys):
    from pipelines.tiled import main as tiled_main

    odd = _split(block, tmp_path / "odd", 3, crs_of=1)
    (tmp_path / "empty").mkdir()
    cases = [
        ([str(tmp_path / "odd")], "p1.laz has no CRS"),
        ([str(tmp_path / "empty")], "expected a folder holding .las or .laz files"),
        ([str(tmp_path / "nothing" / "*.laz")], "expected a glob matching .las or .laz files"),
        ([str(odd[0]), str(tmp_path / "gone.laz")], "gone.laz: expected a list of existing .las or .laz files"),
    ]
    for shape, says in cases:
        rc = tiled_main(["--shape", *shape, "--out", str(tmp_path / "run"), "--quiet", "--scheduler", "tcp://127.0.0.1:1"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and says in err[0], (shape, err)
    assert not (tmp_path / "run").exists()


def test_a_header_that_lies_is_refused_and_a_file_changed_after_the_plan_is_not_half_read(block, tmp_path):
    import struct

    from pipelines.survey.read import read_header, read_piece

    bad = tmp_path / "bad.laz"
    raw = bytearray(block.read_bytes())
    raw[131:139] = struct.pack("<d", 0.0)  # the x scale factor of the public header block
    bad.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="expected positive finite scales"):
        read_header(bad)
    f = read_header(block)
    assert read_piece(f, 100, 50)[0].shape == (50, 3)
    moved = tmp_path / "copy.laz"
    moved.write_bytes(block.read_bytes())
    g = read_header(moved)
    os.utime(moved, ns=(g.mtime_ns + 10**9, g.mtime_ns + 10**9))
    with pytest.raises(ValueError, match="changed since the plan read its header"):
        read_piece(g, 0, 10)


def test_a_folder_denoised_in_tiles_gives_one_file_per_input_file(block, tmp_path):
    """Denoising a folder of 2 LAZ files writes 2 LAZ files of the same names, each with its input's rows (every
    dimension as stored) and the positions the one-file run gives those rows."""
    import laspy

    from pipelines.survey.denoise import run_tiled_denoise

    files = _split(block, tmp_path / "parts", 2)
    one = run_tiled_denoise(block, None, config=_cfg(), workers=2, store_root=tmp_path / "store")
    res = run_tiled_denoise(tmp_path / "parts", tmp_path / "run", config=_cfg(), workers=2, store_root=tmp_path / "store")
    assert res.report["written"]["files"] == ["p0.laz", "p1.laz"]
    first = 0
    for f in files:
        src, back = laspy.read(f), laspy.read(tmp_path / "run" / f.name)
        assert len(back.points) == len(src.points)
        assert np.array_equal(np.asarray(back.classification), np.asarray(src.classification))
        xyz = np.column_stack([np.asarray(back.x), np.asarray(back.y), np.asarray(back.z)])
        want = one.points[first:first + len(src.points)]
        assert np.abs(xyz - want).max() <= 0.0006
        first += len(src.points)


def test_the_jobs_take_a_folder_glob_or_list_as_a_survey(block, tmp_path, capsys):
    from pipelines.cli import shape_input
    from pipelines.denoise.cli import main as denoise_main
    from pipelines.reconstruct.cli import main as reconstruct_main

    files = _split(block, tmp_path / "parts", 2)
    assert shape_input([str(tmp_path / "parts")])[1] == files
    assert shape_input([str(tmp_path / "parts" / "*.laz")])[1] == files
    assert shape_input([str(f) for f in files[::-1]])[1] == files  # rows numbered in sorted path order
    assert shape_input([str(block)])[1] is None and shape_input(["netsuke"])[0] == "netsuke"
    for main in (reconstruct_main, denoise_main):
        assert main(["--shape", str(tmp_path / "parts"), "--tile", "never", "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--tile never: a folder, glob or list of survey files runs in tiles" in err[0]


def test_the_runs_tileset_passes_the_validator_and_shows_in_a_3d_tiles_client(local_one, chromium, tmp_path):  # noqa: F811 (the fixture)
    """The tiled run's 3D Tiles (3dtiles/: a leaf per tile at full detail, decimated parents, on the globe through
    the block's CRS): every GLB has 0 errors in the Khronos validator, and 3d-tiles-renderer in headless Chromium
    refines to every leaf and draws the block."""
    import re
    import shutil as sh
    import subprocess as sp

    from PIL import Image

    from tests.pipelines.test_report_page import WINDOW, console_lines
    from tests.pipelines.test_tileset import (
        BACKGROUND,
        LIBRARY_NOTICE,
        NODE_MODULES,
        PAGE,
        VALIDATE_JS,
        need_js,
        open_in_client,
    )

    need_js()
    folder = local_one.out / "3dtiles"
    doc = json.loads((folder / "tileset.json").read_text())
    assert doc["asset"]["version"] == "1.1" and len(doc["root"]["transform"]) == 16  # the block's CRS: on the globe
    glbs = sorted((folder / "tiles").glob("*.glb"))
    leaves = sorted(p.name for p in glbs if p.name.startswith("leaf_"))
    assert len(leaves) == local_one.report["tiles"] and len(glbs) > len(leaves)  # and at least one parent level
    script = tmp_path / "validate.js"
    script.write_text(VALIDATE_JS)
    run = sp.run(["node", str(script), str(NODE_MODULES), *map(str, glbs)], capture_output=True, text=True,
                 timeout=120, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    for name, r in json.loads(run.stdout).items():
        assert r["errors"] == 0, (name, r["messages"])
    site = tmp_path / "site"
    sh.copytree(folder, site)
    # a client asked for full detail (error target 1 px) that counts its frames once nothing is loading
    page = PAGE.replace("tiles.setCamera(camera);", "tiles.errorTarget = 1;\n  tiles.setCamera(camera);").replace(
        "if (framed && models > 0 && loadsEnded > 0) frames++;",
        "if (framed && models > 0 && loadsEnded > 0 && tiles.stats.downloading + tiles.stats.parsing === 0) frames++;")
    assert page.count("errorTarget = 1") == 1 and page.count("tiles.stats.downloading") == 1
    shot = tmp_path / "shot.png"
    dom, err, _ = open_in_client(chromium, site, page, shot)
    attrs = dict(re.findall(r'data-(state|error|models|visible)="([^"]*)"', dom))
    assert attrs.get("state") == "ready", (attrs, err[-3000:])
    assert [ln for ln in console_lines(err) if LIBRARY_NOTICE not in ln] == []
    assert attrs["visible"].split() == leaves, attrs  # refined down to full detail
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[:2] == (WINDOW[1], WINDOW[0])
    share = (np.abs(img - np.array(BACKGROUND)).max(2) > 25).mean()
    assert 0.05 < share < 0.95, share


def test_the_block_as_copc_is_read_by_bounds_and_gives_the_same_mesh(block, local_one, tmp_path):
    """The same block written as COPC: no partition pass (the store is a manifest, each tile reads its core and
    halo by bounds, no task reads a point range) and the same spacing, tiles and mesh as the LAZ file."""
    pytest.importorskip("copclib")
    from pipelines.survey.copc import is_copc, write_copc
    from pipelines.tiled import run_tiled

    copc = write_copc(block, tmp_path / "block.copc.laz", max_node_points=4000)
    assert is_copc(copc)
    res = run_tiled(copc, tmp_path / "run", config=_cfg(), workers=2, store_root=tmp_path / "store")
    store = next((tmp_path / "store").iterdir())
    assert sorted(p.name for p in store.iterdir() if not p.name.startswith("results")) == ["manifest.json"]
    r, ref = res.report, local_one.report
    assert r["spacing"] == ref["spacing"] and r["grid"] == ref["grid"]
    assert (r["kept_rows"], r["halo_copies"], r["points_reconstructed"]) == \
        (ref["kept_rows"], ref["halo_copies"], ref["points_reconstructed"])
    _same_mesh(_read_mesh(res.out / "mesh.ply"), _read_mesh(local_one.out / "mesh.ply"))


def test_the_block_in_another_point_order_gives_the_same_mesh(block, local_one, tmp_path):
    """The block's points stored in random order: each tile's input is sorted by position (pipelines.tiled.
    tile_arrays), so the plan, the tiles and the mesh are those of the file as written, vertex for vertex."""
    import laspy

    from pipelines.tiled import run_tiled

    las = laspy.read(block)
    order = np.random.default_rng(3).permutation(len(las.points))
    shuffled = laspy.LasData(las.header)
    shuffled.points = las.points[order].copy()
    shuffled.write(tmp_path / "shuffled.laz")
    res = run_tiled(tmp_path / "shuffled.laz", tmp_path / "run", config=_cfg(), workers=2,
                    store_root=tmp_path / "store")
    assert res.report["spacing"] == local_one.report["spacing"] and res.report["grid"] == local_one.report["grid"]
    _same_mesh(_read_mesh(res.out / "mesh.ply"), _read_mesh(local_one.out / "mesh.ply"))


def test_a_stored_tile_is_keyed_by_the_gates_own_rule_where_its_normals_are_the_network(monkeypatch, tmp_path):
    """A stored tile (meshed or denoised) of gated AdaFit normals is not reused once the gate's constants change what it
    gives (the half patch's bound here); a tile of PCA normals keeps its key."""
    import adafit.constants
    from pipelines.survey.denoise import _result_path
    from pipelines.survey.tasks import tile_result_path

    def paths():
        out = {}
        for n in ("pca", "adafit-lite", ""):
            cfg = _cfg().updated(normals=n).to_dict()
            out[n] = tile_result_path(tmp_path, 3, cfg, 0.5)
            out["denoised " + n] = _result_path(tmp_path, 3, cfg, 0.5, {2: 0.1}, True)
        return out

    before = paths()
    assert len(set(before.values())) == 6
    monkeypatch.setattr(adafit.constants, "GATE_PATCH_TYPICAL", 0.03)
    after = paths()
    for name in before:
        assert (after[name] == before[name]) == name.endswith("pca"), name
