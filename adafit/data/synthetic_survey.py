"""Seeded synthetic airborne survey blocks with their truth: ``write_block(path, n_points, seed)``.

A block is a square of gently rolling terrain with flat-roofed and gable-roofed buildings (rotated rectangles),
trees (hemispherical crowns on a trunk) and cars (boxes), sampled as an airborne scanner sees it from above:
a jittered 0.5 m grid (4 points per m^2) on the top surface, each point moved along the vertical (the range
direction at nadir) by Gaussian noise of 3 cm. Coordinates carry UTM-sized offsets (``ORIGIN``); the LAZ has a
WKT CRS (WGS 84 / UTM zone 32N) and ASPRS classes (ground 2, high vegetation 5, building 6, cars 1).

The truth is the top surface :meth:`SurveyBlock.height` (a function of x, y: the highest of terrain and
objects), so ``height(x, y)`` is the surface an ideal reconstruction of the visible top would pass through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: UTM-sized offset of every block (easting, northing, height) in metres.
ORIGIN = (500_000.0, 5_400_000.0, 200.0)
#: Points per square metre on surfaces seen from above, and the range noise (metres, 1 sigma).
DENSITY = 4.0
RANGE_NOISE = 0.03
#: WGS 84 / UTM zone 32N, the CRS written into the LAZ.
UTM32N_WKT = (
    'PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563,'
    'AUTHORITY["EPSG","7030"]],AUTHORITY["EPSG","6326"]],PRIMEM["Greenwich",0,AUTHORITY["EPSG","8901"]],'
    'UNIT["degree",0.0174532925199433,AUTHORITY["EPSG","9122"]],AUTHORITY["EPSG","4326"]],'
    'PROJECTION["Transverse_Mercator"],PARAMETER["latitude_of_origin",0],PARAMETER["central_meridian",9],'
    'PARAMETER["scale_factor",0.9996],PARAMETER["false_easting",500000],PARAMETER["false_northing",0],'
    'UNIT["metre",1,AUTHORITY["EPSG","9001"]],AXIS["Easting",EAST],AXIS["Northing",NORTH],AUTHORITY["EPSG","32632"]]'
)


@dataclass
class SurveyBlock:
    """A block of ``side`` x ``side`` metres at ``origin`` and its objects (arrays, one row per object).

    buildings : (b, 7) cx, cy, length, width, angle, eave height, ridge rise (0: flat roof)
    trees : (t, 4) cx, cy, trunk height, crown radius; cars : (c, 5) cx, cy, length, width, angle
    """

    side: float
    seed: int
    origin: tuple = ORIGIN
    buildings: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    trees: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    cars: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))

    @classmethod
    def make(cls, side: float, seed: int = 0, origin=ORIGIN) -> SurveyBlock:
        """Objects for a block: about one building per 2,500 m^2, a tree per 1,000 m^2, a car per 2,000 m^2."""
        rng = np.random.default_rng(seed)
        area = side * side
        nb = max(1, int(area / 2500))
        cx, cy = rng.uniform(15, side - 15, (2, nb))
        length, width = rng.uniform(10, 30, nb), rng.uniform(8, 15, nb)
        angle = rng.uniform(0, math.pi, nb)
        eave = rng.uniform(4, 12, nb)
        rise = np.where(rng.random(nb) < 0.5, 0.0, rng.uniform(2, 5, nb))
        b = np.column_stack([cx, cy, length, width, angle, eave, rise])
        # drop buildings overlapping an earlier one (bounding circles)
        keep = []
        for i in range(nb):
            r = 0.5 * math.hypot(b[i, 2], b[i, 3])
            if all(math.hypot(b[i, 0] - b[j, 0], b[i, 1] - b[j, 1]) > r + 0.5 * math.hypot(b[j, 2], b[j, 3]) + 4
                   for j in keep):
                keep.append(i)
        b = b[keep]
        nt = max(1, int(area / 1000))
        t = np.column_stack([rng.uniform(5, side - 5, (2, nt)).T, rng.uniform(2, 5, nt), rng.uniform(2, 5, nt)])
        nc = max(1, int(area / 2000))
        c = np.column_stack([rng.uniform(5, side - 5, (2, nc)).T, np.full(nc, 4.5), np.full(nc, 1.8),
                             rng.uniform(0, math.pi, nc)])
        blk = cls(float(side), int(seed), tuple(origin), b, t, c)
        # trees and cars off the buildings
        blk.trees = t[blk._building_at(t[:, :2], margin=t[:, 3] + 1) < 0]
        blk.cars = c[blk._building_at(c[:, :2], margin=np.full(len(c), 4.0)) < 0]
        return blk

    # ---- truth -------------------------------------------------------------------------------------------

    def terrain(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height (local frame): a gentle slope and long waves, a few metres of relief."""
        k = 2 * math.pi / 400.0
        ph = (self.seed % 7) * 0.7
        return 0.01 * x + 0.005 * y + 2.0 * np.sin(k * x + ph) * np.cos(0.8 * k * y) + 0.8 * np.sin(2.3 * k * y + ph)

    def _building_at(self, xy: np.ndarray, margin=None) -> np.ndarray:
        out = np.full(len(xy), -1, dtype=np.int64)
        for i, (cx, cy, length, width, ang, _, _) in enumerate(self.buildings):
            m = 0.0 if margin is None else margin
            u, v = _frame(xy, cx, cy, ang)
            inside = (np.abs(u) <= 0.5 * length + m) & (np.abs(v) <= 0.5 * width + m)
            out[inside] = i
        return out

    def height(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Top-surface height (local frame: x, y in [0, side]) and the ASPRS class of the surface there."""
        z, cls, _ = self._top(x, y)
        return z, cls

    def normals(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(..., 3) upward unit normals of the top surface at local (x, y): of the terrain, a roof plane, a crown's
        sphere or a car's top, whichever :meth:`height` takes there (exact, not differenced, so a point beside an
        eave has the normal of its own side)."""
        _, _, grad = self._top(x, y)
        n = np.concatenate([-grad, np.ones(grad.shape[:-1] + (1,))], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def crease_distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Horizontal distance (m) from local (x, y) to the nearest crease of the top surface: a building's
        outline (its eaves) or a gable's ridge, or a car's outline."""
        x = np.asarray(x, dtype=np.float64)
        xy = np.column_stack([x.ravel(), np.asarray(y, dtype=np.float64).ravel()])
        out = np.full(len(xy), np.inf)
        boxes = [(cx, cy, length, width, ang, rise > 0) for cx, cy, length, width, ang, _, rise in self.buildings]
        boxes += [(cx, cy, length, width, ang, False) for cx, cy, length, width, ang in self.cars]
        for cx, cy, length, width, ang, ridge in boxes:
            u, v = _frame(xy, cx, cy, ang)
            du, dv = np.abs(u) - 0.5 * length, np.abs(v) - 0.5 * width
            outline = np.where((du <= 0) & (dv <= 0), np.minimum(-du, -dv),
                               np.hypot(np.maximum(du, 0.0), np.maximum(dv, 0.0)))
            out = np.minimum(out, outline)
            if ridge:
                out = np.minimum(out, np.hypot(np.maximum(du, 0.0), v))
        return out.reshape(x.shape)

    def _top(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(height, class, gradient (..., 2)) of the top surface at local (x, y): the highest of terrain and objects."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        z = self.terrain(x, y)
        cls = np.full(x.shape, 2, dtype=np.uint8)
        xy = np.column_stack([x.ravel(), y.ravel()])
        zf, cf = z.ravel(), cls.ravel()
        gf = self._terrain_gradient(xy[:, 0], xy[:, 1])
        lo, hi = xy.min(0) if len(xy) else (0, 0), xy.max(0) if len(xy) else (0, 0)
        for cx, cy, length, width, ang, eave, rise in self.buildings:
            r = 0.5 * math.hypot(length, width)
            if cx + r < lo[0] or cx - r > hi[0] or cy + r < lo[1] or cy - r > hi[1]:
                continue
            u, v = _frame(xy, cx, cy, ang)
            inside = (np.abs(u) <= 0.5 * length) & (np.abs(v) <= 0.5 * width)
            if not inside.any():
                continue
            base = float(self.terrain(np.array([cx]), np.array([cy]))[0])
            roof = base + eave + rise * (1.0 - np.abs(v[inside]) / (0.5 * width))
            on = roof >= zf[inside]
            idx = np.flatnonzero(inside)[on]
            zf[idx] = roof[on]
            cf[idx] = 6
            # d|v|/d(x, y) = sign(v) (-sin, cos): the roof falls away from the ridge
            slope = -rise / (0.5 * width) * np.sign(v[idx])
            gf[idx] = slope[:, None] * np.array([-math.sin(ang), math.cos(ang)])
        for cx, cy, trunk, rad in self.trees:
            if cx + rad < lo[0] or cx - rad > hi[0] or cy + rad < lo[1] or cy - rad > hi[1]:
                continue
            d2 = (xy[:, 0] - cx) ** 2 + (xy[:, 1] - cy) ** 2
            inside = d2 < rad * rad
            if not inside.any():
                continue
            base = float(self.terrain(np.array([cx]), np.array([cy]))[0])
            top = base + trunk + np.sqrt(rad * rad - d2[inside])
            hit = top > zf[inside]
            idx = np.flatnonzero(inside)[hit]
            zf[idx], cf[idx] = top[hit], 5
            h = np.sqrt(rad * rad - d2[idx])[:, None]
            gf[idx] = -(xy[idx] - [cx, cy]) / np.maximum(h, 1e-9)
        for cx, cy, length, width, ang in self.cars:
            if cx + 3 < lo[0] or cx - 3 > hi[0] or cy + 3 < lo[1] or cy - 3 > hi[1]:
                continue
            u, v = _frame(xy, cx, cy, ang)
            inside = (np.abs(u) <= 0.5 * length) & (np.abs(v) <= 0.5 * width)
            if not inside.any():
                continue
            top = self.terrain(xy[inside, 0], xy[inside, 1]) + 1.5
            hit = top > zf[inside]
            idx = np.flatnonzero(inside)[hit]
            zf[idx], cf[idx] = top[hit], 1
            gf[idx] = self._terrain_gradient(xy[idx, 0], xy[idx, 1])
        return zf.reshape(x.shape), cf.reshape(x.shape), gf.reshape(x.shape + (2,))

    def _terrain_gradient(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(m, 2) d terrain / d(x, y) of :meth:`terrain`."""
        k = 2 * math.pi / 400.0
        ph = (self.seed % 7) * 0.7
        gx = 0.01 + 2.0 * k * np.cos(k * x + ph) * np.cos(0.8 * k * y)
        gy = 0.005 - 1.6 * k * np.sin(k * x + ph) * np.sin(0.8 * k * y) + 0.8 * 2.3 * k * np.cos(2.3 * k * y + ph)
        return np.column_stack([gx, gy])

    def truth_points(self, n: int, seed: int = 1, margin: float = 0.0) -> np.ndarray:
        """(n, 3) random points of the top surface, world coordinates (``margin`` metres off the block's edges)."""
        rng = np.random.default_rng(seed)
        x, y = rng.uniform(margin, self.side - margin, (2, n))
        z, _ = self.height(x, y)
        return np.column_stack([x, y, z]) + np.asarray(self.origin)

    # ---- sampling ----------------------------------------------------------------------------------------

    def sample_strips(self, strip: float = 25.0, density: float = DENSITY, noise: float = RANGE_NOISE):
        """Yield (points (m, 3) world, classes (m,)) strip by strip in y: a jittered grid of pitch
        1/sqrt(density), the top surface's height plus vertical Gaussian noise."""
        rng = np.random.default_rng(self.seed + 1000)
        pitch = 1.0 / math.sqrt(density)
        nx = round(self.side / pitch)
        gx = (np.arange(nx) + 0.5) * pitch
        rows_per = max(1, round(strip / pitch))
        ny = round(self.side / pitch)
        for r0 in range(0, ny, rows_per):
            gy = (np.arange(r0, min(ny, r0 + rows_per)) + 0.5) * pitch
            X, Y = np.meshgrid(gx, gy)
            X = X.ravel() + rng.uniform(-0.4, 0.4, X.size) * pitch
            Y = Y.ravel() + rng.uniform(-0.4, 0.4, Y.size) * pitch
            Z, C = self.height(X, Y)
            Z = Z + rng.normal(0.0, noise, Z.size)
            yield np.column_stack([X, Y, Z]) + np.asarray(self.origin), C


def _frame(xy: np.ndarray, cx: float, cy: float, ang: float) -> tuple[np.ndarray, np.ndarray]:
    dx, dy = xy[:, 0] - cx, xy[:, 1] - cy
    c, s = math.cos(ang), math.sin(ang)
    return c * dx + s * dy, -s * dx + c * dy


def side_for(n_points: int, density: float = DENSITY) -> float:
    """The side (m) of a square block holding about ``n_points`` at ``density``."""
    return math.sqrt(n_points / density)


def make_points(n_points: int, seed: int = 0, *, density: float = DENSITY, origin=ORIGIN,
                noise: float = RANGE_NOISE) -> tuple[np.ndarray, SurveyBlock]:
    """(points (n, 3) world, block) of a block of about ``n_points`` points with ``noise`` metres of vertical range
    noise, in memory (small blocks, tests, benchmarks)."""
    blk = SurveyBlock.make(side_for(n_points, density), seed, origin)
    pts = np.concatenate([p for p, _ in blk.sample_strips(density=density, noise=noise)])
    return pts, blk


def write_block(path: str | Path, n_points: int, seed: int = 0, *, density: float = DENSITY, origin=ORIGIN,
                noise: float = RANGE_NOISE) -> SurveyBlock:
    """Write a block of about ``n_points`` points as LAS/LAZ (by suffix; 1 mm scale, WKT CRS, classes), strip by
    strip (memory stays one strip), with ``noise`` metres of vertical range noise. Returns the block (its truth)."""
    import laspy
    from laspy.vlrs.known import WktCoordinateSystemVlr

    path = Path(path)
    blk = SurveyBlock.make(side_for(n_points, density), seed, origin)
    hdr = laspy.LasHeader(version="1.4", point_format=6)
    hdr.scales = np.array([0.001, 0.001, 0.001])
    hdr.offsets = np.floor(np.asarray(origin, dtype=np.float64))
    hdr.global_encoding.wkt = True
    hdr.vlrs.append(WktCoordinateSystemVlr(UTM32N_WKT))
    tmp = path.with_name(f".{path.name}.partial")
    with laspy.open(tmp, mode="w", header=hdr, do_compress=path.suffix.lower() == ".laz") as w:
        for pts, cls in blk.sample_strips(density=density, noise=noise):
            rec = laspy.ScaleAwarePointRecord.zeros(len(pts), header=hdr)
            rec.x, rec.y, rec.z = pts[:, 0], pts[:, 1], pts[:, 2]
            rec.classification = cls
            rec.return_number = np.ones(len(pts), dtype=np.uint8)
            rec.number_of_returns = np.ones(len(pts), dtype=np.uint8)
            w.write_points(rec)
    tmp.replace(path)
    return blk
