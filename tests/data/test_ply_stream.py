"""The mesh PLY written piece by piece (adafit/data/io.py PlyMeshWriter) and read back (read_ply_mesh)."""

from __future__ import annotations

import numpy as np
import pytest

from adafit.data.io import PlyMeshWriter, read_ply_mesh, write_ply


def _mesh(n=50, m=80, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (n, 3)) * 1e6 + [500_000.0, 5_400_000.0, 0.0], rng.integers(0, n, (m, 3))


def test_pieces_give_the_bytes_of_the_whole_mesh(tmp_path):
    """Written in blocks, the file is byte for byte what write_ply writes of the whole mesh; trimesh reads it."""
    import trimesh

    v, f = _mesh()
    with PlyMeshWriter(tmp_path / "a.ply", len(v), len(f)) as out:
        for s in (slice(0, 7), slice(7, 31), slice(31, None)):
            out.add_vertices(v[s])
        for s in (slice(0, 40), slice(40, None)):
            out.add_faces(f[s])
    write_ply(tmp_path / "b.ply", v, faces=f)
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()
    m = trimesh.load(tmp_path / "a.ply", process=False)
    assert np.array_equal(np.asarray(m.vertices), v) and np.array_equal(np.asarray(m.faces), f)
    for mmap in (False, True):
        rv, rf = read_ply_mesh(tmp_path / "a.ply", mmap=mmap)
        assert np.array_equal(rv, v) and np.array_equal(rf, f)


def test_a_short_or_failed_write_leaves_no_file(tmp_path):
    v, f = _mesh()
    short = PlyMeshWriter(tmp_path / "short.ply", len(v), len(f))
    with pytest.raises(ValueError, match="expected 50 vertices and 80 faces, got 50 and 40"), short as out:
        out.add_vertices(v)
        out.add_faces(f[:40])
    failed = PlyMeshWriter(tmp_path / "failed.ply", len(v), len(f))
    with pytest.raises(RuntimeError, match="boom"), failed as out:
        out.add_vertices(v)
        raise RuntimeError("boom")
    order = PlyMeshWriter(tmp_path / "order.ply", len(v), len(f))
    with pytest.raises(ValueError, match="before the faces"), order as out:
        out.add_vertices(v[:10])
        out.add_faces(f)
    index = PlyMeshWriter(tmp_path / "index.ply", len(v), 1)
    with pytest.raises(ValueError, match=r"indices in \[0, 50\)"), index as out:
        out.add_vertices(v)
        out.add_faces([[0, 1, 50]])
    assert list(tmp_path.iterdir()) == []  # no file, no temporary left


def test_read_ply_mesh_refuses_other_layouts(tmp_path):
    v, f = _mesh()
    write_ply(tmp_path / "n.ply", v, normals=np.ones((len(v), 3)), faces=f)
    with pytest.raises(ValueError, match="expected a binary PLY mesh of double x, y, z"):
        read_ply_mesh(tmp_path / "n.ply")
    write_ply(tmp_path / "t.ply", v, faces=f)
    data = (tmp_path / "t.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(data[:-5])
    with pytest.raises(ValueError, match="bytes for 50 vertices and 80 faces"):
        read_ply_mesh(tmp_path / "t.ply")
