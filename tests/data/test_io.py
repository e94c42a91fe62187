"""File formats: PCPNet text files, PLY/PCD clouds, meshes; malformed input; the data root."""

import numpy as np
import pytest
import trimesh

from adafit.data import io
from adafit.data.io import read_scan, write_ply
from adafit.data.pcpnet import load_pcpnet, pcpnet_names
from adafit.data.root import data_root
from adafit.data.shape import Shape


def test_pcpnet_text_round_trip(tmp_path, rng):
    pts = rng.normal(size=(50, 3))
    nrm = rng.normal(size=(50, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    curv = rng.normal(size=(50, 2))
    idx = rng.choice(50, 10, replace=False)
    d = tmp_path / "pcpnet"
    io.write_xyz(d / "s.xyz", pts)
    io.write_normals(d / "s.normals", nrm)
    io.write_curv(d / "s.curv", curv)
    io.write_pidx(d / "s.pidx", idx)
    np.testing.assert_allclose(io.read_xyz(d / "s.xyz"), pts, atol=1e-6)
    np.testing.assert_array_equal(io.read_pidx(d / "s.pidx"), idx)
    shape = load_pcpnet("s", root=tmp_path)
    assert shape.normals.shape == (50, 3) and shape.curvatures.shape == (50, 2)
    np.testing.assert_array_equal(shape.test_idx, idx)
    assert pcpnet_names(tmp_path) == ["s"]
    # no temporary files are left behind
    assert sorted(p.name for p in d.iterdir()) == ["s.curv", "s.normals", "s.pidx", "s.xyz"]


def test_malformed_pcpnet_files(tmp_path):
    (tmp_path / "a.xyz").write_text("1 2 3\n4 5\n")
    with pytest.raises(ValueError, match="expected 3 coordinates per line"):
        io.read_xyz(tmp_path / "a.xyz")
    (tmp_path / "b.xyz").write_text("1 2 x\n")
    with pytest.raises(ValueError, match="could not parse"):
        io.read_xyz(tmp_path / "b.xyz")
    (tmp_path / "c.xyz").write_text("")
    with pytest.raises(ValueError, match="empty file"):
        io.read_xyz(tmp_path / "c.xyz")
    (tmp_path / "d.xyz").write_text("1 2 nan\n")
    with pytest.raises(ValueError, match="finite"):
        io.read_xyz(tmp_path / "d.xyz")
    (tmp_path / "e.pidx").write_text("1\n2.5\n")
    with pytest.raises(ValueError, match="integer"):
        io.read_pidx(tmp_path / "e.pidx")
    with pytest.raises(ValueError, match="readable file"):
        io.read_xyz(tmp_path / "missing.xyz")
    # normals of the wrong count next to a cloud
    (tmp_path / "f.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n")
    (tmp_path / "f.normals").write_text("0 0 1\n0 0 1\n")
    with pytest.raises(ValueError, match="expected 3 normals"):
        io.read_cloud(tmp_path / "f.xyz")


def test_missing_pcpnet_shape_says_how_to_fetch(tmp_path):
    (tmp_path / "pcpnet").mkdir()
    with pytest.raises(ValueError, match="adafit.data.download"):
        load_pcpnet("column100k", root=tmp_path)


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz"])
def test_cloud_round_trip(tmp_path, rng, suffix):
    pts = rng.normal(size=(30, 3))
    nrm = rng.normal(size=(30, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    io.write_cloud(tmp_path / f"c{suffix}", pts, nrm)
    p2, n2 = io.read_cloud(tmp_path / f"c{suffix}")
    np.testing.assert_allclose(p2, pts, atol=1e-5)
    np.testing.assert_allclose(n2, nrm, atol=1e-5)


@pytest.mark.parametrize("suffix", [".obj", ".off", ".stl", ".ply"])
def test_mesh_formats(tmp_path, suffix):
    m = trimesh.creation.icosphere(subdivisions=2)
    m.export(tmp_path / f"m{suffix}")
    m2 = io.read_mesh(tmp_path / f"m{suffix}")
    assert len(m2.faces) == len(m.faces)
    pts, _ = io.read_cloud(tmp_path / f"m{suffix}")
    assert len(pts) == len(m.vertices)


def test_bad_mesh_and_cloud_files(tmp_path):
    (tmp_path / "bad.obj").write_text("this is not a mesh\n")
    with pytest.raises(ValueError, match="bad.obj"):
        io.read_mesh(tmp_path / "bad.obj")
    (tmp_path / "x.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="suffix '.txt'"):
        io.read_cloud(tmp_path / "x.txt")
    (tmp_path / "empty.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(ValueError):
        io.read_cloud(tmp_path / "empty.ply")


def test_shape_record_validates(rng):
    pts = rng.normal(size=(10, 3))
    with pytest.raises(ValueError, match="expected 10 normals"):
        Shape("s", pts, normals=np.ones((9, 3)))
    with pytest.raises(ValueError, match="indices in"):
        Shape("s", pts, test_idx=np.array([10]))
    with pytest.raises(ValueError, match="curvatures"):
        Shape("s", pts, curvatures=np.ones((10, 3)))
    s = Shape("s", pts, normals=np.ones((10, 3)))
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0)
    assert len(s.query) == 10


def test_data_root_resolution(tmp_path, monkeypatch):
    monkeypatch.setenv("ADAFIT_DATA_ROOT", str(tmp_path))
    assert data_root() == tmp_path
    monkeypatch.setenv("ADAFIT_DATA_ROOT", str(tmp_path / "nowhere"))
    with pytest.raises(ValueError, match="ADAFIT_DATA_ROOT"):
        data_root()
    assert data_root(tmp_path) == tmp_path


def test_ply_keeps_float64_far_from_the_origin(tmp_path, rng):
    pts = rng.random((50, 3)) + [6.5e5, 4.3e6, 120.0]
    col = rng.integers(0, 256, size=(50, 3)).astype(np.uint8)
    write_ply(tmp_path / "p.ply", pts, normals=np.tile([0, 0, 1.0], (50, 1)), colors=col)
    s = read_scan(tmp_path / "p.ply")
    assert np.array_equal(s.points, pts) and np.array_equal(s.colors, col)


def test_staged_dir_replaces_an_earlier_runs_subfolders(tmp_path):
    from adafit.data.io import staged_dir

    out = tmp_path / "run"
    for text in ("first", "second"):
        with staged_dir(out) as tmp:
            (tmp / "tiles").mkdir()
            (tmp / "tiles" / f"{text}.txt").write_text(text)
            (tmp / "mesh.txt").write_text(text)
    assert sorted(p.name for p in (out / "tiles").iterdir()) == ["second.txt"]
    assert (out / "mesh.txt").read_text() == "second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging folder left
