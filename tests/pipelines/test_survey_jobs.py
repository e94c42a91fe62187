"""Survey files through the jobs: LAS/LAZ/E57 in, mesh + .prj and LAS/LAZ out, classes, bad files.

The LAS files are built here with laspy from arrays kept here, and the outputs are read back with laspy, so the
expected values do not come from the code under test.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

laspy = pytest.importorskip("laspy")
pye57 = pytest.importorskip("pye57")

from pipelines.denoise.cli import main as denoise_main
from pipelines.reconstruct.cli import main as reconstruct_main

OFFSETS = np.array([500_000.0, 5_000_000.0, 100.0])
SCALES = np.array([0.001, 0.001, 0.001])
WKT = ('PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563]],'
       'PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],'
       'PARAMETER["central_meridian",9],PARAMETER["scale_factor",0.9996],PARAMETER["false_easting",500000],'
       'UNIT["metre",1],AUTHORITY["EPSG","32632"]]')
FAST = ["--normals", "pca", "--k", "16", "--quiet", "--no-cache"]
RECON = [*FAST, "--set", "poisson.depth=6", "eval.samples=20000"]
N_DUPLICATES = 5


def tile(seed: int = 0):
    """An airborne-like tile: 24 x 24 m of ground (class 2) with a 3 m high flat-roofed building (6), a few vegetation
    points (5), low noise (7) below the ground and high noise (18) above; (n, 3) coordinates and classes."""
    rng = np.random.default_rng(seed)
    g = np.mgrid[0:24:0.4, 0:24:0.4].reshape(2, -1).T + rng.uniform(-0.05, 0.05, (3600, 2))
    roof = (np.abs(g[:, 0] - 12) < 4) & (np.abs(g[:, 1] - 12) < 4)
    z = np.where(roof, 3.0, 0.02 * g[:, 0]) + rng.normal(0, 0.01, len(g))
    pts = np.column_stack([g, z])
    cls = np.where(roof, 6, 2)
    veg = (g[:, 0] < 3) & (g[:, 1] < 3) & ~roof
    cls[veg] = 5
    low = np.column_stack([rng.uniform(2, 22, (6, 2)), rng.uniform(-8, -6, 6)])
    high = np.column_stack([rng.uniform(2, 22, (4, 2)), rng.uniform(30, 40, 4)])
    pts = np.concatenate([pts, low, high])
    cls = np.concatenate([cls, np.full(6, 7), np.full(4, 18)])
    return pts, cls.astype(np.uint8)


def make_las(path, *, version="1.4", fmt=6, seed=0):
    """Write the tile as LAS/LAZ with known dims (every row a unique GPS time), a WKT VLR and exact duplicates of a
    few rows; returns the laspy record as written (read back)."""
    pts, cls = tile(seed)
    rng = np.random.default_rng(seed + 1)
    dup = rng.choice(len(pts) - 10, N_DUPLICATES, replace=False)
    pts, cls = np.concatenate([pts, pts[dup]]), np.concatenate([cls, cls[dup]])
    n = len(pts)
    hdr = laspy.LasHeader(point_format=fmt, version=version)
    hdr.scales, hdr.offsets = SCALES.copy(), OFFSETS.copy()
    hdr.add_extra_dims([laspy.ExtraBytesParams("reflectance", "f4")])
    from laspy.vlrs.known import WktCoordinateSystemVlr

    hdr.vlrs.append(WktCoordinateSystemVlr(WKT))
    if hdr.version.minor >= 4:
        hdr.global_encoding.wkt = True
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = (pts + OFFSETS).T
    las.classification = cls
    las.intensity = rng.integers(0, 65_536, n)
    las.gps_time = 3e8 + np.arange(n) * 0.5 + rng.random(n) * 0.1  # unique: a key back to the input row
    las.return_number = rng.integers(1, 3, n)
    las.number_of_returns = np.full(n, 3)
    las.point_source_id = rng.integers(0, 100, n)
    las.user_data = rng.integers(0, 256, n)
    las.points.array["reflectance"] = rng.normal(size=n).astype(np.float32)
    las.write(path)
    return laspy.read(path)


def vlrs(header):
    return [(v.user_id, v.record_id, bytes(v.record_data_bytes())) for v in header.vlrs
            if v.user_id not in ("laszip encoded", "LASF_Spec")]


def rows_by_gps(src, out):
    """The input row of each output point, found by its unique GPS time."""
    order = np.argsort(src.gps_time)
    pos = np.searchsorted(src.gps_time[order], out.gps_time)
    rows = order[np.clip(pos, 0, len(order) - 1)]
    assert np.array_equal(np.asarray(src.gps_time)[rows], np.asarray(out.gps_time))
    return rows


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.fixture
def las_tile(tmp_path):
    path = tmp_path / "tile.las"
    return path, make_las(path)


def test_reconstruct_cli_writes_mesh_and_prj(tmp_path, las_tile, capsys):
    path, src = las_tile
    out = tmp_path / "run"
    assert reconstruct_main(["--shape", str(path), "--out", str(out), *RECON]) == 0, capsys.readouterr().err
    assert (out / "mesh.ply").is_file() and (out / "mesh.prj").read_text() == WKT + "\n"
    rep = json.loads((out / "report.json").read_text())
    cls = np.asarray(src.classification)
    assert rep["classes"] == {"kept": {str(c): int((cls == c).sum()) for c in (2, 5, 6)},
                              "dropped": {"7": 6, "18": 4}}
    assert rep["orientation"]["method"] == "up"  # a LAS tile much wider than high
    assert rep["survey"]["crs"]["name"] == "WGS 84 / UTM zone 32N" and rep["survey"]["point_format"] == 6
    assert rep["cleaning"]["removed"]["duplicates"] == N_DUPLICATES
    assert rep["invented_area"] < 0.01 and rep["data_coverage"] > 0.95
    import trimesh

    v = trimesh.load(out / "mesh.ply", process=False).vertices  # float64, the file's coordinates
    assert np.abs(v[:, :2].mean(0) - (OFFSETS[:2] + 12)).max() < 2
    assert "WGS 84 / UTM zone 32N" in (out / "report.md").read_text()


def test_denoise_cli_writes_las_with_every_dim(tmp_path, las_tile, capsys):
    path, src = las_tile
    out = tmp_path / "dn"
    assert denoise_main(["--shape", str(path), "--out", str(out), *FAST]) == 0, capsys.readouterr().err
    assert not (out / "denoised.ply").exists()
    back = laspy.read(out / "denoised.las")
    h0, h1 = src.header, back.header
    assert h1.point_format.id == h0.point_format.id and str(h1.version) == str(h0.version)
    assert np.array_equal(h1.scales, h0.scales) and np.array_equal(h1.offsets, h0.offsets)
    assert vlrs(h1) == vlrs(h0)
    rows = rows_by_gps(src, back)
    for dim in ("classification", "intensity", "gps_time", "return_number", "point_source_id", "user_data", "reflectance"):
        assert np.array_equal(np.asarray(back[dim]), np.asarray(src[dim])[rows]), dim
    assert not np.isin(np.asarray(back.classification), [7, 18]).any()
    n = np.column_stack([back["NormalX"], back["NormalY"], back["NormalZ"]])
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    ground = np.asarray(back.classification) == 2
    assert (n[ground, 2] > 0).mean() > 0.99  # oriented up
    moved = np.linalg.norm(np.column_stack([back.x, back.y, back.z]) - np.column_stack([src.x, src.y, src.z])[rows], axis=1)
    assert moved.max() < 0.5  # denoised in place, in the file's coordinates


def test_denoise_api_index_names_the_input_rows(tmp_path):
    from pipelines import denoise

    path = tmp_path / "tile.laz"
    src = make_las(path, version="1.2", fmt=3, seed=3)
    res = denoise.run(path, cache=False, normals={"method": "pca", "k": 16}, input={"classes": [2, 6]})
    run_dir = denoise.write_outputs(res, tmp_path / "dn", inputs=(path,))
    back = laspy.read(run_dir / "denoised.laz")
    assert back.header.point_format.id == 3
    for dim in ("classification", "intensity", "gps_time"):
        assert np.array_equal(np.asarray(back[dim]), np.asarray(src[dim])[res.index]), dim
    assert set(np.unique(back.classification)) == {2, 6}
    assert res.report.classes["dropped"] == {5: int((src.classification == 5).sum()), 7: 6, 18: 4}


def test_estimate_las_round_trips_every_kept_point_and_dim(tmp_path, las_tile, capsys):
    """The no-denoise route: LAS -> clean -> LAS, points not moved; every kept row as stored, normals added."""
    from adafit.estimate import main as estimate_main

    path, src = las_tile
    out = tmp_path / "tile_normals.las"
    assert estimate_main([str(path), "--out", str(out), "--method", "pca", "--k", "16", "--quiet"]) == 0, \
        capsys.readouterr().err
    back = laspy.read(out)
    assert vlrs(back.header) == vlrs(src.header) and back.header.point_format.id == 6
    rows = rows_by_gps(src, back)
    assert len(np.unique(rows)) == len(rows) and len(rows) >= len(src.points) - N_DUPLICATES - 10
    for axis in ("X", "Y", "Z"):  # the stored integers, exactly
        assert np.array_equal(np.asarray(back[axis]), np.asarray(src[axis])[rows]), axis
    for dim in src.point_format.dimension_names:
        assert np.array_equal(np.asarray(back[dim]), np.asarray(src[dim])[rows]), dim
    assert {"NormalX", "NormalY", "NormalZ"} <= set(back.point_format.extra_dimension_names)
    assert not set(np.asarray(back.classification).tolist()) & {7, 18}  # noise classes dropped by default
    assert len(rows) == len(src.points) - 10 - N_DUPLICATES  # the 10 noise points and the duplicates, nothing else
    xyz = tmp_path / "c.xyz"
    np.savetxt(xyz, tile()[0])
    assert estimate_main([str(xyz), "--out", str(tmp_path / "x.las"), "--quiet"]) == 2  # LAS out needs a survey input
    assert "a LAS/LAZ output keeps a survey file's dimensions" in one_error_line(capsys)
    assert not (tmp_path / "x.las").exists()


def test_class_filter_counts_and_rows(las_tile):
    from pipelines import reconstruct

    path, src = las_tile
    cls = np.asarray(src.classification)
    res = reconstruct.run(path, cache=False, normals={"method": "pca", "k": 16}, poisson={"depth": 6},
                          eval={"samples": 20000}, input={"classes": "ground,building"})
    assert res.report.classes == {"kept": {2: int((cls == 2).sum()), 6: int((cls == 6).sum())},
                                  "dropped": {5: int((cls == 5).sum()), 7: 6, 18: 4}}
    assert set(np.unique(cls[res.index])) == {2, 6}
    assert np.allclose(res.points, np.column_stack([src.x, src.y, src.z])[res.index])  # not denoised: clean
    duplicates = int(np.isin(cls[-N_DUPLICATES:], [2, 6]).sum())  # the last rows repeat earlier ones
    assert res.report.points == len(res.index) == int(np.isin(cls, [2, 6]).sum()) - duplicates


def _header_more_points(tmp_path):
    path = tmp_path / "short.las"
    make_las(path, version="1.2", fmt=3)
    data = bytearray(path.read_bytes())
    data[107:111] = (50_000).to_bytes(4, "little")  # the legacy point count
    path.write_bytes(data)
    return path


def _corrupt_laz(tmp_path):
    path = tmp_path / "corrupt.laz"
    rng = np.random.default_rng(0)
    hdr = laspy.LasHeader(point_format=3, version="1.2")
    hdr.scales, hdr.offsets = SCALES.copy(), OFFSETS.copy()
    las = laspy.LasData(hdr)
    las.X, las.Y, las.Z = rng.integers(0, 2_000_000, (3, 120_000)).astype(np.int32)
    las.write(path)
    start = laspy.open(path).header.offset_to_point_data
    data = bytearray(path.read_bytes())
    mid = start + (len(data) - start) // 2
    data[mid:mid + 64] = bytes(b ^ 0xFF for b in data[mid:mid + 64])
    path.write_bytes(data)
    return path


def _e57_no_scans(tmp_path):
    path = tmp_path / "noscans.e57"
    with pye57.E57(str(path), mode="w"):
        pass
    return path


@pytest.mark.parametrize(
    ("make", "extra", "msg"),
    [
        (_header_more_points, [], "expected 50000 point records (header)"),
        (_corrupt_laz, [], "corrupt.laz: expected"),
        (_e57_no_scans, [], "noscans.e57: expected at least one scan"),
        ("tile", ["--classes", "groud,6"], "--classes (setting input.classes): expected a class name or code, got unknown name 'groud'"),
        ("tile", ["--classes", "water"], "--classes (setting input.classes): expected classes that leave points"),
        ("tile", ["--set", "input.classes=17"], "setting input.classes: expected classes that leave points"),
    ],
)
@pytest.mark.parametrize("job", ["reconstruct", "denoise"])
def test_bad_survey_inputs_one_error_line_nothing_written(tmp_path, capsys, make, extra, msg, job):
    if make == "tile":
        path = tmp_path / "tile.las"
        make_las(path)
    else:
        path = make(tmp_path)
    out = tmp_path / "out"
    main = reconstruct_main if job == "reconstruct" else denoise_main
    args = RECON if job == "reconstruct" else FAST
    assert main(["--shape", str(path), "--out", str(out), *args, *extra]) == 2
    line = one_error_line(capsys)
    assert msg in line, line
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # nothing beside the input either


def test_classes_on_an_unclassified_input_is_refused(tmp_path, capsys):
    cloud = tmp_path / "c.xyz"
    np.savetxt(cloud, tile()[0])
    assert reconstruct_main(["--shape", str(cloud), "--out", str(tmp_path / "o"), *RECON, "--classes", "2"]) == 2
    assert "--classes (setting input.classes): expected a classified input" in one_error_line(capsys)


def test_e57_viewpoint_from_the_file(tmp_path):
    """An E57 scan's pose is each point's viewpoint: ``auto`` orients toward it, and the denoised cloud is a LAZ."""
    from pipelines import denoise, reconstruct

    rng = np.random.default_rng(4)
    g = np.mgrid[-3:3:0.08, -3:3:0.08].reshape(2, -1).T + rng.uniform(-0.01, 0.01, (5625, 2))
    local = np.column_stack([g, -1.5 + 0.05 * np.sin(g[:, 0])])  # a floor 1.5 m below the scanner
    state = np.zeros(len(local), dtype=np.int8)
    state[:25] = 1
    path = tmp_path / "scan.e57"
    t = np.array([10.0, 20.0, 5.0])
    with pye57.E57(str(path), mode="w") as e57:
        e57.write_scan_raw({"cartesianX": local[:, 0], "cartesianY": local[:, 1], "cartesianZ": local[:, 2],
                            "intensity": rng.random(len(local)).astype(np.float32), "cartesianInvalidState": state},
                           translation=t)
    res = reconstruct.run(path, cache=False, normals={"method": "pca", "k": 16}, poisson={"depth": 6},
                          eval={"samples": 20000})
    rep = res.report
    assert rep.orientation["method"] == "viewpoint" and rep.orientation["viewpoint_from"] == "file"
    assert rep.survey["invalid_rows"] == 25 and rep.input_rows == len(local) - 25
    assert ((t - res.points) * res.normals).sum(1).min() > 0  # every normal faces the scanner
    dn = denoise.run(path, cache=False, normals={"method": "pca", "k": 16})
    run_dir = denoise.write_outputs(dn, tmp_path / "dn", inputs=(path,))
    back = laspy.read(run_dir / "denoised.laz")
    assert back.header.point_format.id == 6 and len(back.points) == len(dn.points)


def test_orient_up_on_terrain_with_a_vertical_wall():
    """A step: ground at z = 0 (x < 0), a roof at z = 1 (x > 0) and the vertical wall between them at x = 0. ``up``
    turns ground and roof up and carries the outward side (-x) onto the wall from both edges; ``exterior`` and
    ``mst`` see no outside on an open terrain and get neither."""
    from adafit.geometry.orientation import orient_normals, orient_up
    from adafit.normals import estimate_normals

    rng = np.random.default_rng(0)
    h = 0.05
    ground = np.column_stack([np.mgrid[-2:0:h, -1:1:h].reshape(2, -1).T, np.zeros(1600)])
    roof = np.column_stack([np.mgrid[h / 2:2:h, -1:1:h].reshape(2, -1).T, np.ones(1600)])
    w = np.mgrid[-1:1:h, h / 2:1:h].reshape(2, -1).T
    wall = np.column_stack([np.zeros(len(w)), w])
    pts = np.concatenate([ground, roof, wall]) + rng.normal(scale=0.002, size=(3200 + len(w), 3))
    nrm = estimate_normals(pts, "pca", k=16) * rng.choice([-1.0, 1.0], (len(pts), 1))  # random signs
    a, b = 1600, 3200
    up = orient_up(pts, nrm)
    assert (up[:b, 2] > 0).all() and (up[b:, 0] < 0).mean() > 0.99
    assert np.array_equal(orient_normals(pts, nrm, method="up").normals, up)
    for method in ("exterior", "mst"):
        o = orient_normals(pts, nrm, method=method).normals
        assert (o[:a, 2] > 0).mean() < 0.5 or (o[b:, 0] < 0).mean() < 0.5, method
    # a wall alone (no normal steep enough to decide) is still made consistent, by MST
    alone = orient_up(pts[b:], nrm[b:])
    assert abs((alone[:, 0] < 0).mean() - 0.5) > 0.49
    with pytest.raises(ValueError, match="min_z"):
        orient_up(pts, nrm, min_z=0.0)


def test_estimate_keeps_the_classes_asked_for(tmp_path, las_tile, capsys):
    """``--classes ground,6`` writes the ground and building rows only (each as stored); an unknown name, classes the
    file does not have, or --classes on a plain cloud end in one line, exit 2, nothing written."""
    from adafit.estimate import main as estimate_main

    path, src = las_tile
    out = tmp_path / "ground.las"
    assert estimate_main([str(path), "--out", str(out), "--method", "pca", "--k", "16", "--classes", "ground,6",
                          "--quiet"]) == 0, capsys.readouterr().err
    back = laspy.read(out)
    rows = rows_by_gps(src, back)
    src_cls = np.asarray(src.classification)
    assert set(np.asarray(back.classification).tolist()) == {2, 6}
    assert np.array_equal(np.asarray(back.classification), src_cls[rows])
    wanted = np.flatnonzero(np.isin(src_cls, (2, 6)))
    assert set(rows.tolist()) <= set(wanted.tolist()) and len(rows) >= len(wanted) - N_DUPLICATES
    for bad, says in ((["--classes", "lava"], "--classes"), (["--classes", "9"], "classes 9: expected classes that leave")):
        assert estimate_main([str(path), "--out", str(tmp_path / "bad.las"), "--method", "pca", *bad, "--quiet"]) == 2
        assert says in one_error_line(capsys)
    xyz = tmp_path / "c.xyz"
    np.savetxt(xyz, tile()[0])
    assert estimate_main([str(xyz), "--classes", "2", "--quiet"]) == 2
    assert "--classes: keeps ASPRS classes of a survey file" in one_error_line(capsys)
    assert not (tmp_path / "bad.las").exists() and not (tmp_path / "c_normals.ply").exists()


def test_denoising_a_survey_moves_its_surfaces_vertically_and_never_its_vegetation(tmp_path, las_tile, capsys):
    """The default on a classified airborne file: vegetation (5) stays exactly where it was, ground and roof move only
    vertically and by at most 3 noise estimates (the report's), and the report names the held points and why."""
    path, src = las_tile
    out = tmp_path / "dn"
    assert denoise_main(["--shape", str(path), "--out", str(out), *FAST]) == 0, capsys.readouterr().err
    back = laspy.read(out / "denoised.las")
    rows = rows_by_gps(src, back)
    before = np.column_stack([src.x, src.y, src.z])[rows]
    after = np.column_stack([back.x, back.y, back.z])
    cls = np.asarray(back.classification)
    np.testing.assert_array_equal(after[cls == 5], before[cls == 5])
    np.testing.assert_allclose(after[:, :2], before[:, :2], atol=0.0011)  # vertical only (1 mm quantisation)
    assert np.abs(after[cls == 2, 2] - before[cls == 2, 2]).max() > 0.005  # the ground was denoised
    rep = json.loads((out / "report.json").read_text())
    per = rep["results"][rep["methods"][0]]["classes"]
    assert per["5 high vegetation"]["held"] == {"class not denoised": int((cls == 5).sum())}
    assert per["5 high vegetation"]["moved_max"] == 0.0
    for label in ("2 ground", "6 building"):
        assert 0 < per[label]["moved_per_noise_max"] <= 3.0 + 1e-9
        assert 0.003 < per[label]["noise_level"] < 0.02  # the tile's 1 cm noise, measured
    assert rep["direction"] == "vertical" and "| 5 high vegetation |" in (out / "report.md").read_text()


@pytest.mark.parametrize(("value", "says"), [
    ("water", "no points of 9"), ("2,rail", "no points of 10"),
])
def test_denoise_classes_the_file_lacks_are_one_line_before_any_work(tmp_path, las_tile, capsys, value, says):
    path, _ = las_tile
    out = tmp_path / "dn"
    assert denoise_main(["--shape", str(path), "--out", str(out), *FAST, "--set", f"denoise.classes={value}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: setting denoise.classes") and says in err[0], err
    assert not out.exists()


def test_a_cloud_with_no_resolved_surface_is_returned_as_it_came_and_the_report_says_why(tmp_path, capsys):
    from pipelines import denoise

    blob = np.random.default_rng(0).uniform(0, 10, (3000, 3))
    res = denoise.run(blob, cache=False, normals={"method": "pca", "k": 16}, denoise={"max_noise_ratio": 0.01})
    np.testing.assert_allclose(res.points, blob[res.index], atol=1e-9)
    assert any(n.startswith("nothing was denoised: no point passed the surface test") for n in res.report.notes)
    run_dir = denoise.write_outputs(res, tmp_path / "dn", report_page=False)
    assert "Note: nothing was denoised" in (run_dir / "report.md").read_text()
