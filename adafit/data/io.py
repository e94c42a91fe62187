"""Reading and writing point clouds and meshes: PCPNet's text formats (``.xyz``, ``.normals``,
``.curv``, ``.pidx``) and common files (PLY, PCD, OBJ, OFF, STL) through Open3D and trimesh.
Writes are atomic: a temporary file in the same directory, then a rename."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

MESH_SUFFIXES = (".obj", ".off", ".stl", ".ply", ".glb", ".gltf")
CLOUD_SUFFIXES = (".xyz", ".ply", ".pcd", ".pts", ".npy")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_lines(path: str | os.PathLike, lines: list[str]) -> Path:
    """Write text lines (a Markdown report) to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n")
    return Path(path)


@contextlib.contextmanager
def staged_dir(path: str | os.PathLike):
    """Yield a temporary folder beside ``path``; on success its files are moved into ``path`` (created),
    so a failure leaves nothing half-written there."""
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}-", dir=path.parent))
    try:
        yield tmp
        path.mkdir(parents=True, exist_ok=True)
        for f in tmp.iterdir():
            os.replace(f, path / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _read_table(path: str | os.PathLike, ncols: int, dtype=np.float64, what: str = "values", *,
                allow_nonfinite: bool = False) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: expected a readable file, got none")
    with open(path, "rb") as fh:
        if not any(line.strip() and not line.lstrip().startswith(b"#") for line in fh):
            raise ValueError(f"{path}: expected at least one line of {what}, got an empty file")
    try:
        arr = np.loadtxt(path, dtype=dtype, ndmin=2, comments="#")
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: expected {ncols} {what} per line, could not parse it ({exc})") from None
    if arr.size == 0:
        raise ValueError(f"{path}: expected at least one line of {what}, got an empty file")
    if arr.shape[1] != ncols:
        raise ValueError(f"{path}: expected {ncols} {what} per line, got {arr.shape[1]}")
    if not allow_nonfinite and np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        raise ValueError(f"{path}: expected finite numbers, got {int((~np.isfinite(arr)).any(axis=1).sum())} bad lines")
    return arr


def read_xyz(path, *, allow_nonfinite: bool = False) -> np.ndarray:
    """PCPNet ``.xyz``: (n, 3) float64 points (NaN rows an error unless ``allow_nonfinite``)."""
    return _read_table(path, 3, what="coordinates", allow_nonfinite=allow_nonfinite)


def read_normals(path) -> np.ndarray:
    """PCPNet ``.normals``: (n, 3) float64, one normal per point."""
    return _read_table(path, 3, what="normal components")


def read_curv(path) -> np.ndarray:
    """PCPNet ``.curv``: (n, 2) float64 principal curvatures."""
    return _read_table(path, 2, what="curvatures")


def read_pidx(path) -> np.ndarray:
    """PCPNet ``.pidx``: (m,) int64 indices of the test points."""
    arr = _read_table(path, 1, dtype=np.float64, what="index")[:, 0]
    if (arr != np.round(arr)).any() or (arr < 0).any():
        raise ValueError(f"{path}: expected non-negative integer indices, got other values")
    return arr.astype(np.int64)


def _write_table(path, arr: np.ndarray, fmt: str) -> None:
    with atomic_path(path) as tmp:
        np.savetxt(tmp, arr, fmt=fmt)


def write_xyz(path, points: np.ndarray) -> None:
    """Write (n, 3) points as PCPNet ``.xyz``."""
    _write_table(path, np.asarray(points).reshape(-1, 3), "%.6f")


def write_normals(path, normals: np.ndarray) -> None:
    """Write (n, 3) normals as PCPNet ``.normals``."""
    _write_table(path, np.asarray(normals).reshape(-1, 3), "%.6f")


def write_curv(path, curv: np.ndarray) -> None:
    """Write (n, 2) curvatures as PCPNet ``.curv``."""
    _write_table(path, np.asarray(curv).reshape(-1, 2), "%.6f")


def write_pidx(path, idx: np.ndarray) -> None:
    """Write (m,) indices as PCPNet ``.pidx``."""
    _write_table(path, np.asarray(idx, dtype=np.int64).reshape(-1, 1), "%d")


#: A file's sensor position farther than this many bounding-box diagonals from its points is not used.
MAX_VIEWPOINT_DIAGONALS = 100.0


class Scan(NamedTuple):
    """A cloud file as read, before cleaning.

    points : (n, 3) float64, every row (non-finite rows kept: cleaning drops them)
    normals : (n, 3) float64 or None; colors : (n, 3) uint8 or None
    viewpoint : (3,) sensor position the file gives, where it is meaningful (an organised PCD cloud, or a
        PCD VIEWPOINT other than PCL's default, within ``MAX_VIEWPOINT_DIAGONALS`` of the points), else None
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    viewpoint: np.ndarray | None = None


def read_scan(path) -> Scan:
    """Points, and where the file carries them normals, colours and the sensor position, from
    ``.pcd`` (:func:`adafit.data.pcd.read_pcd`), ``.ply``/``.pts`` (Open3D), ``.xyz`` (with a sibling
    ``.normals``), ``.npy`` or a mesh file (its vertices). NaN rows are kept."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: expected an existing point-cloud file, got no such file")
    suffix = path.suffix.lower()
    if suffix == ".pcd":
        from adafit.data.pcd import read_pcd

        c = read_pcd(path)
        if len(c.points) == 0:
            raise ValueError(f"{path}: expected points, got an empty cloud (POINTS 0)")
        h = c.header
        vp = np.asarray(h.viewpoint[:3], dtype=np.float64) if h.organised or not h.has_default_viewpoint else None
        finite = c.points[np.isfinite(c.points).all(axis=1)]
        if vp is not None and len(finite):
            lo, hi = finite.min(0), finite.max(0)
            if np.linalg.norm(vp - 0.5 * (lo + hi)) > MAX_VIEWPOINT_DIAGONALS * max(float(np.linalg.norm(hi - lo)), 1e-12):
                vp = None  # a pose that far from the data is not the sensor's (e.g. a default origin under UTM data)
        return Scan(c.points, c.normals, c.colors, vp)
    if suffix == ".xyz":
        pts = read_xyz(path, allow_nonfinite=True)
        nfile = path.with_suffix(".normals")
        nrm = read_normals(nfile) if nfile.is_file() else None
        if nrm is not None and len(nrm) != len(pts):
            raise ValueError(f"{nfile}: expected {len(pts)} normals (one per point of {path.name}), got {len(nrm)}")
        return Scan(pts, nrm)
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except ValueError as exc:
            raise ValueError(f"{path}: expected a numeric .npy array, could not read it ({exc})") from None
        if arr.ndim != 2 or arr.shape[1] not in (3, 6):
            raise ValueError(f"{path}: expected an (N, 3) or (N, 6) array, got shape {arr.shape}")
        return Scan(arr[:, :3].astype(np.float64), arr[:, 3:].astype(np.float64) if arr.shape[1] == 6 else None)
    if suffix in (".ply", ".pts"):
        import open3d as o3d

        pcd = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
        if len(pcd.points) == 0:
            if suffix == ".ply":
                mesh = read_mesh(path)
                return Scan(np.asarray(mesh.vertices, dtype=np.float64))
            raise ValueError(f"{path}: expected points, got none (empty or malformed file)")
        nrm = np.asarray(pcd.normals, dtype=np.float64) if pcd.has_normals() else None
        col = np.round(np.asarray(pcd.colors) * 255).astype(np.uint8) if pcd.has_colors() else None
        return Scan(np.asarray(pcd.points, dtype=np.float64), nrm, col)
    if suffix in MESH_SUFFIXES:
        mesh = read_mesh(path)
        return Scan(np.asarray(mesh.vertices, dtype=np.float64))
    raise ValueError(f"{path}: expected a cloud file ({', '.join(CLOUD_SUFFIXES)}) or a mesh, got suffix {suffix!r}")


def read_cloud(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (n, 3) float64 and normals (n, 3) or None of a cloud file (:func:`read_scan`)."""
    scan = read_scan(path)
    return scan.points, scan.normals


def read_mesh(path):
    """A triangle mesh (``trimesh.Trimesh``) from OBJ/OFF/STL/PLY/...; ``ValueError`` if it has no faces."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: expected an existing mesh file, got no such file")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for malformed files
        raise ValueError(f"{path}: expected a readable mesh, trimesh could not load it ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: expected a triangle mesh with faces, got none")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"{path}: expected finite vertex coordinates, got non-finite ones")
    return mesh


def write_ply(path, points: np.ndarray, *, normals: np.ndarray | None = None, colors: np.ndarray | None = None,
              faces: np.ndarray | None = None) -> None:
    """Binary PLY with float64 vertices (coordinates far from the origin keep their precision), float32
    normals, uint8 colours and triangle faces where given; atomic."""
    v = np.ascontiguousarray(points, dtype="<f8").reshape(-1, 3)
    n = len(v)
    cols = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if normals is not None:
        cols += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if colors is not None:
        cols += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.empty(n, dtype=cols)
    rec["x"], rec["y"], rec["z"] = v[:, 0], v[:, 1], v[:, 2]
    if normals is not None:
        nr = np.asarray(normals, dtype=np.float32).reshape(n, 3)
        rec["nx"], rec["ny"], rec["nz"] = nr[:, 0], nr[:, 1], nr[:, 2]
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint8).reshape(n, 3)
        rec["red"], rec["green"], rec["blue"] = c[:, 0], c[:, 1], c[:, 2]
    names = {"<f8": "double", "<f4": "float", "u1": "uchar"}
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    head += [f"property {names[t]} {c}" for c, t in cols]
    if faces is not None:
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        head += [f"element face {len(f)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(("\n".join(head) + "\n").encode("ascii"))
        fh.write(rec.tobytes())
        if faces is not None:
            frec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
            frec["n"], frec["i"] = 3, f
            fh.write(frec.tobytes())


def write_cloud(path, points: np.ndarray, normals: np.ndarray | None = None, colors: np.ndarray | None = None) -> None:
    """Write points (and normals, colours) as PLY (float64, :func:`write_ply`), PCD (Open3D) or PCPNet
    ``.xyz`` (+ ``.normals``), atomically."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".xyz":
        write_xyz(path, points)
        if normals is not None:
            write_normals(path.with_suffix(".normals"), normals)
        return
    if suffix == ".ply":
        write_ply(path, points, normals=normals, colors=colors)
        return
    if suffix != ".pcd":
        raise ValueError(f"{path}: expected a .ply, .pcd or .xyz output path, got suffix {suffix!r}")
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64) / 255.0)
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), pcd):
            raise ValueError(f"{path}: Open3D could not write the cloud")


def save_figure(fig, path: str | os.PathLike) -> None:
    """Write a matplotlib figure as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
