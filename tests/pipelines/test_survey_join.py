"""The join as tasks (pipelines/survey/join.py) against the whole-block plan (adafit.geometry.weld.weld_tiles): the
tiles' final meshes, put side by side with vertices of one key made one, are the same mesh, and the cut tasks' figures
add up to the block's."""

import numpy as np
import pytest

from adafit.geometry.tiling import TileGrid
from adafit.geometry.weld import cut_piece, weld_tiles
from pipelines.survey.join import (
    cut_tasks,
    final_tile_mesh,
    join_cut,
    rung_p99,
    task_columns,
    tile_cut_tasks,
)
from tests.geometry.test_weld import _poisson_tiles, _terrain_cloud


def _canonical(v, f):
    """A mesh as a set of faces, each a sorted triple of vertex positions (independent of numbering)."""
    tri = np.sort(np.round(v[f], 9).reshape(len(f), 3, 3).view([("x", "f8"), ("y", "f8"), ("z", "f8")])
                  .reshape(len(f), 3), axis=1)
    return sorted(tuple(map(tuple, t.tolist())) for t in tri)


def _joined_by_tasks(meshes, grid, tol, snap, spacing=1.0, cap=0.0, meet=0.0, fill=0.0):
    pieces = {t: cut_piece(v, f, grid, t, band=0.5 * fill) for t, (v, f) in meshes.items()}
    cuts, figs = {}, []
    for k in cut_tasks(grid):
        cols = task_columns(grid, k)
        cuts[k], fig = join_cut({t: p for t, p in pieces.items() if grid.ij(t)[0] in cols and p.n_faces}, grid, k,
                                tol=tol, spacing=spacing, snap=snap, cap=cap, meet=meet, fill=fill)
        figs.append(fig)
    tiles = {}
    for t, (v, f) in meshes.items():
        sel = tile_cut_tasks(grid, t)
        arrays = {name: np.concatenate([cuts[k][name] for k in sel]) for name in cuts[sel[0]]}
        tiles[t] = final_tile_mesh(t, v, f, arrays)
    return tiles, figs


def _stitched(tiles):
    """The tiles' meshes side by side, one vertex per key (as the single mesh.ply is written)."""
    allk = np.unique(np.concatenate([m.keys for m in tiles.values()]))
    pos = np.zeros((len(allk), 3))
    faces = []
    for m in tiles.values():
        idx = np.searchsorted(allk, m.keys)
        own = idx[m.own]
        pos[own] = m.vertices[m.own]
        faces.append(idx[m.faces])
    return allk, pos, np.vstack(faces)


@pytest.mark.parametrize("shape,tol,snap,cap,meet,fill", [((1, 3), 0.05, None, 0.0, 0.0, 0.0),
                                                          ((2, 2), 0.05, None, 0.5, 0.02, 0.3),
                                                          ((3, 2), 0.3, 0.3, 0.5, 0.02, 0.3),
                                                          ((4, 3), 0.05, None, 0.0, 0.0, 0.0)])
def test_tasks_give_the_whole_block_join(shape, tol, snap, cap, meet, fill):
    nx, ny = shape
    grid = TileGrid((0.0, 0.0), 1.0, 0.3, nx, ny)
    pts, nrm = _terrain_cloud(5000 * nx * ny, (-0.05, -0.05), (nx + 0.05, ny + 0.05), seed=nx * 7 + ny)
    if fill:  # gaps in the data across the cuts, away from the corners: holes the fill closes
        gaps = [(i + 0.01, j + 0.5) for i in range(1, nx) for j in range(ny)]
        gaps += [(i + 0.5, j - 0.01) for i in range(nx) for j in range(1, ny)]
        far = np.ones(len(pts), dtype=bool)
        for g in gaps:
            far &= np.hypot(pts[:, 0] - g[0], pts[:, 1] - g[1]) > 0.06
        pts, nrm = pts[far], nrm[far]
    meshes = _poisson_tiles(pts, nrm, grid, depth=6)
    if fill:
        unfilled = weld_tiles(meshes, grid, tol=tol, snap=snap, cap=cap, meet=meet)[3]
    spacing = 0.014  # of the clouds above: the data's edge for the fill
    v_ref, f_ref, _, fig_ref = weld_tiles(meshes, grid, tol=tol, snap=snap, cap=cap, meet=meet, fill=fill,
                                          band=0.5 * fill, edge=spacing)
    tiles, figs = _joined_by_tasks(meshes, grid, tol, snap, spacing=spacing, cap=cap, meet=meet, fill=fill)
    allk, pos, faces = _stitched(tiles)
    # every foreign vertex a tile uses sits exactly where its own tile puts it
    for m in tiles.values():
        idx = np.searchsorted(allk, m.keys)
        assert np.array_equal(pos[idx], m.vertices)
    assert len(faces) == len(f_ref)
    assert _canonical(pos, faces) == _canonical(v_ref, f_ref)
    # the same topology: vertices shared exactly where the whole-block join shares them
    used = np.unique(faces)
    assert len(used) == len(v_ref)
    assert sum(fg.section for fg in figs) == pytest.approx(fig_ref.cut_length, rel=1e-9, abs=1e-12)
    assert sum(fg.open_length for fg in figs) == pytest.approx(fig_ref.open_length, rel=1e-9, abs=1e-12)
    assert sum(fg.strip_faces for fg in figs) == fig_ref.strip_faces
    assert sum(fg.strip_area for fg in figs) == pytest.approx(fig_ref.strip_area, rel=1e-9, abs=1e-12)
    assert sum(fg.joined for fg in figs) == fig_ref.welded_vertices
    assert max(fg.moved_max for fg in figs) == pytest.approx(fig_ref.moved_max)
    if fig_ref.strip_faces:
        assert max(fg.rung_max for fg in figs) == pytest.approx(fig_ref.rung_max)
        p99 = rung_p99([fg.rung_hist for fg in figs], spacing)
        # binned (0.5% bins, the rank's order statistic) against np.quantile's interpolation between two of them
        assert p99 == pytest.approx(fig_ref.rung_p99, rel=0.02)
    if snap:
        assert len(used) < sum(len(m[0]) for m in meshes.values())  # some cut vertices were merged
    if fill:  # the gaps were filled, on the cuts too
        assert fig_ref.strip_faces >= unfilled.strip_faces + len(gaps)
        assert fig_ref.open_length < 0.5 * unfilled.open_length


def test_a_tile_missing_from_its_column_is_refused():
    grid = TileGrid((0.0, 0.0), 1.0, 0.3, 3, 1)
    pts, nrm = _terrain_cloud(6000, (-0.05, -0.05), (3.05, 1.05), seed=1)
    meshes = _poisson_tiles(pts, nrm, grid, depth=6)
    pieces = {t: cut_piece(v, f, grid, t) for t, (v, f) in meshes.items()}
    with pytest.raises(ValueError, match="expected pieces of columns"):
        join_cut(pieces, grid, 1, tol=0.05, spacing=1.0)
