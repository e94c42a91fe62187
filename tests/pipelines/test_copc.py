"""COPC survey files read by xy bounds (pipelines.survey.copc), on small files written here with write_copc.

The source is a 50 000-point LAZ (point format 1, UTM 10N as a WKT, classes 2 and 6, random order) over a 200 m
square, with points exactly on the tile edges and exact duplicates; its COPC is written with a small node grid and
node size so that the octree has several levels. Every read is checked against a brute-force selection of the plain
file's points.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

copclib = pytest.importorskip("copclib")

import laspy
import pyproj

from pipelines.survey.copc import is_copc, read_bounds, write_copc

SCALE, OFFSET = 0.01, (500_000.0, 4_100_000.0, 0.0)
N_RANDOM, N_EDGE, N_DUP = 49_000, 800, 200
EDGE_X, EDGE_Y = (6650, 13325), (5000, 14001)  # raw X / Y of the interior tile edges, each held by points
UTM10N = pyproj.CRS.from_epsg(32610)


def _raw(points: np.ndarray) -> np.ndarray:
    """(n, 3) int64 raw coordinates of scaled points."""
    return np.round((points - np.asarray(OFFSET)) / SCALE).astype(np.int64)


def _rows(a: np.ndarray) -> np.ndarray:
    """The rows of a 2-D integer array in lexicographic order (a multiset, compared with array_equal)."""
    a = np.asarray(a, dtype=np.int64).reshape(len(a), -1)
    return a[np.lexsort(a.T[::-1])]


def _make_las(path, n_random=N_RANDOM, point_format=1, order="random", seed=0):
    rng = np.random.default_rng(seed)
    X = rng.integers(0, 20_001, n_random)
    Y = rng.integers(0, 20_001, n_random)
    # points exactly on the interior edges (both axes), and exact duplicates of some points
    e = N_EDGE // 4
    X = np.concatenate([X, np.repeat(EDGE_X, e), rng.integers(0, 20_001, 2 * e)])
    Y = np.concatenate([Y, rng.integers(0, 20_001, 2 * e), np.repeat(EDGE_Y, e)])
    dup = rng.choice(len(X), N_DUP, replace=False)
    X, Y = np.concatenate([X, X[dup]]), np.concatenate([Y, Y[dup]])
    n = len(X)
    Z = 1000 + (X // 40 + Y // 70) % 3000  # a function of X, Y: the duplicates share z too
    cols = {
        "X": X, "Y": Y, "Z": Z,
        "classification": np.where(rng.random(n) < 0.6, 2, 6).astype(np.uint8),
        "intensity": rng.integers(0, 65_536, n).astype(np.uint16),
        "gps_time": rng.permutation(n).astype(np.float64) * 0.25,  # unique: a point's identity across files
        "return_number": rng.integers(1, 4, n).astype(np.uint8),
        "number_of_returns": np.full(n, 3, np.uint8),
    }
    if point_format in (7, 8):
        for c in ("red", "green", "blue"):
            cols[c] = rng.integers(0, 65_536, n).astype(np.uint16)
    # the same points, stored in random or spatially sorted order
    perm = rng.permutation(n) if order == "random" else np.lexsort((Y, X))
    header = laspy.LasHeader(point_format=point_format, version="1.4")
    header.scales = [SCALE] * 3
    header.offsets = list(OFFSET)
    header.add_crs(UTM10N, keep_compatibility=False)  # a WKT VLR
    las = laspy.LasData(header)
    for name, v in cols.items():
        las[name] = v[perm]
    las.write(path)
    return laspy.read(path)


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    d = tmp_path_factory.mktemp("copc")
    plain = d / "plain.laz"
    src = _make_las(plain)
    copc_path = write_copc(plain, d / "survey.copc.laz", grid=16, max_node_points=2000)
    return {"dir": d, "plain": plain, "src": src, "copc": copc_path}


def _brute(src, lo, hi, classes=None):
    """Raw (X, Y, Z, class) rows of the plain file's points with lo <= (x, y) < hi."""
    x, y = np.asarray(src.x), np.asarray(src.y)
    m = (x >= lo[0]) & (x < hi[0]) & (y >= lo[1]) & (y < hi[1])
    if classes is not None:
        m &= np.isin(np.asarray(src.classification), classes)
    return _rows(np.stack([src.X[m], src.Y[m], src.Z[m], src.classification[m]], axis=1))


def _got(res):
    return _rows(np.column_stack([_raw(res.points), res.classes]))


def _tile_edges(src):
    """3 x 3 half-open tiles covering the file: interior edges on points' coordinates, outer ones beyond the points."""
    def scaled(raw, axis):  # the float expression laspy scales X and Y with, so edge points lie exactly on the edge
        return raw * SCALE + OFFSET[axis]

    xs = [scaled(v, 0) for v in (int(src.X.min()), *EDGE_X, int(src.X.max()) + 1)]
    ys = [scaled(v, 1) for v in (int(src.Y.min()), *EDGE_Y, int(src.Y.max()) + 1)]
    return [((xs[i], ys[j]), (xs[i + 1], ys[j + 1])) for i in range(3) for j in range(3)]


def test_written_copc_is_a_multi_level_octree_keeping_the_header(survey):
    src, out = survey["src"], laspy.read(survey["copc"])
    h, hs = out.header, src.header
    assert h.parse_crs() == UTM10N
    np.testing.assert_array_equal(h.scales, hs.scales)
    np.testing.assert_array_equal(h.offsets, hs.offsets)
    assert h.point_count == hs.point_count == len(src.points)
    assert h.point_format.id == 6  # format 1 has no COPC form: converted to 6
    # every point kept with its fields (gps_time is unique: match the points by it)
    a, b = np.argsort(src.gps_time), np.argsort(out.gps_time)
    for dim in ("X", "Y", "Z", "intensity", "classification", "return_number", "number_of_returns", "gps_time"):
        np.testing.assert_array_equal(np.asarray(src[dim])[a], np.asarray(out[dim])[b], err_msg=dim)
    np.testing.assert_allclose(h.mins, [src.x.min(), src.y.min(), src.z.min()])
    np.testing.assert_allclose(h.maxs, [src.x.max(), src.y.max(), src.z.max()])
    reader = copclib.FileReader(str(survey["copc"]))
    try:
        nodes = reader.GetAllNodes()
        assert max(n.key.d for n in nodes) >= 2  # an octree, not one root chunk
        assert max(n.point_count for n in nodes) <= max(2000, 16**3)
        assert sum(n.point_count for n in nodes) == len(src.points)
        assert reader.ValidateSpatialBounds()  # every point inside its node's cube
    finally:
        reader.Close()


def test_is_copc_reads_the_info_vlr_not_the_name(survey, tmp_path):
    assert is_copc(survey["copc"])
    assert not is_copc(survey["plain"])
    renamed = tmp_path / "survey.laz"  # a COPC under a plain .laz name
    shutil.copyfile(survey["copc"], renamed)
    assert is_copc(renamed)
    text = tmp_path / "notes.laz"
    text.write_text("not a point cloud")
    assert not is_copc(text)
    with pytest.raises(ValueError, match="missing.laz"):
        is_copc(tmp_path / "missing.laz")


def test_tiles_partition_the_file_and_match_brute_force(survey):
    src, path = survey["src"], survey["copc"]
    rows = laspy.read(path)
    keys, coords = [], []
    for lo, hi in _tile_edges(src):
        res = read_bounds(path, lo, hi)
        assert res.points.shape == (len(res.keys), 3) and res.points.dtype == np.float64
        assert res.classes.dtype == np.uint8 and res.keys.dtype == np.int64
        np.testing.assert_array_equal(_got(res), _brute(src, lo, hi))
        np.testing.assert_array_equal(rows.xyz[res.keys], res.points)  # a key is the point's row in the file
        keys.append(res.keys)
        coords.append(_raw(res.points))
    keys = np.concatenate(keys)
    assert len(keys) == len(src.points) and len(np.unique(keys)) == len(keys)  # every point once, none twice
    np.testing.assert_array_equal(_rows(np.concatenate(coords)), _rows(np.stack([src.X, src.Y, src.Z], axis=1)))


def test_tile_equals_laspys_own_query_made_half_open(survey):
    src, path = survey["src"], survey["copc"]
    lo, hi = _tile_edges(src)[4]  # the middle tile: all four edges hold points
    with laspy.CopcReader.open(path) as reader:  # laspy's query: closed bounds
        q = reader.query(bounds=laspy.copc.Bounds(np.array(lo), np.array(hi)))
    x, y = np.asarray(q.x), np.asarray(q.y)
    m = (x < hi[0]) & (y < hi[1])
    assert (~m).sum() > 0  # the closed query took points on the upper edges
    want = _rows(np.stack([q.X[m], q.Y[m], q.Z[m], q.classification[m]], axis=1))
    np.testing.assert_array_equal(_got(read_bounds(path, lo, hi)), want)


def test_halo_box_and_class_filter_match_brute_force(survey):
    src, path = survey["src"], survey["copc"]
    for lo, hi in _tile_edges(src)[::4]:
        wlo, whi = (lo[0] - 10.0, lo[1] - 10.0), (hi[0] + 10.0, hi[1] + 10.0)
        halo = read_bounds(path, wlo, whi)
        np.testing.assert_array_equal(_got(halo), _brute(src, wlo, whi))
        ground = read_bounds(path, wlo, whi, classes=(2,))
        assert len(ground.keys) > 0 and (ground.classes == 2).all()
        np.testing.assert_array_equal(_got(ground), _brute(src, wlo, whi, classes=[2]))
    both = read_bounds(path, (500_020.0, 4_100_020.0), (500_090.0, 4_100_070.0), classes=[6, 2])
    np.testing.assert_array_equal(_got(both), _brute(src, (500_020.0, 4_100_020.0), (500_090.0, 4_100_070.0)))


def test_keys_are_the_same_through_overlapping_boxes(survey):
    src, path = survey["src"], survey["copc"]
    a = read_bounds(path, (500_010.0, 4_100_010.0), (500_120.0, 4_100_150.0))
    b = read_bounds(path, (500_080.0, 4_100_060.0), (500_190.0, 4_100_190.0))
    common, ia, ib = np.intersect1d(a.keys, b.keys, return_indices=True)
    np.testing.assert_array_equal(a.points[ia], b.points[ib])
    overlap = _brute(src, (500_080.0, 4_100_060.0), (500_120.0, 4_100_150.0))
    assert len(common) == len(overlap) > 0
    np.testing.assert_array_equal(_rows(np.column_stack([_raw(a.points[ia]), a.classes[ia]])), overlap)
    assert len(np.unique(a.keys)) == len(a.keys)  # duplicated points get different keys


def test_any_source_order_and_format_7_and_default_octree(tmp_path):
    # a spatially sorted format-7 source (RGB kept), written with the default grid and node size (one root node)
    plain = tmp_path / "sorted.las"
    src = _make_las(plain, n_random=3000, point_format=7, order="sorted", seed=1)
    out = write_copc(plain, tmp_path / "sorted.copc.laz")
    assert is_copc(out)
    copc = laspy.read(out)
    assert copc.header.point_format.id == 7 and copc.header.parse_crs() == UTM10N
    a, b = np.argsort(src.gps_time), np.argsort(copc.gps_time)
    for dim in ("X", "Y", "Z", "red", "green", "blue", "classification"):
        np.testing.assert_array_equal(np.asarray(src[dim])[a], np.asarray(copc[dim])[b], err_msg=dim)
    for lo, hi in _tile_edges(src):
        np.testing.assert_array_equal(_got(read_bounds(out, lo, hi)), _brute(src, lo, hi))
    # the same source in random order, a deep octree: the same points per box
    shuffled = tmp_path / "shuffled.laz"
    src2 = _make_las(shuffled, n_random=3000, point_format=7, order="random", seed=1)
    deep = write_copc(shuffled, tmp_path / "shuffled.copc.laz", grid=4, max_node_points=50)
    lo, hi = (500_030.0, 4_100_040.0), (500_110.0, 4_100_170.0)
    np.testing.assert_array_equal(_got(read_bounds(deep, lo, hi)), _brute(src2, lo, hi))
    np.testing.assert_array_equal(_brute(src2, lo, hi), _brute(src, lo, hi))


def test_bad_input_raises_value_error_naming_what(survey, tmp_path):
    path = survey["copc"]
    with pytest.raises(ValueError, match="plain.laz.*expected a COPC"):
        read_bounds(survey["plain"], (500_000.0, 4_100_000.0), (500_100.0, 4_100_100.0))
    with pytest.raises(ValueError, match="no such file"):
        read_bounds(tmp_path / "gone.copc.laz", (0.0, 0.0), (1.0, 1.0))
    with pytest.raises(ValueError, match="lo_xy < hi_xy"):
        read_bounds(path, (500_100.0, 4_100_000.0), (500_100.0, 4_100_100.0))  # lo == hi in x
    with pytest.raises(ValueError, match="lo_xy < hi_xy"):
        read_bounds(path, (500_000.0, 4_100_200.0), (500_100.0, 4_100_100.0))  # lo > hi in y
    with pytest.raises(ValueError, match=r"shape \(2,\), got shape \(3,\)"):
        read_bounds(path, (500_000.0, 4_100_000.0, 0.0), (500_100.0, 4_100_100.0))
    with pytest.raises(ValueError, match="finite"):
        read_bounds(path, (np.nan, 4_100_000.0), (500_100.0, 4_100_100.0))
    with pytest.raises(ValueError, match="integers 0..255"):
        read_bounds(path, (500_000.0, 4_100_000.0), (500_100.0, 4_100_100.0), classes=(2, 300))
    with pytest.raises(ValueError, match="at least one"):
        read_bounds(path, (500_000.0, 4_100_000.0), (500_100.0, 4_100_100.0), classes=())
    empty = tmp_path / "empty.las"
    laspy.LasData(laspy.LasHeader(point_format=6, version="1.4")).write(empty)
    with pytest.raises(ValueError, match="empty.las.*with points"):
        write_copc(empty, tmp_path / "empty.copc.laz")
    with pytest.raises(ValueError, match="grid"):
        write_copc(survey["plain"], tmp_path / "x.copc.laz", grid=0)
