"""3D Tiles output (pipelines/survey/tileset.py): the GLB writer read back, the root transform against pyproj, the
tree's structure, every GLB through the Khronos glTF validator, and the tileset in a real 3D Tiles client
(3d-tiles-renderer on three.js in headless Chromium, served over loopback HTTP).

The JavaScript tools are in tools/js (``scripts/setup_js.sh`` installs them); without tools/js/node_modules or
node the validator and client tests are skipped, as the browser test is without chromium. Inputs are tiny: a wavy
heightfield in 3 x 2 tiles of 800 faces each."""

from __future__ import annotations

import functools
import json
import re
import shutil
import struct
import subprocess
import threading
import urllib.parse
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

from pipelines import report_page
from pipelines.survey import tileset as ts
from tests.pipelines.test_report_page import WINDOW, chromium, console_lines  # noqa: F401 (a fixture)

REPO = Path(__file__).resolve().parents[2]
NODE_MODULES = REPO / "tools" / "js" / "node_modules"
UTM10 = "EPSG:32610"
UTM_OFFSET = np.array([500_000.0, 4_180_000.0, 30.0])
BACKGROUND = (32, 48, 64)
# 3d-tiles-renderer 0.5.3 says this (console.warn) for every tileset of version 1.1, ours included; nothing else
LIBRARY_NOTICE = "TilesRenderer: tiles versions at 1.1 or higher have limited support"


def heightfield_tiles(nx: int = 3, ny: int = 2, size: float = 20.0, step: float = 1.0, offset=(0.0, 0.0, 0.0)):
    """A wavy surface z(x, y) cut into an nx x ny grid of ``size`` tiles, each its own (v, 3) grid of ``step``
    spacing whose border vertices coincide with the neighbours' (a welded job's tiles); {(ix, iy): (v, f)}."""
    n = round(size / step)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)  # [row (y), column (x)]
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    out = {}
    for ix in range(nx):
        for iy in range(ny):
            x, y = np.meshgrid(ix * size + np.arange(n + 1) * step, iy * size + np.arange(n + 1) * step)
            z = 2.5 * np.sin(x / 5.0) * np.cos(y / 4.0) + 0.05 * x
            out[(ix, iy)] = (np.column_stack([x.ravel(), y.ravel(), z.ravel()]) + np.asarray(offset), faces.copy())
    return out


def loaders(meshes: dict, calls: list | None = None) -> dict:
    def load(k):
        if calls is not None:
            calls.append(k)
        return meshes[k]

    return {k: functools.partial(load, k) for k in meshes}


def walk(node: dict, depth: int = 0, offset: np.ndarray | None = None, parent=None):
    """Every tile of a tileset.json tree: (tile, depth, its frame's offset from the root frame, parent tile)."""
    here = (np.zeros(3) if offset is None else offset) + (tile_translation(node) if parent is not None else 0.0)
    yield node, depth, here, parent
    for c in node.get("children", []):
        yield from walk(c, depth + 1, here, node)


def box_corners(box: list[float], offset: np.ndarray) -> np.ndarray:
    c, h = np.array(box[:3]), np.array(box[3:]).reshape(3, 3)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return offset + c + signs @ h


def inside_box(points: np.ndarray, box: list[float], offset: np.ndarray, tol: float = 1e-6) -> bool:
    c, h = np.array(box[:3]) + offset, np.array(box[3:]).reshape(3, 3)
    local = (points - c) @ np.linalg.inv(h)  # box half-axes as rows
    return bool((np.abs(local) <= 1 + tol).all())


# ---------------------------------------------------------------------------------------------------------------
# GLB


def test_glb_round_trip_and_layout():
    v, f = heightfield_tiles(1, 1, size=6.0)[(0, 0)]
    v = v - v.mean(0) + [0.123456, -0.5, 0.25]
    rng = np.random.default_rng(1)
    colors = rng.integers(0, 256, (len(v), 3), dtype=np.uint8)
    data = ts.glb_bytes(v, f, normals=ts.vertex_normals(v, f), colors=colors)
    doc, pos, faces = ts.read_glb(data)
    np.testing.assert_array_equal(pos, v.astype(np.float32))  # z-up again, exactly float32's
    np.testing.assert_array_equal(faces, f)

    magic, version, length = struct.unpack_from("<III", data)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    json_len, json_type = struct.unpack_from("<II", data, 12)
    bin_len, bin_type = struct.unpack_from("<II", data, 20 + json_len)
    assert (json_type, bin_type) == (0x4E4F534A, 0x004E4942)
    assert json_len % 4 == 0 and bin_len % 4 == 0 and 28 + json_len + bin_len == len(data)
    assert data[20 + json_len - 1: 20 + json_len] in (b" ", b"}")  # padded with spaces
    assert doc["asset"] == {"version": "2.0", "generator": "adafit-normals"}

    prim = doc["meshes"][0]["primitives"][0]
    acc = doc["accessors"]
    p = acc[prim["attributes"]["POSITION"]]
    gl = np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]).astype(np.float32)  # y-up as stored
    assert p["min"] == [float(x) for x in gl.min(0)] and p["max"] == [float(x) for x in gl.max(0)]
    assert (p["componentType"], p["type"]) == (5126, "VEC3")
    assert acc[prim["indices"]]["componentType"] == 5125 and acc[prim["indices"]]["count"] == f.size
    c = acc[prim["attributes"]["COLOR_0"]]
    assert (c["componentType"], c["normalized"], c["type"]) == (5121, True, "VEC3")
    assert doc["bufferViews"][c["bufferView"]]["byteStride"] == 4
    assert all(bv["byteOffset"] % 4 == 0 for bv in doc["bufferViews"])
    assert all(a.get("byteOffset", 0) % 4 == 0 for a in acc)
    normal = ts._accessor_array(doc, data[28 + json_len:], prim["attributes"]["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-6)
    assert normal[:, 1].min() > 0  # the heightfield's normals point up: +y in glTF
    mat = doc["materials"][prim["material"]]
    assert mat["doubleSided"] is True
    assert mat["pbrMetallicRoughness"]["metallicFactor"] == 0 and mat["pbrMetallicRoughness"]["roughnessFactor"] == 1


@pytest.mark.parametrize("case", ["empty", "no_faces", "out_of_range", "negative", "nan", "float_faces", "shape",
                                  "normals_shape", "zero_normal", "colors_range", "colors_float"])
def test_glb_rejects_bad_input(case):
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    f = np.array([[0, 1, 2]])
    kwargs = {}
    if case == "empty":
        v, f = np.zeros((0, 3)), np.zeros((0, 3), int)
    elif case == "no_faces":
        f = np.zeros((0, 3), int)
    elif case == "out_of_range":
        f = np.array([[0, 1, 3]])
    elif case == "negative":
        f = np.array([[0, 1, -1]])
    elif case == "nan":
        v[1, 2] = np.nan
    elif case == "float_faces":
        f = f.astype(float)
    elif case == "shape":
        v = v[:, :2]
    elif case == "normals_shape":
        kwargs["normals"] = np.ones((2, 3))
    elif case == "zero_normal":
        kwargs["normals"] = np.array([[0.0, 0, 1], [0, 0, 0], [0, 0, 1]])
    elif case == "colors_range":
        kwargs["colors"] = np.array([[0, 0, 0], [256, 0, 0], [0, 0, 0]])
    elif case == "colors_float":
        kwargs["colors"] = np.full((3, 3), 0.5)
    with pytest.raises(ValueError, match="expected"):
        ts.glb_bytes(v, f, **kwargs)


def test_read_glb_rejects_what_is_not_a_glb():
    with pytest.raises(ValueError, match="magic"):
        ts.read_glb(b"not a glb file at all, long enough")
    good = ts.glb_bytes(np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="length"):
        ts.read_glb(good[:-4])


def test_decimate_is_the_report_pages_vertex_clustering():
    assert ts.cluster_vertices is report_page.cluster_vertices  # reused, not copied
    v, f = heightfield_tiles(1, 1)[(0, 0)]
    dv, df = ts.decimate(v, f, 2.0)
    assert 0 < len(df) < len(f) / 3
    # each vertex left is the mean of the input's vertices in its voxel of the lattice of multiples of 2.0
    keys, inverse = np.unique(np.floor(v / 2.0).astype(int), axis=0, return_inverse=True)
    means = np.stack([np.bincount(inverse.ravel(), weights=v[:, k]) for k in range(3)], 1) / np.bincount(inverse.ravel())[:, None]
    mine = {tuple(k) for k in np.floor(dv / 2.0).astype(int)}
    assert len(mine) == len(dv)  # one vertex a voxel
    lookup = {tuple(k): m for k, m in zip(keys, means, strict=True)}
    np.testing.assert_allclose(dv, [lookup[tuple(k)] for k in np.floor(dv / 2.0).astype(int)], atol=1e-9)
    assert len(np.unique(df)) == len(dv)  # every vertex kept is used
    assert np.abs(dv - v.mean(0)).max() < np.abs(v - v.mean(0)).max() + 1e-9
    with pytest.raises(ValueError, match="voxel"):
        ts.decimate(v, f, 0.0)
    again = ts.decimate(dv, df, 2.0)  # on a fixed lattice: decimating again at the voxel changes nothing
    assert len(again[1]) == len(df)
    np.testing.assert_allclose(again[0], dv)
    with pytest.raises(ValueError, match="1 to 4"):
        ts.parent_mesh([(v, f)] * 5, 4.0)


def boundary_edges(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The edges only one face uses, (e, 2, 3) end points."""
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    u, counts = np.unique(e, axis=0, return_counts=True)
    return v[u[counts == 1]]


def test_neighbours_decimated_apart_fuse_in_their_parent():
    meshes = heightfield_tiles(2, 2, size=20.0, step=0.5)  # 40 x 40 m in four tiles sharing their cut vertices
    voxel = 1.7
    parts = [ts.decimate(*m, voxel) for m in meshes.values()]
    for pv, pf in parts:  # apart, each decimated tile has its cut as a border
        assert len(boundary_edges(pv, pf)) > 0
    v, f = ts.parent_mesh(parts, voxel)
    ends = boundary_edges(v, f)
    inner = np.all((ends[..., :2] > 2 * voxel) & (ends[..., :2] < 40 - 2 * voxel), axis=(1, 2))
    assert inner.sum() == 0, ends[inner][:5]  # merged at the same voxel, no crack is left along the cuts
    whole = ts.decimate(*ts.parent_mesh(list(meshes.values()), 0.01), voxel)  # the block welded, then decimated
    assert abs(len(f) - len(whole[1])) <= 0.02 * len(whole[1])


# ---------------------------------------------------------------------------------------------------------------
# georeference


def test_enu_transform_matches_pyproj_in_utm():
    from pyproj import Transformer

    center = np.array([512_345.0, 4_182_000.0, 35.0])
    m = ts.enu_transform(center, UTM10)
    assert m.shape == (4, 4) and np.array_equal(m[3], [0, 0, 0, 1])
    to_ecef = Transformer.from_crs(UTM10, "EPSG:4978", always_xy=True)
    rng = np.random.default_rng(0)
    d = rng.uniform(-1, 1, (200, 3))
    d *= 200.0 / np.linalg.norm(d, axis=1, keepdims=True).max(1, keepdims=True) * rng.uniform(0, 1, (200, 1))
    d = np.vstack([d, [[200.0, 0, 0], [0, -200.0, 0], [0, 0, 200.0], [141.0, 141.0, 0]]])
    mine = (m[:3, :3] @ d.T).T + m[:3, 3]
    truth = np.column_stack(to_ecef.transform(*(center + d).T))
    err = np.linalg.norm(mine - truth, axis=1)
    assert err.max() < 0.01, err.max()
    up = m[:3, 2]
    assert abs(np.linalg.norm(up) - 1) < 1e-9 and abs(up @ m[:3, 0]) < 1e-6 and abs(up @ m[:3, 1]) < 1e-6


def test_enu_transform_in_us_feet():
    from pyproj import Transformer

    center = np.array([637_500.0, 851_000.0, 400.0])  # near Autzen stadium, EPSG:2992 (Oregon Lambert, ft)
    m = ts.enu_transform(center, "EPSG:2992")
    for axis in range(3):
        step = np.linalg.norm(m[:3, :3] @ (100.0 * np.eye(3)[axis]))
        assert abs(step - 30.48) < (1e-6 if axis == 2 else 0.03), (axis, step)
    to_ecef = Transformer.from_crs("EPSG:2992", "EPSG:4978", always_xy=True)
    d = np.array([[600.0, -300.0, 0.0], [-650.0, 10.0, 0.0]])  # about 200 m away, on the centre's height
    truth = np.column_stack(to_ecef.transform(*(center + d)[:, :2].T, np.full(2, center[2] * 0.3048)))  # z in metres
    mine = (m[:3, :3] @ d.T).T + m[:3, 3]
    assert np.linalg.norm(mine - truth, axis=1).max() < 0.01


def test_enu_transform_without_or_with_a_bad_crs():
    assert ts.enu_transform([0, 0, 0], None) is None
    assert ts.enu_transform([0, 0, 0], "") is None
    with pytest.raises(ValueError, match="CRS"):
        ts.enu_transform([0, 0, 0], "not a crs")
    with pytest.raises(ValueError, match="projected"):
        ts.enu_transform([0, 0, 0], "EPSG:4326")
    with pytest.raises(ValueError, match="center"):
        ts.enu_transform([0, 0], UTM10)


# ---------------------------------------------------------------------------------------------------------------
# the tree


def check_tileset(path: Path, meshes: dict, offset=(0.0, 0.0, 0.0)) -> tuple[dict, list]:
    """The structural checks every tileset here passes; (tileset.json, [(tile, depth, frame offset, parent)])."""
    doc = json.loads(path.read_text())
    assert doc["asset"] == {"version": "1.1"}
    tiles = list(walk(doc["root"]))
    center = np.array(doc["extras"]["adafit"]["center"])
    assert doc["root"]["refine"] == "REPLACE" and doc["geometricError"] >= doc["root"]["geometricError"]
    leaves = [t for t in tiles if "children" not in t[0]]
    assert len(leaves) == len(meshes) and max(t[1] for t in tiles) >= (2 if len(meshes) > 2 else 1)
    seen = set()
    for tile, depth, frame, parent in tiles:
        uri = tile["content"]["uri"]
        assert not urllib.parse.urlsplit(uri).scheme and not uri.startswith("/")
        glb = path.parent / uri
        assert glb.is_file(), uri
        _, pos, faces = ts.read_glb(glb.read_bytes())
        assert inside_box(pos.astype(float), tile["boundingVolume"]["box"], np.zeros(3))  # content in its box
        if parent is not None:
            assert parent["geometricError"] > tile["geometricError"]
            corners = box_corners(tile["boundingVolume"]["box"], frame)
            assert inside_box(corners, parent["boundingVolume"]["box"], frame - tile_translation(tile))
        if "children" not in tile:
            assert tile["geometricError"] == 0
            ix, iy = map(int, re.fullmatch(r"tiles/leaf_c(\d+)_r(\d+)\.glb", uri).groups())
            v, f = meshes[(ix, iy)]
            np.testing.assert_array_equal(faces, f)  # full detail: every face, in order (no vertex was unused)
            off = np.asarray(offset)
            np.testing.assert_allclose(pos + frame + center - off, v - off, atol=2e-5)  # back in the CRS, to 20 µm
            seen.add((ix, iy))
        else:
            below = [t for t in tiles if is_below(t[0], tile)]
            leaf_faces = [len(ts.read_glb((path.parent / t[0]["content"]["uri"]).read_bytes())[2])
                          for t in below if "children" not in t[0]]
            assert len(faces) < sum(leaf_faces)  # fewer than it stands for
            assert len(faces) < 1.6 * max(leaf_faces), (uri, len(faces), leaf_faces)  # about one leaf's worth
            assert tile["geometricError"] > 0
    assert seen == set(meshes)
    return doc, tiles


def tile_translation(tile: dict) -> np.ndarray:
    return np.array(tile.get("transform", np.eye(4).ravel()), float).reshape(4, 4).T[:3, 3]


def is_below(t: dict, ancestor: dict) -> bool:
    return any(c is t or is_below(t, c) for c in ancestor.get("children", []))


def test_tileset_structure_for_a_3x2_grid(tmp_path):
    meshes = heightfield_tiles(3, 2)
    calls = []
    out = ts.write_tileset(tmp_path / "ts", loaders(meshes, calls), None)
    assert out == tmp_path / "ts" / "tileset.json"
    assert sorted(calls) == sorted(meshes)  # every leaf loaded once
    doc, tiles = check_tileset(out, meshes)
    assert "transform" not in doc["root"]  # no CRS: local coordinates
    depth = max(t[1] for t in tiles)
    assert depth == 2 and len([t for t in tiles if t[1] == 1]) == 2  # 3 x 2 -> 2 x 1 -> 1
    center = doc["extras"]["adafit"]["center"]
    v_all = np.concatenate([m[0] for m in meshes.values()])
    assert center[:2] == pytest.approx([30.0, 20.0]) and center[2] == pytest.approx(v_all[:, 2].mean())
    errors = sorted({t[0]["geometricError"] for t in tiles})
    assert errors[0] == 0 and errors[2] == pytest.approx(2 * errors[1])  # the voxel doubles per level
    assert sorted(p.name for p in (tmp_path / "ts" / "tiles").iterdir()) == sorted(
        Path(t[0]["content"]["uri"]).name for t in tiles)  # no temporary files left


def test_one_tile_still_has_two_levels(tmp_path):
    meshes = heightfield_tiles(1, 1)
    out = ts.write_tileset(tmp_path, loaders(meshes), "", leaf_faces_hint=400)
    doc, tiles = check_tileset(out, meshes)
    assert [t[1] for t in tiles] == [0, 1]
    root_faces = len(ts.read_glb((tmp_path / doc["root"]["content"]["uri"]).read_bytes())[2])
    assert 0 < root_faces < 800


def test_tileset_on_the_globe(tmp_path):
    from pyproj import Transformer

    meshes = heightfield_tiles(3, 2, offset=UTM_OFFSET)
    out = ts.write_tileset(tmp_path, loaders(meshes), UTM10)
    doc, tiles = check_tileset(out, meshes, offset=UTM_OFFSET)
    center = np.array(doc["extras"]["adafit"]["center"])
    m = np.array(doc["root"]["transform"]).reshape(4, 4).T  # column-major
    np.testing.assert_allclose(m, ts.enu_transform(center, UTM10), rtol=0, atol=1e-9)
    to_ecef = Transformer.from_crs(UTM10, "EPSG:4978", always_xy=True)
    for tile, _, frame, _ in tiles:  # every leaf's first vertex lands where pyproj puts it
        if "children" not in tile:
            _, pos, _ = ts.read_glb((tmp_path / tile["content"]["uri"]).read_bytes())
            local = pos[0].astype(float) + frame
            ecef = m[:3, :3] @ local + m[:3, 3]
            assert np.linalg.norm(ecef - to_ecef.transform(*(center + local))) < 0.01


def test_write_tileset_rejects_bad_input_before_writing(tmp_path):
    meshes = heightfield_tiles(1, 1)
    with pytest.raises(ValueError, match="CRS"):
        ts.write_tileset(tmp_path / "a", loaders(meshes), "no such crs")
    assert not (tmp_path / "a").exists()
    with pytest.raises(ValueError, match="non-empty"):
        ts.write_tileset(tmp_path / "b", {}, None)
    with pytest.raises(ValueError, match="column, row"):
        ts.write_tileset(tmp_path / "c", {"x": lambda: meshes[(0, 0)]}, None)
    with pytest.raises(ValueError, match="leaf \\(0, 0\\)"):
        ts.write_tileset(tmp_path / "d", {(0, 0): lambda: (np.full((3, 3), np.nan), [[0, 1, 2]])}, None)
    with pytest.raises(ValueError, match="leaf_faces_hint"):
        ts.write_tileset(tmp_path / "e", loaders(meshes), None, leaf_faces_hint=0)
    with pytest.raises(ValueError, match="with faces"):
        ts.write_tileset(tmp_path / "f", {(0, 0): lambda: (np.zeros((0, 3)), np.zeros((0, 3), int))}, None)


# ---------------------------------------------------------------------------------------------------------------
# the JavaScript tools


def need_js():
    if shutil.which("node") is None or not (NODE_MODULES / "gltf-validator").is_dir():
        pytest.skip("no node or no tools/js/node_modules (scripts/setup_js.sh installs them)")


VALIDATE_JS = """
const fs = require('fs');
const path = require('path');
const validator = require(path.join(process.argv[2], 'gltf-validator'));
(async () => {
  const out = {};
  for (const file of process.argv.slice(3)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {uri: file, maxIssues: 50});
    out[path.basename(file)] = {errors: report.issues.numErrors, warnings: report.issues.numWarnings,
                                messages: report.issues.messages.map(m => `${m.severity} ${m.code} ${m.pointer || ''}: ${m.message}`)};
  }
  console.log(JSON.stringify(out));
})().catch(e => { console.error(e); process.exit(1); });
"""


def test_every_glb_passes_the_khronos_validator(tmp_path):
    need_js()
    meshes = heightfield_tiles(3, 2, offset=UTM_OFFSET)
    folder = tmp_path / "ts"
    ts.write_tileset(folder, loaders(meshes), UTM10)
    extra = tmp_path / "colours.glb"  # the optional attributes too
    v, f = heightfield_tiles(1, 1, size=4.0)[(0, 0)]
    extra.write_bytes(ts.glb_bytes(v - v.mean(0), f, normals=ts.vertex_normals(v, f),
                                   colors=np.full((len(v), 4), 200, np.uint8)))
    script = tmp_path / "validate.js"
    script.write_text(VALIDATE_JS)
    files = sorted((folder / "tiles").glob("*.glb")) + [extra]
    assert len(files) == 6 + 2 + 1 + 1
    run = subprocess.run(["node", str(script), str(NODE_MODULES), *map(str, files)], capture_output=True, text=True,
                         timeout=60, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    reports = json.loads(run.stdout)
    assert len(reports) == len(files)
    for name, r in reports.items():
        assert r["errors"] == 0, (name, f"{r['warnings']} warnings", r["messages"])
    warnings = {name: r["messages"] for name, r in reports.items() if r["warnings"]}
    assert not warnings, f"{sum(r['warnings'] for r in reports.values())} warnings: {warnings}"


PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>3D Tiles client test</title><link rel="icon" href="data:,">
<style>html, body { margin: 0; height: 100%; overflow: hidden; background: rgb(BG); }</style>
<script type="importmap">
{"imports": {"three": "/node_modules/three/build/three.module.js",
             "three/": "/node_modules/three/",
             "three/addons/": "/node_modules/three/examples/jsm/",
             "3d-tiles-renderer": "/node_modules/3d-tiles-renderer/build/index.js"}}
</script></head>
<body data-state="loading">
<script type="module">
import * as THREE from 'three';
import { TilesRenderer } from '3d-tiles-renderer';

const body = document.body;
function fail(message) {
  if (body.dataset.state !== 'error') { body.dataset.state = 'error'; body.dataset.error = String(message).slice(0, 300); }
  console.error(String(message));
}
window.addEventListener('error', e => fail(e.message));
window.addEventListener('unhandledrejection', e => fail(e.reason && (e.reason.stack || e.reason)));

try {
  const renderer = new THREE.WebGLRenderer({ antialias: false });
  renderer.setPixelRatio(1);
  renderer.setSize(innerWidth, innerHeight);
  renderer.setClearColor(new THREE.Color('rgb(BG)'));
  body.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.add(new THREE.HemisphereLight(0xffffff, 0x202020, 0.5));
  const sun = new THREE.DirectionalLight(0xffffff, 2.0);  // low, from the south-west: the waves shade
  sun.position.set(-2, -1, 1.2);
  scene.add(sun);
  const camera = new THREE.PerspectiveCamera(50, innerWidth / innerHeight, 0.1, 1e6);
  camera.up.set(0, 0, 1);

  const url = new URL('tileset.json', location.href).href;  // absolute: the renderer takes a bare name's folder as 'tileset.json/'
  const doc = await (await fetch(url)).json();
  const tiles = new TilesRenderer(url);
  if (doc.root.transform) {
    // On the globe: the group takes the inverse of the root's frame made rigid (east, north, up at the centre and
    // the centre's ECEF place), so the world is the block's frame, z up, near the origin. Not the root transform's
    // own inverse: that scales x and y by the projection's k but not z, and the renderer warns that a group of
    // non-uniform scale skews its screen-space error.
    const root = new THREE.Matrix4().fromArray(doc.root.transform);
    const ex = new THREE.Vector3(), ey = new THREE.Vector3(), ez = new THREE.Vector3();
    root.extractBasis(ex, ey, ez);
    ez.normalize();
    ey.crossVectors(ez, ex).normalize();
    ex.crossVectors(ey, ez);
    const frame = new THREE.Matrix4().makeBasis(ex, ey, ez).setPosition(new THREE.Vector3().setFromMatrixPosition(root));
    frame.invert().decompose(tiles.group.position, tiles.group.quaternion, tiles.group.scale);
  }
  scene.add(tiles.group);
  tiles.setCamera(camera);
  tiles.setResolutionFromRenderer(camera, renderer);
  let models = 0, loadsEnded = 0, framed = false, frames = 0;
  tiles.addEventListener('load-model', () => { models++; body.dataset.models = models; });
  tiles.addEventListener('tiles-load-end', () => { loadsEnded++; });
  tiles.addEventListener('load-error', e => fail(`load-error ${e.url}: ${e.error}`));
  const sphere = new THREE.Sphere();
  function frame() {
    if (body.dataset.state === 'error') return;
    try {
      if (!framed && tiles.getBoundingSphere(sphere)) {
        tiles.group.updateMatrixWorld(true);
        sphere.applyMatrix4(tiles.group.matrixWorld);
        const dir = new THREE.Vector3(0.25, -1.0, 0.9).normalize();
        camera.position.copy(sphere.center).addScaledVector(dir, sphere.radius * 2.0);
        camera.lookAt(sphere.center);
        camera.near = sphere.radius / 50;
        camera.far = sphere.radius * 20;
        camera.updateProjectionMatrix();
        body.dataset.sphere = [sphere.center.x, sphere.center.y, sphere.center.z, sphere.radius].map(x => x.toFixed(3)).join(' ');
        framed = true;
      }
      camera.updateMatrixWorld();
      tiles.update();
      renderer.render(scene, camera);
      if (framed && models > 0 && loadsEnded > 0) frames++;
      if (frames === 10 && body.dataset.state === 'loading') {
        const shown = [...tiles.visibleTiles].map(t => t.content && t.content.uri).filter(Boolean);
        body.dataset.visible = shown.map(u => u.split('/').pop()).sort().join(' ');
        body.dataset.state = 'ready';
        body.dataset.readyAt = performance.now().toFixed(0);
        return;  // no more frames: the page goes idle and the virtual-time budget runs out at once
      }
    } catch (e) { fail(e.stack || e); return; }
    setTimeout(frame, 16);
  }
  // A timer, not requestAnimationFrame: under --virtual-time-budget a page waiting on frames alone is idle and its
  // virtual time leaps to the budget's end; a 16 ms timer moves it on a frame at a time (the renderer's own
  // queues still run on requestAnimationFrame).
  setTimeout(frame, 16);
} catch (e) { fail(e.stack || e); }
</script></body></html>
"""


class _Handler(SimpleHTTPRequestHandler):
    """The tileset folder at /, tools/js/node_modules at /node_modules/; every request noted."""

    requests: list

    def translate_path(self, path):
        rel = urllib.parse.unquote(urllib.parse.urlsplit(path).path)
        if rel.startswith("/node_modules/"):
            return str(NODE_MODULES / rel[len("/node_modules/"):])
        return super().translate_path(path)

    def log_message(self, fmt, *args):
        pass

    def log_request(self, code="-", size="-"):
        self.requests.append((self.path, int(code) if str(code).isdigit() else code))


def serve(folder: Path):
    log: list = []
    handler = type("Handler", (_Handler,), {"requests": log})
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(handler, directory=str(folder)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    return server, log


def browse_url(exe: str, url: str, profile: Path, shot: Path) -> tuple[str, str]:
    """test_report_page.browse for an http URL: Chromium headless, SwiftShader WebGL, every name unresolvable but
    127.0.0.1 (``MAP *`` catches IP literals too: the page would not load) and a dead proxy, which Chromium never
    uses for loopback; (DOM after the virtual-time budget, stderr with the console)."""
    args = [exe, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--disable-gpu-sandbox", f"--window-size={WINDOW[0]},{WINDOW[1]}", "--hide-scrollbars",
            "--force-device-scale-factor=1", "--virtual-time-budget=60000", "--enable-logging=stderr", "--v=0",
            "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1", "--proxy-server=127.0.0.1:9", "--no-first-run",
            f"--user-data-dir={profile}", "--dump-dom", f"--screenshot={shot}", url]
    run = subprocess.run(args, check=False, capture_output=True, text=True, timeout=120)
    shutil.rmtree(profile, ignore_errors=True)
    assert "<html" in run.stdout, run.stderr[-2000:]
    return run.stdout, run.stderr


def open_in_client(exe: str, folder: Path, page: str, shot: Path) -> tuple[str, str, list]:
    """``page`` (:data:`PAGE` or a variant) written as ``folder/index.html`` and opened over HTTP with the tileset
    beside it: (DOM, stderr with the console, the requests served)."""
    (folder / "index.html").write_text(page.replace("BG", ", ".join(map(str, BACKGROUND))))
    server, log = serve(folder)
    try:
        dom, err = browse_url(exe, f"http://127.0.0.1:{server.server_address[1]}/index.html",
                              shot.parent / ".chromium", shot)
    finally:
        server.shutdown()
        server.server_close()
    return dom, err, log


@pytest.mark.parametrize("crs", [None, UTM10], ids=["local", "on_the_globe"])
def test_tileset_in_a_3d_tiles_client(chromium, tmp_path, crs):  # noqa: F811 (the fixture)
    from PIL import Image

    if not (NODE_MODULES / "3d-tiles-renderer").is_dir() or not (NODE_MODULES / "three").is_dir():
        pytest.skip("no tools/js/node_modules (scripts/setup_js.sh installs 3d-tiles-renderer and three)")
    meshes = heightfield_tiles(3, 2, offset=UTM_OFFSET if crs else (0.0, 0.0, 0.0))
    folder = tmp_path / "site"
    ts.write_tileset(folder, loaders(meshes), crs)
    shot = tmp_path / "shot.png"
    dom, err, log = open_in_client(chromium, folder, PAGE, shot)
    state = re.findall(r'data-(state|error|models|visible|sphere)="([^"]*)"', dom)
    assert 'data-state="ready"' in dom, (state, log, err[-3000:])
    lines = [ln for ln in console_lines(err) if LIBRARY_NOTICE not in ln]
    assert lines == [], lines
    assert [r for r in log if r[1] not in (200, 304)] == [], log  # 304: the renderer fetches tileset.json again
    fetched = {urllib.parse.urlsplit(p).path for p, _ in log}
    assert "/tileset.json" in fetched and any(p.startswith("/tiles/leaf_") for p in fetched), sorted(fetched)
    attrs = dict(state)
    leaves = sorted(Path(ts.leaf_uri(*k)).name for k in meshes)
    assert int(attrs["models"]) >= len(leaves) and attrs["visible"].split() == leaves, attrs  # refined to full detail
    # the root's bounding sphere around the origin: the block's centre (on the globe: brought back from ECEF)
    sx, sy, sz, radius = map(float, attrs["sphere"].split())
    assert abs(sx) < 0.5 and abs(sy) < 0.5 and abs(sz) < 3 and 30 < radius < 40, attrs  # 60 x 40 m: 36 m

    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[:2] == (WINDOW[1], WINDOW[0])
    mesh = np.abs(img - np.array(BACKGROUND)).max(2) > 25
    share = mesh.mean()
    assert 0.05 < share < 0.95, share
    lum = img[mesh] @ np.array([0.299, 0.587, 0.114])
    p5, p95 = np.percentile(lum, [5, 95])
    assert p95 - p5 > 20, (p5, p95)  # shaded: the waves face the light at different angles
    xs = np.nonzero(mesh)[1]
    assert abs((xs.min() + xs.max()) / 2 - WINDOW[0] / 2) < 0.2 * WINDOW[0], (xs.min(), xs.max())
