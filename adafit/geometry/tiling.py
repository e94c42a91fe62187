"""Tiles of a survey block: a regular xy grid of cores, each with a halo, so that every point is processed at
full detail in a tile that holds everything its neighbourhoods reach.

Pure functions on arrays (no I/O). The grid is a :class:`TileGrid`; :func:`plan_grid` chooses it from the
cloud's bounds, spacing and a point budget per tile; :func:`tile_of` gives each point its one core tile and
:func:`halo_members` the points a tile holds (its core grown by the halo).

Cores. Tile ``t = iy * nx + ix`` has the core ``[x0 + ix * size, x0 + (ix + 1) * size) x [y0 + iy * size, ...)``,
half-open, so a point on a cut belongs to the tile above / right of it. The border tiles' cores reach to
infinity on their outer sides, so every point (also one outside the planned bounds) lies in exactly one core.

Halo width (:func:`halo_width`). The spacing ``s`` of a cloud is the median distance to its 8th nearest
neighbour (:func:`adafit.geometry.support.point_spacing`): on a surface seen from above there are about 8 points
in a disc of radius ``s``, i.e. a density of ``8 / (pi s^2)``. The ``k`` nearest points then fill a disc of radius
``r_k = s * sqrt(k / 8)``: for the normals' 512-point patch ``r_512 = 8 s``; the denoise update (k = 20, 1.6 s),
the orientation graph (k = 10, 1.1 s) and the support trim (3 s) reach far less. A core point's normal needs
its patch complete (``r_512``), and the Poisson surface at the core's edge is set by the samples within a few
octree cells of it (cells of ``POISSON_CELL_SPACINGS`` = 0.75 spacing in the tiled job): ``poisson_cells = 4``.
The halo is ``margin * (r_k + poisson_cells * s)``, by default ``1.5 * (8 + 4) s = 18 s``. The margin covers
walls and edges, where the 512 nearest points stretch farther than on open ground (a wall seen from above
has its points piled in xy, which shrinks the disc; a roof edge or a hole halves it, which widens the disc by
sqrt(2) = 1.41 < 1.5).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

#: Points in the normals' patch (AdaFit's 512) that the halo must hold for every core point.
HALO_K = 512
#: Octree cells (about one spacing each) of Poisson context beyond the patch.
HALO_POISSON_CELLS = 4.0
#: Safety factor on the halo (edges and holes widen a k-neighbourhood by up to sqrt(2)).
HALO_MARGIN = 1.5
#: The finest Poisson cell of every tile, in spacings, on one lattice for the whole block
#: (:func:`adafit.geometry.poisson.lattice_cube`). The cells a tile's own cube had at the depth that made them no
#: larger than the spacing: 0.76 on the 10M synthetic block's tiles, 0.69-0.72 on the 1M block's, 0.86 on
#: autzen_trim.laz's 27,500-point tiles; chosen on the synthetic block to keep its cost and accuracy.
POISSON_CELL_SPACINGS = 0.75
#: Points a tile's core should hold (halo copies come on top).
TILE_BUDGET = 250_000


def halo_width(spacing: float, *, k: int = HALO_K, poisson_cells: float = HALO_POISSON_CELLS,
               margin: float = HALO_MARGIN) -> float:
    """Halo width (input units) for a cloud of ``spacing``: ``margin * spacing * (sqrt(k / 8) + poisson_cells)``
    (module notes)."""
    if not (spacing > 0 and math.isfinite(spacing)):
        raise ValueError(f"halo_width: expected a positive finite spacing, got {spacing}")
    if k < 1 or poisson_cells < 0 or margin < 1:
        raise ValueError(f"halo_width: expected k >= 1, poisson_cells >= 0, margin >= 1, got {k}, {poisson_cells}, {margin}")
    return float(margin * spacing * (math.sqrt(k / 8.0) + poisson_cells))


def denoise_halo_width(spacing: float, *, rounds: int, iterations: int, k_update: int, k_normals: int = HALO_K,
                       margin: float = HALO_MARGIN) -> float:
    """Halo width (input units) of tiled denoising, where a point's final position and normal must come out as
    untiled: each round's normals reach ``r_kn = s sqrt(k_normals / 8)``, each of its ``iterations`` updates moves a
    point by its ``k_update`` neighbours' current positions (``r_ku`` further per iteration), and the output's
    normals reach ``r_kn`` again: ``margin * s * ((rounds + 1) sqrt(k_normals / 8) + rounds * iterations *
    sqrt(k_update / 8))`` (module notes; 1.5 * (16 + 15 * 1.58) s = 60 s by default)."""
    if rounds < 1 or iterations < 1 or k_update < 1:
        raise ValueError(f"denoise_halo_width: expected rounds, iterations, k_update >= 1, got {rounds}, {iterations}, "
                         f"{k_update}")
    reach = (rounds + 1) * math.sqrt(k_normals / 8.0) + rounds * iterations * math.sqrt(k_update / 8.0)
    return halo_width(spacing, k=8, poisson_cells=reach - 1.0, margin=margin)


@dataclass(frozen=True)
class TileGrid:
    """A regular xy grid: ``origin`` (x0, y0), square tiles of ``size``, ``halo`` around each, ``nx`` x ``ny`` tiles."""

    origin: tuple[float, float]
    size: float
    halo: float
    nx: int
    ny: int

    def __post_init__(self):
        if not (self.size > 0 and math.isfinite(self.size)):
            raise ValueError(f"TileGrid: expected a positive tile size, got {self.size}")
        if not (self.halo >= 0 and math.isfinite(self.halo)):
            raise ValueError(f"TileGrid: expected a halo >= 0, got {self.halo}")
        if self.nx < 1 or self.ny < 1:
            raise ValueError(f"TileGrid: expected at least one tile each way, got {self.nx} x {self.ny}")
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))
        object.__setattr__(self, "nx", int(self.nx))
        object.__setattr__(self, "ny", int(self.ny))

    @property
    def n_tiles(self) -> int:
        return self.nx * self.ny

    def ij(self, tile: int) -> tuple[int, int]:
        """(ix, iy) of tile id ``tile``."""
        if not 0 <= tile < self.n_tiles:
            raise ValueError(f"tile: expected an id in [0, {self.n_tiles}), got {tile}")
        return int(tile % self.nx), int(tile // self.nx)

    def core_bounds(self, tile: int, *, open_border: bool = False) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the tile's core; ``open_border``: +-inf on the grid's outer sides
        (the membership rule of :func:`tile_of`)."""
        ix, iy = self.ij(tile)
        x0, y0 = self.origin
        b = [x0 + ix * self.size, y0 + iy * self.size, x0 + (ix + 1) * self.size, y0 + (iy + 1) * self.size]
        if open_border:
            b = [-math.inf if ix == 0 else b[0], -math.inf if iy == 0 else b[1],
                 math.inf if ix == self.nx - 1 else b[2], math.inf if iy == self.ny - 1 else b[3]]
        return tuple(float(v) for v in b)

    def interior_sides(self, tile: int) -> dict[str, float]:
        """The core's sides that are cuts to a neighbour tile: {"xmin"|"ymin"|"xmax"|"ymax": coordinate}."""
        ix, iy = self.ij(tile)
        b = self.core_bounds(tile)
        out = {}
        if ix > 0:
            out["xmin"] = b[0]
        if iy > 0:
            out["ymin"] = b[1]
        if ix < self.nx - 1:
            out["xmax"] = b[2]
        if iy < self.ny - 1:
            out["ymax"] = b[3]
        return out

    def to_dict(self) -> dict:
        d = asdict(self)
        d["origin"] = list(self.origin)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TileGrid:
        return cls(tuple(d["origin"]), d["size"], d["halo"], d["nx"], d["ny"])


def plan_grid(lo_xy, hi_xy, spacing: float, *, n_points: int | None = None, budget: int = TILE_BUDGET,
              halo: float | None = None, size: float | None = None) -> TileGrid:
    """The grid over the xy bounds ``lo_xy``..``hi_xy`` for a cloud of ``spacing``.

    The tile size holds about ``budget`` points in a core: from the mean density ``n_points / area`` when the
    count is given (a header's), else from the spacing (``8 / (pi s^2)`` points per unit area); a given ``size``
    wins. The grid is centred on the bounds (nx, ny >= 1); ``halo`` defaults to :func:`halo_width`.
    """
    lo = np.asarray(lo_xy, dtype=np.float64)[:2]
    hi = np.asarray(hi_xy, dtype=np.float64)[:2]
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi >= lo).all()):
        raise ValueError(f"plan_grid: expected finite bounds lo <= hi, got {lo.tolist()} .. {hi.tolist()}")
    if budget < 1:
        raise ValueError(f"plan_grid: expected a positive point budget per tile, got {budget}")
    halo = halo_width(spacing) if halo is None else float(halo)
    ext = hi - lo
    if size is None:
        area = float(ext[0] * ext[1])
        if n_points and area > 0:
            density = n_points / area
        else:
            density = 8.0 / (math.pi * spacing**2)
        size = math.sqrt(budget / density)
        # never tiles so small that the halo dominates the work: a core at least twice the halo
        size = max(size, 2.0 * halo)
    size = float(size)
    # the nearest whole number of tiles each way, the size grown so that they cover the bounds
    nx = max(1, round(ext[0] / size))
    ny = max(1, round(ext[1] / size))
    size = float(max(size, ext[0] / nx, ext[1] / ny))
    origin = 0.5 * (lo + hi) - 0.5 * size * np.array([nx, ny])
    return TileGrid((float(origin[0]), float(origin[1])), size, halo, nx, ny)


def tile_ij(points_xy: np.ndarray, grid: TileGrid) -> tuple[np.ndarray, np.ndarray]:
    """(ix, iy) of each point's core tile, clipped to the grid (border cores are open outward)."""
    p = np.asarray(points_xy, dtype=np.float64)
    out = []
    for axis, n in ((0, grid.nx), (1, grid.ny)):
        o, c = grid.origin[axis], p[:, axis]
        i = np.clip(np.floor((c - o) / grid.size), 0, n - 1).astype(np.int64)
        # the same float comparisons as core_bounds (o + i * size), where the division rounded across a cut
        i -= (i > 0) & (c < o + i * grid.size)
        i += (i < n - 1) & (c >= o + (i + 1) * grid.size)
        out.append(i)
    return out[0], out[1]


def tile_of(points_xy: np.ndarray, grid: TileGrid) -> np.ndarray:
    """(n,) int64 id of the one tile whose core holds each point (``points_xy`` (n, >=2); only x, y are used)."""
    ix, iy = tile_ij(points_xy, grid)
    return iy * grid.nx + ix


def rect_distance(points_xy: np.ndarray, bounds: tuple[float, float, float, float]) -> np.ndarray:
    """(n,) Euclidean xy distance of each point to the rectangle ``bounds`` (0 inside; infinite sides allowed)."""
    p = np.asarray(points_xy, dtype=np.float64)
    xmin, ymin, xmax, ymax = bounds
    dx = np.maximum(np.maximum(xmin - p[:, 0], p[:, 0] - xmax), 0.0)
    dy = np.maximum(np.maximum(ymin - p[:, 1], p[:, 1] - ymax), 0.0)
    return np.hypot(dx, dy)


def halo_members(points_xy: np.ndarray, grid: TileGrid, tile: int) -> np.ndarray:
    """(n,) bool: the points tile ``tile`` holds, its core and every point within ``grid.halo`` (xy distance) of
    the core (the core's open border sides included)."""
    return rect_distance(points_xy, grid.core_bounds(tile, open_border=True)) <= grid.halo


def tiles_holding(points_xy: np.ndarray, grid: TileGrid) -> tuple[np.ndarray, np.ndarray]:
    """Every (point, tile) pair with the point in the tile's core or halo: (rows, tiles), int64, sorted by row.

    Equivalent to ``halo_members`` over every tile, but only the tiles within one halo of a point's core are
    tested (``ceil(halo / size)`` tiles each way, so any halo width works).
    """
    p = np.asarray(points_xy, dtype=np.float64)
    ix, iy = tile_ij(p, grid)
    reach = math.ceil(grid.halo / grid.size) if grid.halo > 0 else 0
    rows_out, tiles_out = [], []
    for dy in range(-reach, reach + 1):
        for dx in range(-reach, reach + 1):
            jx, jy = ix + dx, iy + dy
            ok = (jx >= 0) & (jx < grid.nx) & (jy >= 0) & (jy < grid.ny)
            if dx == 0 and dy == 0:
                sel = np.flatnonzero(ok)
            else:
                cand = np.flatnonzero(ok)
                jxc, jyc = jx[cand], jy[cand]
                x0 = grid.origin[0] + jxc * grid.size
                y0 = grid.origin[1] + jyc * grid.size
                xmin = np.where(jxc == 0, -np.inf, x0)
                ymin = np.where(jyc == 0, -np.inf, y0)
                xmax = np.where(jxc == grid.nx - 1, np.inf, x0 + grid.size)
                ymax = np.where(jyc == grid.ny - 1, np.inf, y0 + grid.size)
                ddx = np.maximum(np.maximum(xmin - p[cand, 0], p[cand, 0] - xmax), 0.0)
                ddy = np.maximum(np.maximum(ymin - p[cand, 1], p[cand, 1] - ymax), 0.0)
                sel = cand[np.hypot(ddx, ddy) <= grid.halo]
            rows_out.append(sel)
            tiles_out.append(jy[sel] * grid.nx + jx[sel])
    rows = np.concatenate(rows_out)
    tiles = np.concatenate(tiles_out)
    order = np.lexsort((tiles, rows))
    return rows[order], tiles[order]


def tile_label(grid: TileGrid, tile: int) -> str:
    """How an error names a tile: ``tile 5 (column 1, row 1, core x 250.000..500.000, y 250.000..500.000)``."""
    ix, iy = grid.ij(tile)
    b = grid.core_bounds(tile)
    return f"tile {tile} (column {ix}, row {iy}, core x {b[0]:.3f}..{b[2]:.3f}, y {b[1]:.3f}..{b[3]:.3f})"
