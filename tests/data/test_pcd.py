"""PCD reading: every size in the header is checked against the file before anything is allocated (a
``binary_compressed`` bomb), truncated payloads and bad headers are one ``ValueError`` naming the file."""

from __future__ import annotations

import struct
import subprocess
import sys
import textwrap
import time
import tracemalloc

import numpy as np
import pytest

from adafit.data import pcd
from adafit.data.io import read_scan
from adafit.data.pcd import lzf_decompress, read_pcd, write_pcd


def _header(n: int, data: str, *, fields="x y z", size="4 4 4", typ="F F F", count="1 1 1", width=None) -> bytes:
    return (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {typ}\nCOUNT {count}\nWIDTH {n if width is None else width}\n"
            f"HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n").encode()


def write_bomb(path, n_points: int = 300_000_000) -> int:
    """A ~800-byte binary_compressed PCD whose header claims ``n_points`` x 12 bytes (3.6 GB by default); its
    LZF stream is valid (a literal run, then 200 maximal back-references: 52,833 bytes). Returns its size."""
    comp = bytes([31]) + b"\0" * 32 + bytes([0xE0, 255, 0]) * 200
    blob = _header(n_points, "binary_compressed") + struct.pack("<II", len(comp), n_points * 12) + comp
    path.write_bytes(blob)
    return len(blob)


def test_compressed_bomb_refused_before_allocating(tmp_path):
    bomb = tmp_path / "bomb.pcd"
    assert write_bomb(bomb) <= 1024
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(ValueError, match=r"bomb\.pcd.*LZF expands at most 88x.*3600000000"):
            pcd.read_pcd(bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 100 * 2**20, f"peak {peak / 2**20:.1f} MiB"
    assert time.perf_counter() - t0 < 2.0


def test_compressed_bomb_under_an_address_space_limit(tmp_path):
    """In a child limited to 1 GiB of address space (the claimed 3.6 GB cannot even be tried): a ValueError."""
    bomb = tmp_path / "bomb.pcd"
    write_bomb(bomb)
    code = textwrap.dedent(f"""
        import resource
        from adafit.data.io import read_scan
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))
        try:
            read_scan({str(bomb)!r})
        except ValueError as exc:
            print("ValueError", exc)
    """)
    # torch/open3d are not imported by read_scan, so 1 GiB is plenty for the interpreter and numpy
    r = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ValueError") and "bomb.pcd" in r.stdout


def test_lzf_bound_is_tight_enough_for_real_streams():
    """A stream of maximal back-references reaches 264 bytes per 3 input bytes (88x); the bound lets it through."""
    comp = bytes([0]) + b"a" + bytes([0xE0, 255, 0]) * 50
    out_len = 1 + 50 * 264
    assert out_len <= pcd.lzf_max_output(len(comp))
    assert pcd.lzf_decompress(comp, out_len) == b"a" * out_len
    with pytest.raises(ValueError, match="at most"):
        pcd.lzf_decompress(comp, pcd.lzf_max_output(len(comp)) + 1)


@pytest.mark.parametrize(("size_field", "expect"), [("usize", "uncompressed bytes"), ("csize", "compressed bytes")])
def test_compressed_sizes_checked(tmp_path, size_field, expect):
    comp = bytes([11]) + b"\0" * 12  # one point (0, 0, 0) as a literal run
    csize, usize = len(comp), 12
    if size_field == "usize":
        usize = 24
    else:
        csize = 10_000
    f = tmp_path / "c.pcd"
    f.write_bytes(_header(1, "binary_compressed") + struct.pack("<II", csize, usize) + comp)
    with pytest.raises(ValueError, match=rf"c\.pcd.*{expect}"):
        pcd.read_pcd(f)
    f.write_bytes(_header(1, "binary_compressed") + struct.pack("<II", len(comp), 12) + comp)
    np.testing.assert_array_equal(pcd.read_pcd(f).points, np.zeros((1, 3)))


def test_truncated_payloads_refused(tmp_path, rng):
    pts = rng.normal(size=(100, 3))
    for data in ("ascii", "binary"):
        f = tmp_path / f"t_{data}.pcd"
        pcd.write_pcd(f, pts, data=data)
        blob = f.read_bytes()
        f.write_bytes(blob[: len(blob) - 200])
        with pytest.raises(ValueError, match=rf"t_{data}\.pcd.*truncated"):
            pcd.read_pcd(f)
    f = tmp_path / "t_c.pcd"
    import open3d as o3d

    o3d.io.write_point_cloud(str(f), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)), compressed=True)
    np.testing.assert_allclose(pcd.read_pcd(f).points, pts, atol=1e-6)
    blob = f.read_bytes()
    f.write_bytes(blob[: len(blob) - 50])
    with pytest.raises(ValueError, match=r"t_c\.pcd"):
        pcd.read_pcd(f)


@pytest.mark.parametrize("count", ["0 1 1", "-3 1 1", "2 1 1", "1 1 4000000000", "1 1 x"])
def test_bad_count_names_the_file(tmp_path, count):
    f = tmp_path / "count.pcd"
    f.write_bytes(_header(2, "binary", count=count) + b"\0" * 24)
    with pytest.raises(ValueError, match=r"count\.pcd") as info:
        pcd.read_pcd(f)
    assert str(f) in str(info.value)


def test_huge_point_counts_refused_from_the_header(tmp_path):
    f = tmp_path / "many.pcd"
    f.write_bytes(_header(5_000_000_000, "binary") + b"\0" * 24)
    with pytest.raises(ValueError, match=r"many\.pcd.*at most"):
        pcd.read_pcd(f)
    f.write_bytes(_header(100_000_000, "binary") + b"\0" * 24)
    with pytest.raises(ValueError, match=r"many\.pcd.*1200000000 bytes.*truncated"):
        pcd.read_pcd(f)
    f.write_bytes(_header(100_000_000, "ascii") + b"1 2 3\n")
    with pytest.raises(ValueError, match=r"many\.pcd.*truncated"):
        pcd.read_pcd(f)
    f.write_bytes(_header(1, "binary", fields="x y z _", size="4 4 4 1", typ="F F F U", count="1 1 1 900000000")
                  + b"\0" * 40)
    with pytest.raises(ValueError, match=r"many\.pcd.*truncated"):
        pcd.read_pcd(f)


def test_header_values_checked(tmp_path):
    f = tmp_path / "h.pcd"
    f.write_bytes(_header(1, "binary").replace(b"VIEWPOINT 0 0 0", b"VIEWPOINT nan 0 0") + b"\0" * 12)
    cloud = pcd.read_pcd(f)  # a pose nobody measured is ignored, the points kept, and the report told
    assert cloud.header.has_default_viewpoint and cloud.header.ignored_viewpoint == "nan 0 0 1 0 0 0"
    assert read_scan(f).notes == ("the PCD VIEWPOINT (nan 0 0 1 0 0 0) is not finite: ignored",)
    f.write_bytes(b"VERSION 0.7\n" + b"#" * 100_000)
    with pytest.raises(ValueError, match=r"h\.pcd.*header"):
        pcd.read_pcd(f)
    f.write_bytes(_header(2, "ascii", fields="x y z label", size="4 4 4 1", typ="F F F U", count="1 1 1 1")
                  + b"0 0 0 7\n1 1 1 300\n")
    with pytest.raises(ValueError, match=r"h\.pcd.*'label'.*0\.\.255"):
        pcd.read_pcd(f)


def test_open3d_written_formats_read(tmp_path, rng):
    import open3d as o3d

    pts = rng.normal(size=(500, 3))
    pts[7] = np.nan
    cols = rng.integers(0, 256, size=(500, 3))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    cloud.colors = o3d.utility.Vector3dVector(cols / 255.0)
    for kw in ({"write_ascii": True}, {}, {"compressed": True}):
        f = tmp_path / "o.pcd"
        assert o3d.io.write_point_cloud(str(f), cloud, **kw)
        scan = read_scan(f)
        np.testing.assert_allclose(scan.points, pts, atol=1e-5)
        assert np.isnan(scan.points[7]).all()
        np.testing.assert_array_equal(scan.colors, cols)


def test_directory_and_fifo_are_not_regular_files(tmp_path):
    import os

    (tmp_path / "d.pcd").mkdir()
    with pytest.raises(ValueError, match="not a regular file"):
        pcd.read_pcd(tmp_path / "d.pcd")
    os.mkfifo(tmp_path / "f.pcd")
    with pytest.raises(ValueError, match="not a regular file"):
        pcd.read_pcd(tmp_path / "f.pcd")
    with pytest.raises(ValueError, match="no such file"):
        pcd.read_pcd(tmp_path / "missing.pcd")


def test_lzf_literals_and_overlapping_back_reference():
    # literal run "abc", then a back-reference of length 9 at distance 3 (overlapping: a repeated pattern)
    stream = bytes([2]) + b"abc" + bytes([7 << 5, 0, 2])
    assert lzf_decompress(stream, 12) == b"abcabcabcabc"
    # a short back-reference (length 3 at distance 1) after a literal
    assert lzf_decompress(bytes([0]) + b"x" + bytes([1 << 5, 0]), 4) == b"xxxx"
    with pytest.raises(ValueError, match="truncated"):
        lzf_decompress(bytes([2]) + b"abc", 5)
    with pytest.raises(ValueError, match="outside the data"):
        lzf_decompress(bytes([7 << 5, 0, 200]), 9)


@pytest.mark.parametrize("data", ["ascii", "binary"])
def test_pcd_round_trip_with_colours_and_nan_rows(tmp_path, rng, data):
    pts = rng.normal(size=(300, 3)).astype(np.float32).astype(np.float64)
    pts[7] = np.nan
    col = rng.integers(0, 256, size=(300, 3)).astype(np.uint8)
    write_pcd(tmp_path / "c.pcd", pts, colors=col, data=data, width=20, height=15)
    c = read_pcd(tmp_path / "c.pcd")
    assert np.array_equal(np.isnan(c.points), np.isnan(pts))
    ok = ~np.isnan(pts).any(1)
    assert np.array_equal(c.points[ok], pts[ok]) and np.array_equal(c.colors, col)
    assert c.header.organised and (c.header.width, c.header.height) == (20, 15)


def test_pcd_binary_compressed_matches_open3d(tmp_path, rng):
    """Open3D writes an LZF-compressed PCD; our reader gives the same points and colours."""
    import open3d as o3d

    pts = rng.normal(size=(5000, 3))
    pts[::50] = pts[1::50]  # repeated rows compress into back-references
    col = rng.integers(0, 256, size=(5000, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.colors = o3d.utility.Vector3dVector(col / 255.0)
    o3d.io.write_point_cloud(str(tmp_path / "z.pcd"), pcd, compressed=True)
    assert b"binary_compressed" in (tmp_path / "z.pcd").read_bytes()[:400]
    c = read_pcd(tmp_path / "z.pcd")
    assert np.allclose(c.points, pts, atol=1e-6 * np.abs(pts).max()) and np.array_equal(c.colors, col)


def test_scan_viewpoint_only_where_meaningful(tmp_path, rng):
    pts = rng.normal(size=(100, 3))
    write_pcd(tmp_path / "organised.pcd", pts, width=10, height=10)
    write_pcd(tmp_path / "flat.pcd", pts)
    write_pcd(tmp_path / "posed.pcd", pts, viewpoint=(1, 2, 3, 1, 0, 0, 0))
    assert np.array_equal(read_scan(tmp_path / "organised.pcd").viewpoint, [0, 0, 0])
    assert read_scan(tmp_path / "flat.pcd").viewpoint is None  # PCL's default pose on an unorganised cloud: unknown
    assert np.array_equal(read_scan(tmp_path / "posed.pcd").viewpoint, [1, 2, 3])
    write_pcd(tmp_path / "utm.pcd", pts + [5e5, 5e6, 0], width=10, height=10)  # organised, pose at the origin, data in UTM
    assert read_scan(tmp_path / "utm.pcd").viewpoint is None
