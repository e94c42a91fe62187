"""Seeded fuzzing of the cloud readers: valid small PCD (ascii, binary, binary_compressed) and PLY (ascii,
binary) files, truncated at random offsets, with random bytes flipped and with header counts inflated.
``read_scan`` either returns (n, 3) float64 points or raises ``ValueError``: never another exception, never a
hang, never more than 100 MB allocated."""

from __future__ import annotations

import re
import signal
import struct
import time
import tracemalloc

import numpy as np
import pytest

from adafit.data import io
from adafit.data.pcd import write_pcd

#: Seconds of fuzzing per format (the whole file stays within a few seconds), and per call.
BUDGET_S = 0.8
CALL_LIMIT_S = 2.0
PEAK_LIMIT = 100 * 2**20


def _valid_files(tmp_path) -> dict[str, bytes]:
    import open3d as o3d

    rng = np.random.default_rng(7)
    pts = rng.normal(size=(120, 3))
    pts[3] = np.nan
    nrm = rng.normal(size=(120, 3))
    cols = rng.integers(0, 256, size=(120, 3)).astype(np.uint8)
    files = {}
    write_pcd(tmp_path / "a.pcd", pts, colors=cols, data="ascii")
    files["pcd-ascii"] = (tmp_path / "a.pcd").read_bytes()
    write_pcd(tmp_path / "b.pcd", pts, colors=cols, data="binary")
    files["pcd-binary"] = (tmp_path / "b.pcd").read_bytes()
    io.write_cloud(tmp_path / "o.pcd", pts, nrm, cols)  # the project's writer (Open3D, binary)
    files["pcd-binary-open3d"] = (tmp_path / "o.pcd").read_bytes()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    cloud.normals = o3d.utility.Vector3dVector(nrm)
    cloud.colors = o3d.utility.Vector3dVector(cols / 255.0)
    o3d.io.write_point_cloud(str(tmp_path / "c.pcd"), cloud, compressed=True)
    files["pcd-binary_compressed"] = (tmp_path / "c.pcd").read_bytes()
    assert b"DATA binary_compressed" in files["pcd-binary_compressed"]
    io.write_cloud(tmp_path / "w.ply", pts, nrm, cols)  # binary PLY, float64 vertices
    files["ply-binary"] = (tmp_path / "w.ply").read_bytes()
    o3d.io.write_point_cloud(str(tmp_path / "t.ply"), cloud, write_ascii=True)
    files["ply-ascii"] = (tmp_path / "t.ply").read_bytes()
    return files


def _header_end(blob: bytes) -> int:
    for marker in (b"end_header\n", b"DATA ascii\n", b"DATA binary\n", b"DATA binary_compressed\n"):
        i = blob.find(marker)
        if i >= 0:
            return i + len(marker)
    return min(len(blob), 400)


def _inflate(blob: bytes, rng) -> bytes:
    """Multiply one count in the header (POINTS, WIDTH, element counts, COUNT, SIZE) or a compressed size."""
    end = _header_end(blob)
    head, body = blob[:end], blob[end:]
    numbers = [m for m in re.finditer(rb"(?<=[ ])\d+(?=[\s])", head)]
    choice = rng.integers(len(numbers) + 2)
    if choice >= len(numbers) and b"binary_compressed" in head and len(body) >= 8:
        sizes = list(struct.unpack("<II", body[:8]))
        sizes[int(choice - len(numbers))] = int(rng.choice([0, 1, 2**31, 2**32 - 1, sizes[0] * 89]))
        return head + struct.pack("<II", *(s % 2**32 for s in sizes)) + body[8:]
    m = numbers[int(choice) % len(numbers)]
    factor = int(rng.choice([2, 10, 1000, 10**6, 10**9, 10**12]))
    value = str(int(m.group()) * factor + int(rng.integers(0, 3))).encode()
    return head[:m.start()] + value + head[m.end():] + body


def _mutate(blob: bytes, rng) -> bytes:
    kind = rng.integers(4)
    if kind == 0:  # truncate
        return blob[: int(rng.integers(0, len(blob)))]
    if kind == 1:  # flip a few bytes anywhere
        b = bytearray(blob)
        for i in rng.integers(0, len(b), size=int(rng.integers(1, 9))):
            b[i] ^= int(rng.integers(1, 256))
        return bytes(b)
    if kind == 2:  # flip a byte in the header
        b = bytearray(blob)
        b[int(rng.integers(0, _header_end(blob)))] ^= int(rng.integers(1, 256))
        return bytes(b)
    return _inflate(blob, rng)


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang


def _check(path, outcomes: dict, reader=io.read_scan) -> None:
    signal.setitimer(signal.ITIMER_REAL, CALL_LIMIT_S)
    try:
        scan = reader(path)
    except ValueError as exc:
        assert str(path) in str(exc), f"the message does not name the file: {exc}"
        outcomes["ValueError"] += 1
        return
    except _Hang:
        pytest.fail(f"read_scan took more than {CALL_LIMIT_S} s on {path} ({path.read_bytes()[:200]!r}...)")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    pts = scan.points
    assert isinstance(pts, np.ndarray) and pts.dtype == np.float64 and pts.ndim == 2 and pts.shape[1] == 3
    assert len(pts) > 0
    for extra in (getattr(scan, "normals", None), scan.colors):
        assert extra is None or extra.shape == pts.shape
    outcomes["read"] += 1


@pytest.mark.parametrize("kind", ["pcd-ascii", "pcd-binary", "pcd-binary-open3d", "pcd-binary_compressed", "ply-binary",
                                  "ply-ascii"])
def test_fuzz_readers(tmp_path, kind):
    blob = _valid_files(tmp_path)[kind]
    suffix = "." + kind[:3]
    target = tmp_path / f"fuzz{suffix}"
    target.write_bytes(blob)
    assert len(io.read_scan(target).points) == 120
    rng = np.random.default_rng(sum(kind.encode()))
    outcomes = {"read": 0, "ValueError": 0}
    previous = signal.signal(signal.SIGALRM, _alarm)
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        cases = 0
        while cases < 40 or (time.perf_counter() - t0 < BUDGET_S and cases < 2000):
            target.write_bytes(_mutate(blob, rng))
            tracemalloc.reset_peak()
            _check(target, outcomes)
            peak = tracemalloc.get_traced_memory()[1]
            assert peak < PEAK_LIMIT, f"{kind}: {peak / 2**20:.0f} MiB allocated for one mutated file"
            cases += 1
    finally:
        tracemalloc.stop()
        signal.signal(signal.SIGALRM, previous)
    assert outcomes["ValueError"] > 0 and cases >= 40


def test_fuzz_las(tmp_path):
    laspy = pytest.importorskip("laspy")
    survey = pytest.importorskip("adafit.data.survey")
    if not hasattr(survey, "read_las"):
        pytest.skip("adafit.data.survey.read_las is not there yet")
    header = laspy.LasHeader(point_format=3, version="1.2")
    las = laspy.LasData(header)
    rng = np.random.default_rng(11)
    xyz = rng.normal(size=(200, 3)) * 10
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    good = tmp_path / "g.las"
    las.write(str(good))
    np.testing.assert_allclose(survey.read_las(good).points, xyz, atol=1e-2)
    blob = good.read_bytes()
    target = tmp_path / "fuzz.las"
    outcomes = {"read": 0, "ValueError": 0}
    previous = signal.signal(signal.SIGALRM, _alarm)
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        cases = 0
        while cases < 40 or (time.perf_counter() - t0 < BUDGET_S and cases < 2000):
            b = bytearray(blob)
            if rng.integers(2):
                b = b[: int(rng.integers(0, len(b)))]
            else:
                for i in rng.integers(0, len(b), size=int(rng.integers(1, 9))):
                    b[i] ^= int(rng.integers(1, 256))
            target.write_bytes(bytes(b))
            tracemalloc.reset_peak()
            _check(target, outcomes, survey.read_las)
            assert tracemalloc.get_traced_memory()[1] < PEAK_LIMIT
            cases += 1
    finally:
        tracemalloc.stop()
        signal.signal(signal.SIGALRM, previous)
    assert outcomes["ValueError"] > 0 and cases >= 40
