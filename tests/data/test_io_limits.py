"""Strict reading of PLY and .npy files, paths that are not regular files, output modes that follow the
umask, and staging folders left by killed processes."""

from __future__ import annotations

import contextlib
import os
import stat
import subprocess
import sys
import textwrap
import tracemalloc

import numpy as np
import pytest

from adafit.data import io


@contextlib.contextmanager
def umask(mask: int):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def _binary_ply(path, n_declared: int, n_present: int, props=("x", "y", "z")) -> None:
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {n_declared}"]
    head += [f"property float {p}" for p in props] + ["end_header"]
    body = np.arange(n_present * len(props), dtype="<f4").tobytes()
    path.write_bytes(("\n".join(head) + "\n").encode() + body)


def test_binary_ply_shorter_than_its_header(tmp_path, capfd):
    f = tmp_path / "short.ply"
    _binary_ply(f, 5000, 4000)
    with pytest.raises(ValueError, match=r"short\.ply.*5000 vertices.*truncated"):
        io.read_scan(f)
    assert "RPly" not in capfd.readouterr().out
    _binary_ply(f, 4000, 4000)
    assert io.read_scan(f).points.shape == (4000, 3)


@pytest.mark.parametrize("props", [("x", "y"), ("x", "z", "w"), ("a", "b", "c")])
def test_ply_without_xyz(tmp_path, props):
    f = tmp_path / "noxyz.ply"
    _binary_ply(f, 10, 10, props)
    with pytest.raises(ValueError, match=r"noxyz\.ply.*x, y and z"):
        io.read_scan(f)


def test_ascii_ply_strict(tmp_path):
    f = tmp_path / "a.ply"
    head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    f.write_text(head + "0 0 0\n1 1 1\nnan nan nan\n")
    pts = io.read_scan(f).points
    assert pts.shape == (3, 3) and np.isnan(pts[2]).all()
    f.write_text(head + "0 0 0\n1 1 1\n")
    with pytest.raises(ValueError, match=r"a\.ply.*3 rows.*truncated"):
        io.read_scan(f)
    f.write_text(head + "0 0 0\n1 1\n2 2 2\n")
    with pytest.raises(ValueError, match=r"a\.ply"):
        io.read_scan(f)
    f.write_text(head.replace("vertex 3", "vertex 1000000000") + "0 0 0\n")
    with pytest.raises(ValueError, match=r"a\.ply.*truncated"):
        io.read_scan(f)


def test_ply_normals_colours_and_nan_rows_kept(tmp_path, rng):
    import open3d as o3d

    pts = rng.normal(size=(300, 3))
    pts[5] = np.nan
    nrm = rng.normal(size=(300, 3))
    cols = rng.integers(0, 256, size=(300, 3)).astype(np.uint8)
    io.write_ply(tmp_path / "w.ply", pts, normals=nrm, colors=cols)
    s = io.read_scan(tmp_path / "w.ply")
    np.testing.assert_array_equal(s.points, pts)
    np.testing.assert_allclose(s.normals, nrm, atol=1e-6)
    np.testing.assert_array_equal(s.colors, cols)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    cloud.normals = o3d.utility.Vector3dVector(nrm)
    cloud.colors = o3d.utility.Vector3dVector(cols / 255.0)
    for ascii_ in (True, False):
        o3d.io.write_point_cloud(str(tmp_path / "o.ply"), cloud, write_ascii=ascii_)
        s = io.read_scan(tmp_path / "o.ply")
        np.testing.assert_allclose(s.points, pts, atol=1e-5)
        assert np.isnan(s.points[5]).all()
        np.testing.assert_allclose(s.normals, nrm, atol=1e-5)
        np.testing.assert_array_equal(s.colors, cols)


def test_mesh_ply_vertices_and_truncated_faces(tmp_path):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    for enc in ("binary", "ascii"):
        f = tmp_path / f"m_{enc}.ply"
        m.export(f, encoding=enc)
        np.testing.assert_allclose(io.read_scan(f).points, m.vertices, atol=1e-6)
        blob = f.read_bytes()
        f.write_bytes(blob[: len(blob) - 100])
        with pytest.raises(ValueError, match=rf"m_{enc}\.ply.*truncated"):
            io.read_scan(f)


def test_big_endian_and_bad_headers(tmp_path):
    f = tmp_path / "be.ply"
    head = "ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
    f.write_bytes(head.encode() + np.array([[1, 2, 3], [4, 5, 6]], dtype=">f8").tobytes())
    np.testing.assert_array_equal(io.read_scan(f).points, [[1, 2, 3], [4, 5, 6]])
    for bad, msg in [(head.replace("double z", "quad z"), "property TYPE NAME"),
                     (head.replace("vertex 2", "vertex -2"), "element NAME COUNT"),
                     (head.replace("binary_big_endian", "binary_middle_endian"), "format"),
                     (head.replace("end_header", "end"), "end_header"),
                     (head.replace("element vertex", "element point"), "vertex element"),
                     (head.replace("property double x\n", "property double x\nproperty float nx\n"), "nx, ny, nz together")]:
        f.write_bytes(bad.encode() + b"\0" * 48)
        with pytest.raises(ValueError, match=rf"be\.ply.*{msg}"):
            io.read_scan(f)


def test_npy_refusals(tmp_path):
    (tmp_path / "empty.npy").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty\.npy"):
        io.read_scan(tmp_path / "empty.npy")
    np.save(tmp_path / "complex.npy", np.ones((5, 3), dtype=complex))
    with pytest.raises(ValueError, match=r"complex\.npy.*real-valued"):
        io.read_scan(tmp_path / "complex.npy")
    np.save(tmp_path / "obj.npy", np.array([[1, 2, 3]], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match=r"obj\.npy"):
        io.read_scan(tmp_path / "obj.npy")
    np.save(tmp_path / "none.npy", np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"none\.npy.*empty"):
        io.read_scan(tmp_path / "none.npy")
    np.save(tmp_path / "big.npy", np.zeros((1000, 3)))
    blob = (tmp_path / "big.npy").read_bytes()
    with open(tmp_path / "huge.npy", "wb") as fh:  # a header claiming 240 GB over 24 KB of data
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (10**10, 3)})
        fh.write(np.zeros((1000, 3)).tobytes())
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"huge\.npy.*240000000000 bytes.*truncated"):
            io.read_scan(tmp_path / "huge.npy")
        assert tracemalloc.get_traced_memory()[1] < 100 * 2**20
    finally:
        tracemalloc.stop()
    (tmp_path / "big.npy").write_bytes(blob[:1000])
    with pytest.raises(ValueError, match=r"big\.npy.*truncated"):
        io.read_scan(tmp_path / "big.npy")
    np.save(tmp_path / "ok.npy", np.ones((4, 6), dtype=np.float32))
    s = io.read_scan(tmp_path / "ok.npy")
    assert s.points.dtype == np.float64 and s.normals.shape == (4, 3)


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".npy", ".xyz", ".obj"])
def test_not_a_regular_file(tmp_path, suffix):
    (tmp_path / f"dir{suffix}").mkdir()
    with pytest.raises(ValueError, match="not a regular file"):
        io.read_scan(tmp_path / f"dir{suffix}")
    os.mkfifo(tmp_path / f"fifo{suffix}")
    with pytest.raises(ValueError, match="FIFO.*not a regular file"):
        io.read_scan(tmp_path / f"fifo{suffix}")
    with pytest.raises(ValueError, match="no such file"):
        io.read_scan(tmp_path / f"missing{suffix}")


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_outputs_follow_the_umask(tmp_path, mask):
    with umask(mask):
        assert io.current_umask() == mask
        io.write_ply(tmp_path / "a.ply", np.zeros((3, 3)))
        io.write_lines(tmp_path / "a.md", ["x"])
        io.write_cloud(tmp_path / "a.pcd", np.zeros((3, 3)))
        with io.staged_dir(tmp_path / "run") as tmp:
            assert _mode(tmp) == 0o777 & ~mask
            io.write_ply(tmp / "m.ply", np.zeros((3, 3)))
            (tmp / "r.json").write_text("{}")
    for f in ("a.ply", "a.md", "a.pcd", "run/m.ply", "run/r.json"):
        assert _mode(tmp_path / f) == 0o666 & ~mask, f
    assert _mode(tmp_path / "run") == 0o777 & ~mask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.md", "a.pcd", "a.ply", "run"]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_staged_dir_sweeps_folders_of_dead_processes(tmp_path):
    target = tmp_path / "run"
    dead = tmp_path / f".run-staging-{_dead_pid()}-abcd"
    dead.mkdir()
    (dead / "mesh.ply").write_bytes(b"half")
    alive = tmp_path / f".run-staging-{os.getppid()}-efgh"  # the parent (pytest's shell or runner) is alive
    alive.mkdir()
    other = tmp_path / f".other-staging-{_dead_pid()}-ijkl"  # another target's: not ours to remove
    other.mkdir()
    with io.staged_dir(target) as tmp:
        assert tmp.name.startswith(f".run-staging-{os.getpid()}-")
        (tmp / "x").write_text("1")
    assert not dead.exists() and alive.exists() and other.exists()
    assert (target / "x").read_text() == "1"


def test_staging_left_by_kill_9_is_swept(tmp_path):
    target = tmp_path / "out"
    code = textwrap.dedent(f"""
        import sys, time
        from adafit.data.io import staged_dir
        with staged_dir({str(target)!r}) as tmp:
            (tmp / "mesh.ply").write_text("partial")
            print(tmp, flush=True)
            time.sleep(60)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    staging = p.stdout.readline().strip()
    assert os.path.isdir(staging)
    p.kill()
    p.wait(timeout=30)
    assert os.path.isdir(staging)  # kill -9: no clean-up ran
    with io.staged_dir(target) as tmp:
        (tmp / "mesh.ply").write_text("whole")
    assert not os.path.exists(staging)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert (target / "mesh.ply").read_text() == "whole"


def test_ply_crlf_and_comment_mentioning_end_header(tmp_path):
    f = tmp_path / "crlf.ply"
    head = ("ply\r\nformat ascii 1.0\r\ncomment end_header is not here\r\nelement vertex 2\r\nproperty float x\r\n"
            "property float y\r\nproperty float z\r\nend_header\r\n")
    f.write_bytes((head + "1 2 3\r\n4 5 6\r\n").encode())
    np.testing.assert_array_equal(io.read_scan(f).points, [[1, 2, 3], [4, 5, 6]])
