"""Screened Poisson surface reconstruction (Open3D, Kazhdan & Hoppe 2013) with density trimming."""

from __future__ import annotations

import os
import re
import sys
import tempfile
from contextlib import contextmanager
from typing import NamedTuple

import numpy as np

from adafit.geometry.support import submesh

#: Octree depth of the screened Poisson solve (its grid has up to 2**depth cells along the longest side).
POISSON_DEPTH = 9
#: Depths the solver is run at (Open3D's limit is far higher; beyond 12 a single grid outgrows this machine).
POISSON_DEPTHS = (1, 12)
#: Ratio of the reconstruction cube to the samples' bounding cube.
POISSON_SCALE = 1.1
#: Weight of the screening (interpolation) term; Kazhdan & Hoppe's default.
POISSON_POINT_WEIGHT = 4.0
#: Margin of a lattice cube (:func:`lattice_cube`) round the samples' bounding box, as a share of its longest side
#: on each side (the same room as ``POISSON_SCALE``'s 1.1).
LATTICE_MARGIN = 0.05
#: Levels at the top of a lattice cube's octree that are free to sit off the lattice: its origin lies on the lattice
#: of ``cell * 2 ** (depth - LATTICE_FREE_LEVELS)`` (the finer levels' cells of two cubes coincide).
LATTICE_FREE_LEVELS = 2


class Cube(NamedTuple):
    """The reconstruction cube of a screened Poisson solve: ``origin`` (3,) its lowest corner, ``side`` its edge,
    ``depth`` its octree's depth (finest cells ``side / 2 ** depth``)."""

    origin: np.ndarray
    side: float
    depth: int


def lattice_cube(lo: np.ndarray, hi: np.ndarray, cell: float, *, margin: float = LATTICE_MARGIN,
                 free_levels: int = LATTICE_FREE_LEVELS) -> Cube:
    """The smallest octree cube of finest cells ``cell`` that holds the box ``lo``..``hi`` (3,) with ``margin``
    times its longest side round it, its origin a multiple of ``cell * 2 ** (depth - free_levels)`` along every
    axis: two cubes made for overlapping boxes with the same ``cell`` share their finest cells and every level
    down to ``free_levels`` from the top, so two tiles' solves discretise their overlap alike (the distributed
    Poisson solve's shared octree, Kazhdan & Hoppe 2023). A box that needs more than ``POISSON_DEPTHS[1]``
    levels gets cells of a power-of-two multiple of ``cell`` (still on the lattice; the cube's own cells are
    ``side / 2 ** depth``). Raises ``ValueError`` for a bad cell or box."""
    lo = np.asarray(lo, dtype=np.float64).reshape(3)
    hi = np.asarray(hi, dtype=np.float64).reshape(3)
    if not (cell > 0 and np.isfinite(cell)):
        raise ValueError(f"lattice cube: expected a positive cell size, got {cell}")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi >= lo).all()):
        raise ValueError(f"lattice cube: expected a finite box with hi >= lo, got {lo.tolist()}..{hi.tolist()}")
    pad = margin * float((hi - lo).max())
    a, b = lo - pad, hi + pad
    while True:
        for depth in range(max(POISSON_DEPTHS[0], free_levels), POISSON_DEPTHS[1] + 1):
            side = cell * 2.0 ** depth
            unit = cell * 2.0 ** (depth - free_levels)
            origin = np.floor(a / unit) * unit
            if (origin + side >= b).all():
                return Cube(origin, side, depth)
        cell *= 2.0


class PoissonMesh(NamedTuple):
    """vertices : (v, 3); faces : (f, 3) int; densities : (v,) Poisson sample densities (after trimming)."""

    vertices: np.ndarray
    faces: np.ndarray
    densities: np.ndarray


def poisson_reconstruct(points: np.ndarray, normals: np.ndarray, *, depth: int = POISSON_DEPTH,
                        scale: float = POISSON_SCALE, point_weight: float = POISSON_POINT_WEIGHT, trim_quantile: float = 0.02, threads: int = 1,
                        cube: Cube | None = None) -> PoissonMesh:
    """Mesh of an oriented cloud: points, normals (n, 3) -> vertices, faces.

    ``cube``: the reconstruction cube (e.g. :func:`lattice_cube`; it must hold every point), in place of the points'
    bounding cube times ``scale``; its depth replaces ``depth``. Open3D takes no cube, so two samples with zero
    normals (which the solver skips as bad data) are added at its corners to make their bounding cube the cube.

    ``threads``: of Open3D's solve (-1: all cores); one by default: the threaded solve crashes the process now and
    then (Open3D issue #6828) and is not deterministic when the cores are shared.

    Vertices whose density is below the ``trim_quantile`` quantile are removed (with their faces):
    they are where the solver extrapolated far from the samples.
    """
    lo, hi = POISSON_DEPTHS
    if not lo <= depth <= hi:
        raise ValueError(f"poisson depth: expected an integer in [{lo}, {hi}], got {depth}")
    if not 0 <= trim_quantile < 1:
        raise ValueError(f"poisson trim quantile: expected a value in [0, 1), got {trim_quantile}")
    import open3d as o3d

    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if cube is not None:
        o = np.asarray(cube.origin, dtype=np.float64)
        if len(points) and not ((points >= o).all() and (points <= o + cube.side).all()):
            raise ValueError(f"poisson cube: expected every point inside {o.tolist()} + {cube.side}, got points "
                             f"{points.min(0).tolist()}..{points.max(0).tolist()}")
        depth, scale = int(cube.depth), 1.0
        # solved in the cube's own frame: Open3D's solver places its cube in single precision, which at survey
        # coordinates (a UTM northing of 5.4e6 m) is off the lattice by up to a quarter of a metre
        points = np.vstack([points - o, np.zeros(3), np.full(3, cube.side)])
        normals = np.vstack([normals, np.zeros((2, 3))])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.normals = o3d.utility.Vector3dVector(normals)
    with _anchor_warning_dropped(cube is not None):
        mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            pcd, depth=int(depth), scale=float(scale), point_weight=float(point_weight), n_threads=int(threads))
    dens = np.asarray(dens)
    if len(dens) == 0 or len(mesh.triangles) == 0:
        raise ValueError("poisson reconstruction: Open3D returned an empty mesh (too few or inconsistent normals?)")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles, dtype=np.int64)
    if cube is not None:
        v = v + o
    keep = dens >= np.quantile(dens, trim_quantile) if trim_quantile > 0 else np.ones(len(v), dtype=bool)
    v, f, used = submesh(v, f, keep[f].all(axis=1))
    return PoissonMesh(v, f, dens[used])


#: What PoissonRecon writes to stderr for a cube's two anchors (more bad samples than two are the caller's data).
_ANCHOR_WARNING = re.compile(r"\[WARNING\][^\n]*\n\s*Initialize\n\s*Found bad data: 2\n")


@contextmanager
def _anchor_warning_dropped(on: bool):
    """While ``on``, the process's stderr goes to a temporary file; afterwards what was written there goes on to
    stderr, less the solver's warning about a cube's two anchors."""
    if not on:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = _ANCHOR_WARNING.sub("", tmp.read().decode(errors="replace"))
            if text:
                os.write(2, text.encode())
