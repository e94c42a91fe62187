"""Survey I/O (adafit.data.survey): LAS/LAZ/E57 read, LAS/LAZ write, classes, bad files, memory.

Every expected value is built independently of the module under test: the synthetic files are written
with laspy/pye57 from arrays kept here, and coordinates are checked against ``X * scale + offset`` (the
LAS definition) or hand-written rotations.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

laspy = pytest.importorskip("laspy")
pye57 = pytest.importorskip("pye57")

from adafit.data import survey as S

OFFSETS = np.array([500_000.0, 5_000_000.0, 100.0])
SCALES = np.array([0.001, 0.001, 0.001])
WKT = (
    'PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563]],'
    'PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],'
    'PARAMETER["latitude_of_origin",0],PARAMETER["central_meridian",9],PARAMETER["scale_factor",0.9996],'
    'PARAMETER["false_easting",500000],PARAMETER["false_northing",0],UNIT["metre",1],AUTHORITY["EPSG","32632"]]'
)
EXTRA = [("reflectance", "f4", None), ("tag", "u1", None), ("amplitude", "i2", 0.01)]


def _values(name: str, n: int, fmt: int, rng) -> np.ndarray:
    """Known random values for a LAS dimension, inside the range its bits allow."""
    legacy = fmt < 6
    if name == "return_number":
        return rng.integers(1, 6 if legacy else 16, n)
    if name == "number_of_returns":
        return rng.integers(5 if legacy else 15, 8 if legacy else 16, n)
    if name in ("scan_direction_flag", "edge_of_flight_line", "synthetic", "key_point", "withheld", "overlap"):
        return rng.integers(0, 2, n)
    if name == "scanner_channel":
        return rng.integers(0, 4, n)
    if name == "classification":
        return rng.integers(0, 32 if legacy else 256, n)
    if name == "scan_angle_rank":
        return rng.integers(-90, 91, n)
    if name == "scan_angle":
        return rng.integers(-30_000, 30_001, n)
    if name in ("user_data", "tag"):
        return rng.integers(0, 256, n)
    if name in ("intensity", "point_source_id", "red", "green", "blue", "nir"):
        return rng.integers(0, 65_536, n)
    if name == "gps_time":
        return np.sort(rng.random(n)) * 1e6 + 3e8
    if name == "reflectance":
        return rng.normal(size=n).astype(np.float32)
    if name == "amplitude":
        return rng.integers(-32_768, 32_768, n)
    raise AssertionError(f"no test values for dimension {name!r}")


def make_las(path: Path, *, fmt: int, version: str, n: int = 3000, seed: int = 0, extra: bool = True, wkt: bool = True):
    """Write a LAS/LAZ with every dimension set; return (expected raw XYZ (n, 3) int, {dim: values})."""
    rng = np.random.default_rng(seed)
    hdr = laspy.LasHeader(point_format=fmt, version=version)
    hdr.scales, hdr.offsets = SCALES.copy(), OFFSETS.copy()
    if extra:
        hdr.add_extra_dims(
            [laspy.ExtraBytesParams(name, t, scales=None if s is None else [s], offsets=None if s is None else [0.0]) for name, t, s in EXTRA]
        )
    if wkt:
        from laspy.vlrs.known import WktCoordinateSystemVlr

        hdr.vlrs.append(WktCoordinateSystemVlr(WKT))
        if hdr.version.minor >= 4:
            hdr.global_encoding.wkt = True
    las = laspy.LasData(hdr)
    raw = np.column_stack([rng.integers(-2_000_000, 90_000_000, n) for _ in range(3)]).astype(np.int32)
    las.X, las.Y, las.Z = raw[:, 0], raw[:, 1], raw[:, 2]
    expected = {}
    for name in las.point_format.dimension_names:
        if name in ("X", "Y", "Z"):
            continue
        vals = _values(name, n, fmt, rng)
        if name in las.point_format.extra_dimension_names:
            las.points.array[name] = vals
            expected[name] = las.points.array[name].copy()
        else:
            las[name] = vals
            expected[name] = np.asarray(las[name]).copy()
        assert np.array_equal(expected[name], vals), name  # the values survived laspy's packing as given
    las.write(path)
    return raw, expected


def coords(raw: np.ndarray) -> np.ndarray:
    return raw * SCALES + OFFSETS


def vlr_signature(header) -> list:
    return [
        (v.user_id, v.record_id, bytes(v.record_data_bytes()))
        for v in header.vlrs
        if v.user_id not in ("laszip encoded", "LASF_Spec")  # laszip and extra-bytes VLRs are rebuilt by laspy
    ]


# ---------------------------------------------------------------------------------------------------------------
# LAS / LAZ round trips

CASES = [(7, "1.4", ".las"), (6, "1.4", ".laz"), (3, "1.2", ".las"), (3, "1.2", ".laz")]


@pytest.mark.parametrize(("fmt", "version", "suffix"), CASES)
def test_las_read_write_round_trip(tmp_path, fmt, version, suffix):
    src = tmp_path / f"in{suffix}"
    raw, expected = make_las(src, fmt=fmt, version=version, seed=fmt)
    cloud = S.read_las(src)
    assert cloud.format == ("laz" if suffix == ".laz" else "las")
    assert np.array_equal(cloud.points, coords(raw))
    assert set(cloud.dims) == set(expected)
    for name, vals in expected.items():
        assert cloud.dims[name].dtype == vals.dtype, name
        assert np.array_equal(cloud.dims[name], vals), name
    assert cloud.crs_wkt == WKT
    assert cloud.viewpoint is None and cloud.invalid_rows == 0
    if fmt == 7:  # 16-bit colours -> top 8 bits
        assert np.array_equal(cloud.colors, np.column_stack([expected[c] >> 8 for c in ("red", "green", "blue")]))

    rng = np.random.default_rng(5)
    index = rng.permutation(len(cloud))[: len(cloud) * 2 // 3]
    for out_suffix in (".las", ".laz"):
        out = tmp_path / f"out{out_suffix}"
        S.write_las(out, cloud, cloud.points[index], index)
        back = S.read_las(out)
        assert back.format == out_suffix[1:]
        assert np.array_equal(back.points, coords(raw)[index])
        assert set(back.dims) == set(expected)
        for name, vals in expected.items():
            assert back.dims[name].dtype == vals.dtype, name
            assert np.array_equal(back.dims[name], vals[index]), name
        h0, h1 = cloud.header, back.header
        assert h1.point_format.id == fmt and str(h1.version) == version
        assert np.array_equal(h1.scales, SCALES) and np.array_equal(h1.offsets, OFFSETS)
        assert list(h1.point_format.extra_dimension_names) == list(h0.point_format.extra_dimension_names)
        assert vlr_signature(h1) == vlr_signature(h0)
        assert h1.global_encoding.value == h0.global_encoding.value
        assert h1.point_count == len(index)
        assert back.crs_wkt == WKT


def test_write_moved_points_and_normals(tmp_path):
    src = tmp_path / "in.laz"
    raw, expected = make_las(src, fmt=7, version="1.4", n=500)
    cloud = S.read_las(src)
    index = np.arange(len(cloud))[::-1][:400]
    moved = cloud.points[index] + np.array([0.0104, -0.0026, 1.5])  # a denoising step, off the 1 mm grid
    rng = np.random.default_rng(1)
    normals = rng.normal(size=(len(index), 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    out = tmp_path / "moved.laz"
    S.write_las(out, cloud, moved, index, normals=normals)
    back = S.read_las(out)
    # the stored integers are the moved points on the file's grid: raw + (10, -3, 1500) steps
    assert np.array_equal(back.points, coords(raw[index] + np.array([10, -3, 1500])))
    for j, name in enumerate(("NormalX", "NormalY", "NormalZ")):
        assert back.dims[name].dtype == np.float32
        assert np.array_equal(back.dims[name], normals[:, j].astype(np.float32))
    for name, vals in expected.items():
        assert np.array_equal(back.dims[name], vals[index]), name
    # writing the written file again reuses its normal dims instead of adding a second set
    S.write_las(tmp_path / "again.las", back, back.points, np.arange(len(back)), normals=-normals)
    again = S.read_las(tmp_path / "again.las")
    assert list(again.header.point_format.extra_dimension_names).count("NormalX") == 1
    assert np.array_equal(again.dims["NormalZ"], (-normals[:, 2]).astype(np.float32))


def test_write_is_atomic_with_umask_permissions(tmp_path):
    src = tmp_path / "in.las"
    make_las(src, fmt=3, version="1.2", n=200)
    cloud = S.read_las(src)
    out = tmp_path / "out.las"
    out.write_bytes(b"old")
    old = os.umask(0o027)
    try:
        S.write_las(out, cloud, cloud.points, np.arange(len(cloud)))
    finally:
        os.umask(old)
    assert (out.stat().st_mode & 0o777) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.las", "out.las"]  # no temp file left
    assert len(S.read_las(out)) == 200
    # a failing write (a point the 32-bit grid cannot store) leaves the old file as it was
    before = out.read_bytes()
    far = cloud.points.copy()
    far[0, 0] = 1e12
    with pytest.raises(ValueError, match="out.las"):
        S.write_las(out, cloud, far, np.arange(len(cloud)))
    assert out.read_bytes() == before
    with pytest.raises(ValueError, match=r"index: expected rows in \[0, 200\)"):
        S.write_las(out, cloud, cloud.points[:2], np.array([0, 200]))
    with pytest.raises(ValueError, match="expected an output ending in .las or .laz"):
        S.write_las(tmp_path / "out.e57", cloud, cloud.points, np.arange(len(cloud)))


# ---------------------------------------------------------------------------------------------------------------
# E57

def _rot_z90(p):  # quaternion (cos 45, 0, 0, sin 45): x -> y
    return np.column_stack([-p[:, 1], p[:, 0], p[:, 2]])


def _rot_x180(p):  # quaternion (0, 1, 0, 0)
    return np.column_stack([p[:, 0], -p[:, 1], -p[:, 2]])


def test_e57_poses_viewpoints_and_invalid_rows(tmp_path):
    rng = np.random.default_rng(3)
    path = tmp_path / "two_scans.e57"
    scans = [
        (np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]), np.array([500_010.0, 5_000_020.0, 101.0]), _rot_z90),
        (np.array([0.0, 1.0, 0.0, 0.0]), np.array([500_031.5, 4_999_990.0, 98.0]), _rot_x180),
    ]
    expected_pts, expected_vp, expected_int, expected_rgb = [], [], [], []
    invalid_total = 0
    with pye57.E57(str(path), mode="w") as e57:
        for q, t, rot in scans:
            n = 400
            local = rng.integers(-4000, 4000, size=(n, 3)) * 0.125  # exact in float32, pye57 stores single precision
            state = np.zeros(n, dtype=np.int8)
            state[rng.choice(n, 37, replace=False)] = rng.choice([1, 2], 37)
            inten = rng.random(n).astype(np.float32)
            rgb = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
            e57.write_scan_raw(
                {
                    "cartesianX": local[:, 0], "cartesianY": local[:, 1], "cartesianZ": local[:, 2],
                    "intensity": inten, "colorRed": rgb[:, 0], "colorGreen": rgb[:, 1], "colorBlue": rgb[:, 2],
                    "cartesianInvalidState": state,
                },
                rotation=q, translation=t,
            )
            ok = state == 0
            invalid_total += int((~ok).sum())
            expected_pts.append(rot(local[ok]) + t)
            expected_vp.append(np.tile(t, (int(ok.sum()), 1)))
            expected_int.append(inten[ok])
            expected_rgb.append(rgb[ok])
    cloud = S.read_survey(path)
    assert cloud.format == "e57" and cloud.header is None
    assert cloud.invalid_rows == invalid_total == 74
    assert len(cloud) == 800 - 74
    np.testing.assert_allclose(cloud.points, np.concatenate(expected_pts), rtol=0, atol=1e-8)
    assert np.array_equal(cloud.viewpoint, np.concatenate(expected_vp))
    assert np.array_equal(cloud.dims["intensity"], np.concatenate(expected_int))
    assert np.array_equal(cloud.colors, np.concatenate(expected_rgb))

    # E57 -> LAS 1.4 point format 7, 1 mm grid, offset at the floor of the minimum, intensity and colour carried
    out = tmp_path / "from_e57.laz"
    index = np.arange(len(cloud))[::2]
    S.write_las(out, cloud, cloud.points[index], index)
    back = S.read_las(out)
    assert back.header.point_format.id == 7 and str(back.header.version) == "1.4"
    assert np.array_equal(back.header.scales, [0.001] * 3)
    assert np.array_equal(back.header.offsets, np.floor(cloud.points[index].min(axis=0)))
    np.testing.assert_allclose(back.points, cloud.points[index], rtol=0, atol=0.0005 + 1e-9)
    assert np.array_equal(back.colors, cloud.colors[index])
    assert np.array_equal(back.dims["red"], cloud.colors[index, 0].astype(np.uint16) * 257)
    expected_u16 = np.rint(cloud.dims["intensity"][index].astype(np.float64) * 65535).astype(np.uint16)
    assert np.abs(back.dims["intensity"].astype(int) - expected_u16.astype(int)).max() <= 1


def test_same_cloud_as_las_laz_e57(tmp_path):
    rng = np.random.default_rng(11)
    n = 2000
    local = rng.integers(-8000, 8000, size=(n, 3)) * 0.125  # on the 1 mm grid and exact in float32
    rgb = rng.integers(0, 256, size=(n, 3)).astype(np.uint16)
    world = local + OFFSETS
    for suffix in (".las", ".laz"):
        hdr = laspy.LasHeader(point_format=3, version="1.2")
        hdr.scales, hdr.offsets = SCALES.copy(), OFFSETS.copy()
        las = laspy.LasData(hdr)
        las.X, las.Y, las.Z = (np.rint(local / 0.001).astype(np.int32)).T
        las.red, las.green, las.blue = rgb.T
        las.write(tmp_path / f"c{suffix}")
    with pye57.E57(str(tmp_path / "c.e57"), mode="w") as e57:
        e57.write_scan_raw(
            {"cartesianX": local[:, 0], "cartesianY": local[:, 1], "cartesianZ": local[:, 2],
             "colorRed": rgb[:, 0].astype(np.uint8), "colorGreen": rgb[:, 1].astype(np.uint8), "colorBlue": rgb[:, 2].astype(np.uint8)},
            translation=OFFSETS,
        )
    clouds = {s: S.read_survey(tmp_path / f"c{s}") for s in (".las", ".laz", ".e57")}
    assert np.array_equal(clouds[".las"].points, clouds[".laz"].points)
    for c in clouds.values():
        np.testing.assert_allclose(c.points, world, rtol=0, atol=1e-8)
        assert np.array_equal(c.colors, rgb.astype(np.uint8))  # 8-bit values in the 16-bit LAS fields stay as they are


# ---------------------------------------------------------------------------------------------------------------
# classes

def test_class_filter_and_parse_classes():
    cls = np.array([2] * 5 + [7] * 3 + [18] * 2 + [6] * 4, dtype=np.uint8)
    mask, counts = S.class_filter(cls)
    assert mask.sum() == 9 and not mask[5:10].any()
    assert counts == {"kept": {2: 5, 6: 4}, "dropped": {7: 3, 18: 2}}
    mask, counts = S.class_filter(cls, (6, 7))
    assert np.array_equal(np.flatnonzero(mask), np.r_[5:8, 10:14])
    assert counts == {"kept": {6: 4, 7: 3}, "dropped": {2: 5, 18: 2}}
    with pytest.raises(ValueError, match=r"classes 9: expected classes that leave points, the file has classes \{2: 5, 6: 4, 7: 3, 18: 2\}"):
        S.class_filter(cls, (9,))
    with pytest.raises(ValueError, match="expected classes that leave points"):
        S.class_filter(np.array([7, 18, 18]))

    assert S.parse_classes("2,6") == (2, 6)
    assert S.parse_classes("ground,building") == (2, 6)
    assert S.parse_classes(" Building, ground 9 ") == (2, 6, 9)
    assert S.parse_classes("high-noise,low_noise") == (7, 18)
    assert S.parse_classes([2, "water"]) == (2, 9)
    assert S.ASPRS_CLASSES["wire_conductor"] == 14 and S.ASPRS_CLASSES["bridge_deck"] == 17
    with pytest.raises(ValueError, match=r"unknown name 'groud'.*ground \(2\)"):
        S.parse_classes("groud,6")
    with pytest.raises(ValueError, match="expected class codes 0-255"):
        S.parse_classes("300")
    with pytest.raises(ValueError, match="classes: expected"):
        S.parse_classes(" , ")


# ---------------------------------------------------------------------------------------------------------------
# bad inputs: ValueError naming the path

def test_las_header_claims_more_points_than_the_file_holds(tmp_path):
    src = tmp_path / "short.las"
    make_las(src, fmt=3, version="1.2", n=100, extra=False, wkt=False)
    data = bytearray(src.read_bytes())
    data[107:111] = (5000).to_bytes(4, "little")  # legacy point count
    src.write_bytes(data)
    with pytest.raises(ValueError, match=r"short\.las: expected 5000 point records \(header\), the file holds 100"):
        S.read_las(src)
    trunc = tmp_path / "trunc.las"
    make_las(trunc, fmt=6, version="1.4", n=100, extra=False, wkt=False)
    trunc.write_bytes(trunc.read_bytes()[: -30 * 30])  # 30 of the 30-byte records gone
    with pytest.raises(ValueError, match=r"trunc\.las: expected 100 point records \(header\), the file holds 70"):
        S.read_las(trunc)


def test_laz_header_count_beyond_any_compression(tmp_path):
    src = tmp_path / "big.laz"
    make_las(src, fmt=3, version="1.2", n=100, extra=False, wkt=False)
    data = bytearray(src.read_bytes())
    data[107:111] = (4_000_000_000).to_bytes(4, "little")
    src.write_bytes(data)
    with pytest.raises(ValueError, match=r"big\.laz: expected at most \d+ point records .* the header says 4000000000"):
        S.read_las(src)


def test_corrupt_laz_chunk(tmp_path):
    src = tmp_path / "corrupt.laz"
    make_las(src, fmt=3, version="1.2", n=120_000, extra=False, wkt=False)
    start = laspy.open(src).header.offset_to_point_data
    data = bytearray(src.read_bytes())
    mid = start + (len(data) - start) // 2
    data[mid : mid + 64] = bytes(b ^ 0xFF for b in data[mid : mid + 64])
    src.write_bytes(data)
    with pytest.raises(ValueError, match=r"corrupt\.laz: expected"):
        S.read_las(src)


def test_unreadable_point_format_zero_points_and_garbage(tmp_path):
    src = tmp_path / "fmt11.las"
    make_las(src, fmt=3, version="1.2", n=10, extra=False, wkt=False)
    data = bytearray(src.read_bytes())
    data[104] = 11
    src.write_bytes(data)
    with pytest.raises(ValueError, match=r"fmt11\.las: expected a LAS/LAZ file laspy can read"):
        S.read_las(src)

    empty = tmp_path / "empty.las"
    laspy.LasData(laspy.LasHeader(point_format=3, version="1.2")).write(empty)
    with pytest.raises(ValueError, match=r"empty\.las: expected at least one point record, the header says 0"):
        S.read_las(empty)

    junk = tmp_path / "junk.las"
    junk.write_bytes(b"not a las file" * 100)
    with pytest.raises(ValueError, match=r"junk\.las: expected a LAS/LAZ file"):
        S.read_las(junk)
    with pytest.raises(ValueError, match=r"missing\.laz: expected a readable LAS/LAZ file"):
        S.read_las(tmp_path / "missing.laz")
    with pytest.raises(ValueError, match=r"scan\.ply: expected a survey file"):
        S.read_survey(tmp_path / "scan.ply")


def test_bad_e57_files(tmp_path):
    empty = tmp_path / "noscans.e57"
    with pye57.E57(str(empty), mode="w"):
        pass
    with pytest.raises(ValueError, match=r"noscans\.e57: expected at least one scan"):
        S.read_e57(empty)
    junk = tmp_path / "junk.e57"
    junk.write_bytes(b"\x00" * 4096)
    with pytest.raises(ValueError, match=r"junk\.e57: expected an E57 file pye57 can read"):
        S.read_e57(junk)


def test_out_of_bounds_points_are_caught(tmp_path):
    """A point beyond the header's bounding box (what a corrupt chunk decodes to) raises unless allowed."""
    src = tmp_path / "bounds.las"
    make_las(src, fmt=3, version="1.2", n=50, extra=False, wkt=False)
    with laspy.open(src) as r:
        start, size = r.header.offset_to_point_data, r.header.point_format.size
    data = bytearray(src.read_bytes())
    data[start + 7 * size : start + 7 * size + 4] = (2_000_000_000).to_bytes(4, "little", signed=True)  # X of point 7
    src.write_bytes(data)
    with pytest.raises(ValueError, match=r"bounds\.las: expected x inside the header's bounds"):
        S.read_las(src)
    cloud = S.read_las(src, check_bounds=False)
    assert cloud.points[7, 0] == 2_000_000_000 * 0.001 + OFFSETS[0]


def test_small_chunks_give_the_same_cloud(tmp_path):
    src = tmp_path / "chunks.laz"
    raw, expected = make_las(src, fmt=7, version="1.4", n=5000)
    whole, parts = S.read_las(src), S.read_las(src, chunk_size=777)
    assert np.array_equal(whole.points, parts.points) and np.array_equal(parts.points, coords(raw))
    for name in expected:
        assert np.array_equal(parts.dims[name], expected[name]), name


# ---------------------------------------------------------------------------------------------------------------
# memory

MEMORY_SCRIPT = textwrap.dedent(
    """
    import json, sys, time, tracemalloc
    from adafit.data.survey import read_las

    def status(key):  # kB figures of /proc/self/status, None off Linux
        try:
            with open("/proc/self/status") as fh:
                return next(int(ln.split()[1]) * 1024 for ln in fh if ln.startswith(key + ":"))
        except (OSError, StopIteration):
            return None

    read_las(sys.argv[2])  # warm up: imports, the LAZ backend
    rss0 = status("VmRSS")
    try:  # reset the peak-RSS mark (VmHWM) to the current RSS
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        reset = True
    except OSError:
        reset = False
    tracemalloc.start()
    t = time.perf_counter()
    cloud = read_las(sys.argv[1])
    dt = time.perf_counter() - t
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    hwm = status("VmHWM")
    rss_delta = hwm - rss0 if reset and hwm is not None and rss0 is not None else None
    out = sum(a.nbytes for a in cloud.dims.values()) + cloud.points.nbytes + cloud.colors.nbytes
    print(json.dumps({"n": len(cloud), "seconds": dt, "traced_peak": peak, "rss_delta": rss_delta, "output": out}))
    """
)


def test_laz_read_peak_memory(tmp_path):
    n = 500_000
    rng = np.random.default_rng(2)
    hdr = laspy.LasHeader(point_format=3, version="1.2")
    hdr.scales, hdr.offsets = SCALES.copy(), OFFSETS.copy()
    las = laspy.LasData(hdr)
    las.X, las.Y, las.Z = (rng.integers(0, 1_000_000, size=(3, n))).astype(np.int32)
    las.intensity = rng.integers(0, 65535, n)
    las.classification = rng.integers(0, 10, n)
    las.gps_time = np.sort(rng.random(n)) * 1e5
    las.red, las.green, las.blue = rng.integers(0, 65535, size=(3, n))
    las.write(tmp_path / "big.laz")
    las.points = las.points[:100]
    las.write(tmp_path / "small.laz")
    raw_bytes = n * hdr.point_format.size  # 34 bytes a record
    env = dict(os.environ, PYTHONPATH=str(Path(S.__file__).resolve().parents[2]))
    res = subprocess.run(
        [sys.executable, "-c", MEMORY_SCRIPT, str(tmp_path / "big.laz"), str(tmp_path / "small.laz")],
        capture_output=True, text=True, env=env, timeout=120, check=True,
    )
    m = json.loads(res.stdout.strip().splitlines()[-1])
    rss = "n/a" if m["rss_delta"] is None else f"{m['rss_delta'] / raw_bytes:.2f}x"
    print(f"500k LAZ: {m['seconds']:.2f} s, traced peak {m['traced_peak'] / raw_bytes:.2f}x and peak-RSS growth {rss} "
          f"of {raw_bytes / 1e6:.1f} MB raw records (output arrays {m['output'] / raw_bytes:.2f}x)")
    assert m["n"] == n
    assert m["traced_peak"] < 4 * raw_bytes  # numpy and Python allocations
    if m["rss_delta"] is not None:  # everything, lazrs' own buffers included
        assert m["rss_delta"] < 4 * raw_bytes


# ---------------------------------------------------------------------------------------------------------------
# the shared survey files

def _lidar(name: str) -> Path:
    from adafit.data.root import data_root

    try:
        path = data_root() / "lidar" / name
    except ValueError:
        pytest.skip("no data root on this machine")
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    return path


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "count", "classes"),
    [
        ("autzen_trim.laz", 110_000, {1: 83_893, 2: 26_107}),
        ("sample_c.las", 14_408, {2: 1368, 3: 93, 4: 29, 5: 7, 6: 12_525, 11: 2, 14: 45, 31: 339}),
    ],
)
def test_shared_las_files(tmp_path, name, count, classes):
    cloud = S.read_survey(_lidar(name))
    assert len(cloud) == count and cloud.header.point_count == count
    assert S._counts(cloud.dims["classification"]) == classes
    assert cloud.colors is not None and cloud.colors.dtype == np.uint8
    h = cloud.header
    np.testing.assert_allclose(cloud.points.min(axis=0), h.mins, rtol=0, atol=float(h.scales.max()))
    np.testing.assert_allclose(cloud.points.max(axis=0), h.maxs, rtol=0, atol=float(h.scales.max()))
    if name.startswith("autzen"):
        assert cloud.format == "laz"
        assert cloud.crs_wkt is not None and "foot" in cloud.crs_wkt.lower()
        assert np.array_equal(cloud.colors[:, 0], cloud.dims["red"])  # 8-bit values in 16-bit fields
    else:
        assert cloud.format == "las" and cloud.crs_wkt is None
    mask, counts = S.class_filter(cloud.dims["classification"])
    assert mask.all() and counts["dropped"] == {}
    index = np.random.default_rng(0).permutation(count)
    for suffix in (".las", ".laz"):
        out = tmp_path / f"out{suffix}"
        S.write_las(out, cloud, cloud.points[index], index)
        back = S.read_las(out)
        assert np.array_equal(back.points, cloud.points[index])
        for dim, vals in cloud.dims.items():
            assert np.array_equal(back.dims[dim], vals[index]), dim
        assert vlr_signature(back.header) == vlr_signature(h)
        assert back.crs_wkt == cloud.crs_wkt


@pytest.mark.slow
def test_shared_e57_file(tmp_path):
    cloud = S.read_survey(_lidar("pump.e57"))
    assert len(cloud) + cloud.invalid_rows == 155_201
    assert cloud.format == "e57" and cloud.colors is not None
    assert np.array_equal(cloud.viewpoint, np.zeros_like(cloud.points))  # the pose puts the scanner at the origin
    reference = pye57.E57(str(_lidar("pump.e57"))).read_scan(0, intensity=True, colors=True, ignore_missing_fields=True)
    assert np.array_equal(cloud.points[:, 0], reference["cartesianX"])
    assert np.array_equal(cloud.dims["intensity"], reference["intensity"])
    assert np.array_equal(cloud.colors[:, 1], reference["colorGreen"])
    out = tmp_path / "pump.laz"
    S.write_las(out, cloud, cloud.points, np.arange(len(cloud)))
    back = S.read_las(out)
    assert len(back) == len(cloud)
    np.testing.assert_allclose(back.points, cloud.points, rtol=0, atol=0.0005 + 1e-9)
    assert np.array_equal(back.colors, cloud.colors)
    for dim in ("row_index", "column_index"):
        assert np.array_equal(back.dims[dim], cloud.dims[dim])


def test_wkt_in_an_evlr_is_read_and_written_back(tmp_path):
    from laspy.vlrs.known import WktCoordinateSystemVlr
    from laspy.vlrs.vlrlist import VLRList

    hdr = laspy.LasHeader(point_format=6, version="1.4")
    hdr.global_encoding.wkt = True
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = np.arange(10.0), np.arange(10.0) * 2, np.arange(10.0) * 3
    las.evlrs = VLRList([WktCoordinateSystemVlr(WKT)])
    las.write(tmp_path / "evlr.las")
    cloud = S.read_las(tmp_path / "evlr.las")
    assert cloud.crs_wkt == WKT
    S.write_las(tmp_path / "evlr_out.laz", cloud, cloud.points[::-1], np.arange(10)[::-1])
    back = S.read_las(tmp_path / "evlr_out.laz")
    assert back.crs_wkt == WKT and len(back.header.evlrs) == 1
    assert np.array_equal(back.points[:, 2], np.arange(10.0)[::-1] * 3)


def test_geotiff_crs_keys_are_stated_as_wkt_and_kept(tmp_path):
    """A LAS 1.2 file whose CRS is GeoTIFF keys (EPSG:32632, as laspy writes them for point format 3): the cloud's
    CRS is that one, as WKT (the mesh's .prj), and the keys go back out verbatim."""
    import pyproj

    hdr = laspy.LasHeader(point_format=3, version="1.2")
    hdr.add_crs(pyproj.CRS.from_epsg(32632))
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = 500_000 + np.arange(50.0), 5_400_000 + np.arange(50.0) * 2, np.arange(50.0)
    las.write(tmp_path / "keys.las")
    cloud = S.read_las(tmp_path / "keys.las")
    assert pyproj.CRS.from_wkt(cloud.crs_wkt).to_epsg() == 32632
    S.write_las(tmp_path / "keys_out.las", cloud, cloud.points, np.arange(50))
    back = laspy.read(tmp_path / "keys_out.las")
    assert [(v.user_id, v.record_id, bytes(v.record_data_bytes())) for v in back.header.vlrs] == \
        [(v.user_id, v.record_id, bytes(v.record_data_bytes())) for v in laspy.read(tmp_path / "keys.las").header.vlrs]


@pytest.mark.parametrize("fmt,version,suffix", [(3, "1.2", ".las"), (6, "1.4", ".laz")])
def test_rewrite_las_streams_what_write_las_writes(tmp_path, fmt, version, suffix):
    """Chunk by chunk through the source (chunks of 700 rows), some rows kept, moved and given normals: the file holds
    exactly what write_las writes from the whole cloud (every dimension, header, VLRs)."""
    src = tmp_path / f"src{suffix}"
    make_las(src, fmt=fmt, version=version, n=3000)
    cloud = S.read_las(src)
    rng = np.random.default_rng(3)
    keep = rng.random(len(cloud)) < 0.7
    moved = cloud.points + rng.normal(scale=0.01, size=cloud.points.shape)
    nrm = rng.normal(size=cloud.points.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    rows = np.flatnonzero(keep)
    S.write_las(tmp_path / f"whole{suffix}", cloud, moved[rows], rows, normals=nrm[rows])

    def rows_of_chunk(first, m):
        k = keep[first:first + m]
        return k, moved[first:first + m][k], nrm[first:first + m][k]

    assert S.rewrite_las(tmp_path / f"streamed{suffix}", src, rows_of_chunk, chunk_size=700) == len(rows)
    a, b = laspy.read(tmp_path / f"whole{suffix}"), laspy.read(tmp_path / f"streamed{suffix}")
    assert a.header.point_format.id == b.header.point_format.id == fmt and a.header.point_count == b.header.point_count
    assert [(v.user_id, v.record_id) for v in a.header.vlrs] == [(v.user_id, v.record_id) for v in b.header.vlrs]
    assert np.array_equal(a.points.array, b.points.array)
