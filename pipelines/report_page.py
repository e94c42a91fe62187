"""A run's 3D report page: ``report.html``, one self-contained file that opens from disk with no network.

The page holds the mesh coloured by a per-vertex figure (with a colour bar in the report's units and the invented
area in a colour of its own), a sample of the cloud, the normals as short glyphs on a sample (flipped ones marked),
a toggle per layer, a camera fitted to the data (orbit, pan and zoom by mouse and touch: three.js's
``OrbitControls``), and beside the view the run's figures, its stage times and links to its files; a tiled run adds
an overview of its tile grid with each tile's figures on hover or click.

Everything is inside the one file: the viewer (three.js r170 from its npm release, vendored in
``pipelines/report_assets/`` with its MIT licence) as ``data:`` modules of an import map, and the geometry as
base64 arrays in a JSON ``<script>`` (a ``file://`` page may not ``fetch`` its sibling files in Chromium).
Positions are quantised to 16 bits over the data's bounding box (1/65535 of its longest side), colours are 8-bit
sRGB computed here (:func:`value_colors`), so a 500,000-face mesh and a 200,000-point sample take about 15 MB.
Meshes above ``max_faces`` are shown decimated by vertex clustering (:func:`cluster_vertices`, numpy; near
linear time, where Open3D's quadric decimation of a 1M-face mesh takes minutes), with each cluster's mean value and
the invented flag kept by every face standing for an invented one; the full mesh stays in ``mesh.ply``. The page says so, and gives
every sample's size.

Entry points: :func:`write_report_page` (arrays in, page out), :func:`page_for_reconstruction` and
:func:`page_for_denoise` (a job's result in), :func:`tiles_from_json` (the tiled job's ``tiles.json`` entries).
"""

from __future__ import annotations

import base64
import html
import json
import math
import urllib.parse
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from adafit.geometry.knn import query_tree

ASSETS = Path(__file__).with_name("report_assets")
THREE_VERSION = "0.170.0"
PAGE_NAME = "report.html"

#: matplotlib's viridis at 17 even stops (sRGB, 0-255): the value colours, the same on the page's colour bar.
VIRIDIS = np.array([(68, 1, 84), (72, 24, 106), (71, 45, 123), (66, 64, 134), (59, 82, 139), (51, 99, 141),
                    (44, 114, 142), (38, 130, 142), (33, 145, 140), (31, 160, 136), (40, 174, 128), (63, 188, 115),
                    (94, 201, 98), (132, 212, 75), (173, 220, 48), (216, 226, 25), (253, 231, 37)], dtype=np.float64)
#: the invented area's colour (a pink-red viridis never reaches), values without a number, cloud without colours
INVENTED_RGB = (230, 0, 126)
MISSING_RGB = (150, 150, 150)
CLOUD_RGB = (110, 110, 120)
#: normals' glyphs: agreeing with the truth (or no truth) and flipped against it
NORMAL_RGB = (40, 40, 40)
FLIPPED_RGB = (255, 90, 0)
BACKGROUND_RGB = (244, 244, 246)
LAYERS = ("mesh", "invented", "points", "extra", "normals", "tiles")


def hex_rgb(rgb) -> str:
    return "#{:02x}{:02x}{:02x}".format(*(int(c) for c in rgb))


# ---------------------------------------------------------------------------------------------------------------
# colours


def colour_range(values, vmin: float | None = None, vmax: float | None = None) -> tuple[float, float]:
    """The colour bar's range: ``vmin`` default 0 for non-negative values, else the 2% quantile; ``vmax`` default
    the 98% quantile of the finite values; an empty or flat range becomes [vmin, vmin + 1]."""
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if vmin is None:
        vmin = 0.0 if (len(v) == 0 or v.min() >= 0) else float(np.quantile(v, 0.02))
    if vmax is None:
        vmax = float(np.quantile(v, 0.98)) if len(v) else vmin + 1.0
    vmin, vmax = float(vmin), float(vmax)
    if not (math.isfinite(vmin) and math.isfinite(vmax)) or vmax <= vmin:
        vmin = vmin if math.isfinite(vmin) else 0.0
        vmax = vmin + (abs(vmin) if vmin else 1.0)
    return vmin, vmax


def value_colors(values, vmin: float, vmax: float) -> np.ndarray:
    """(n,) values -> (n, 3) uint8 sRGB on :data:`VIRIDIS` over [vmin, vmax] (clipped at both ends; NaN: grey)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    t = np.clip((v - vmin) / (vmax - vmin), 0.0, 1.0) * (len(VIRIDIS) - 1)
    ok = np.isfinite(t)
    t = np.where(ok, t, 0.0)
    i = np.minimum(t.astype(np.int64), len(VIRIDIS) - 2)
    w = (t - i)[:, None]
    rgb = VIRIDIS[i] * (1 - w) + VIRIDIS[i + 1] * w
    rgb[~ok] = MISSING_RGB
    return np.round(rgb).astype(np.uint8)


def colour_bar_css() -> str:
    """The CSS gradient of :data:`VIRIDIS` (left: vmin, right: vmax)."""
    n = len(VIRIDIS) - 1
    return "linear-gradient(to right, " + ", ".join(
        f"{hex_rgb(c)} {100 * k / n:.2f}%" for k, c in enumerate(VIRIDIS)) + ")"


# ---------------------------------------------------------------------------------------------------------------
# decimation and samples


def face_mask_of(mask, n_vertices: int, faces: np.ndarray) -> np.ndarray | None:
    """A per-face bool mask from ``mask`` given per face (f,) or per vertex (v,): a face whose three vertices are
    all flagged is flagged."""
    if mask is None:
        return None
    m = np.asarray(mask, dtype=bool).ravel()
    if len(m) == len(faces):
        return m
    if len(m) == n_vertices:
        return m[faces].all(1) if len(faces) else np.zeros(0, dtype=bool)
    raise ValueError(f"invented_mask: expected one flag per face ({len(faces)}) or per vertex ({n_vertices}), got {len(m)}")


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, voxel: float, values: np.ndarray | None = None,
                     face_mask: np.ndarray | None = None):
    """Vertex clustering at ``voxel``: the vertices of each voxel merged into their mean, faces that collapse
    dropped and duplicates kept once (the first one's winding). Per-vertex ``values`` become their cluster's mean; a
    new face is flagged in ``face_mask`` when any original face it stands for was. Returns (vertices, faces,
    values, face_mask)."""
    v = np.asarray(vertices, dtype=np.float64)
    key = np.floor((v - v.min(0)) / voxel).astype(np.int64)
    dims = key.max(0) + 1
    lin = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
    _, inv = np.unique(lin, return_inverse=True)
    inv = inv.ravel()
    cnt = np.bincount(inv).astype(np.float64)
    nv = np.stack([np.bincount(inv, weights=v[:, k]) for k in range(3)], 1) / cnt[:, None]
    nf = inv[np.asarray(faces, dtype=np.int64)]
    ok = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])
    nf = nf[ok]
    srt = np.sort(nf, axis=1)
    n = len(nv)
    if n < 2_000_000:  # n**3 fits an int64
        _, first, finv = np.unique((srt[:, 0] * n + srt[:, 1]) * n + srt[:, 2], return_index=True, return_inverse=True)
    else:
        _, first, finv = np.unique(srt, axis=0, return_index=True, return_inverse=True)
    finv = finv.ravel()
    vals = None if values is None else np.bincount(inv, weights=np.asarray(values, dtype=np.float64)) / cnt
    mask = None
    if face_mask is not None:
        mask = np.bincount(finv, weights=np.asarray(face_mask, dtype=np.float64)[ok], minlength=len(first)) > 0
    return nv, nf[first], vals, mask


def decimate(vertices: np.ndarray, faces: np.ndarray, values: np.ndarray | None, face_mask: np.ndarray | None,
             max_faces: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, str]:
    """At most ``max_faces`` faces of a mesh for showing: (vertices, faces, values, face_mask, how).

    Vertex clustering (:func:`cluster_vertices`, linear in the mesh but for a sort: quadric decimation of a
    1M-face Poisson mesh takes minutes) at a voxel chosen for about ``max_faces`` faces, coarsened until the
    budget holds; values are their cluster's mean and the invented flag is kept by every face that stands for an
    invented one, so the invented region keeps its place (give or take one voxel). Should the budget still not
    hold, a uniform sample of faces cuts it. ``how`` says what was done, for the page."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) <= max_faces:
        return v, f, values, face_mask, "none"
    tri = v[f]
    area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    del tri
    voxel = math.sqrt(2.0 * area / max_faces) * 1.1  # a surface meshed at a voxel h has about 2 area / h^2 faces
    dv, df, dvals, dmask = v, f, values, face_mask
    for _ in range(6):
        dv, df, dvals, dmask = cluster_vertices(v, f, voxel, values, face_mask)
        if len(df) <= max_faces:
            break
        voxel *= math.sqrt(len(df) / max_faces) * 1.05
    how = f"vertex clustering (voxel {voxel:.4g})"
    if len(df) > max_faces:
        keep = np.sort(np.random.default_rng(0).choice(len(df), max_faces, replace=False))
        df = df[keep]
        dmask = None if dmask is None else dmask[keep]
        how += " then a uniform sample of faces"
    used = np.unique(df)
    remap = np.full(len(dv), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return dv[used], remap[df], None if dvals is None else dvals[used], dmask, how


def sample_rows(n: int, k: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of a uniform sample of ``k`` of ``n`` rows (all rows when ``n <= k``)."""
    if n <= k:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, k, replace=False))


# ---------------------------------------------------------------------------------------------------------------
# encoding


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


class _Frame:
    """Positions quantised to uint16 over the data's bounding box (uniform step: 1/65535 of the longest side),
    relative to the box's centre (``origin``), so that far-from-origin survey coordinates stay exact enough."""

    def __init__(self, arrays: list[np.ndarray]):
        los, his = [], []
        for a in arrays:
            if a is None or not len(a):
                continue
            p = np.asarray(a, dtype=np.float64).reshape(-1, 3)
            lo, hi = p.min(0), p.max(0)
            if not (np.isfinite(lo).all() and np.isfinite(hi).all()):  # the jobs' clouds are finite: rarely taken
                p = p[np.isfinite(p).all(1)]
                if not len(p):
                    continue
                lo, hi = p.min(0), p.max(0)
            los.append(lo)
            his.append(hi)
        lo, hi = (np.min(los, axis=0), np.max(his, axis=0)) if los else (np.zeros(3), np.ones(3))
        self.origin = (lo + hi) / 2
        self.lo = lo - self.origin
        ext = float((hi - lo).max())
        self.step = (ext if ext > 0 else 1.0) / 65535.0

    def encode(self, p: np.ndarray) -> str:
        q = np.round((np.asarray(p, dtype=np.float64) - self.origin - self.lo) / self.step)
        return _b64(np.clip(np.nan_to_num(q), 0, 65535), "<u2")

    def to_dict(self) -> dict:
        return {"origin": self.origin.tolist(), "lo": self.lo.tolist(), "step": self.step}


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return f"{int(v):,}"
    if isinstance(v, float | np.floating):
        v = float(v)
        if not math.isfinite(v):
            return str(v)
        if v == 0:
            return "0"
        if abs(v) >= 1e5 or abs(v) < 1e-3:
            return f"{v:.4g}"
        return f"{v:.4g}" if abs(v) < 1 else f"{v:,.{max(0, 3 - math.floor(math.log10(abs(v))))}f}"
    return str(v)


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def _rows(figures: Mapping, depth: int = 0) -> list[str]:
    out = []
    for k, v in figures.items():
        if isinstance(v, Mapping):
            out.append(f'<tr class="sub"><th colspan="2" style="padding-left:{0.3 + depth}em">{html.escape(str(k))}</th></tr>')
            out += _rows(v, depth + 1)
        else:
            out.append(f'<tr><td style="padding-left:{0.3 + depth}em">{html.escape(str(k))}</td>'
                       f"<td>{html.escape(_fmt(v))}</td></tr>")
    return out


def _check_link(link: str) -> str:
    p = Path(link)
    if p.is_absolute() or ".." in p.parts or "://" in link or link.startswith(("/", "\\")):
        raise ValueError(f"links: expected paths relative to the run folder, got {link!r}")
    return link


# ---------------------------------------------------------------------------------------------------------------
# the page


def write_report_page(folder: Path, *, title: str, mesh_vertices=None, mesh_faces=None, mesh_values=None,
                      value_label: str = "value", value_unit: str = "", invented_mask=None, points=None,
                      point_values=None, normals=None, flipped=None, figures: dict | None = None,
                      stage_seconds: dict | None = None, links: Sequence[str] = (), tiles: list[dict] | None = None,
                      max_faces: int = 500_000, max_points: int = 200_000, max_normals: int = 20_000,
                      vmin: float | None = None, vmax: float | None = None, point_colors=None,
                      extra_points: Mapping[str, np.ndarray] | None = None,
                      extra_colors: Mapping[str, Sequence[int]] | None = None, notes: Sequence[str] = (),
                      invented_label: str = "invented area", camera: Mapping | None = None,
                      visible: Sequence[str] | None = None, seed: int = 0,
                      shown_of: tuple[int, str] | None = None) -> Path:
    """Write ``folder/report.html``: the run in 3D, self-contained (opens from disk with no network). Returns its path.

    mesh_vertices (v, 3), mesh_faces (f, 3), mesh_values (v,): the mesh coloured by ``mesh_values`` (viridis over
        [vmin, vmax], :func:`colour_range`'s defaults), the colour bar labelled ``value_label`` (``value_unit``);
        none, or no faces: the page says there is no mesh. Above ``max_faces`` faces it is shown decimated.
    invented_mask : (f,) or (v,) bool, the invented area, drawn in :data:`INVENTED_RGB` (its own toggle)
    points (n, 3): the cloud, a sample of ``max_points``; coloured by ``point_values`` (n,) on the same bar when
        given (a run without a mesh: the bar is the points'), else by ``point_colors`` (n, 3) uint8, else grey
    extra_points : more clouds by name (e.g. the noisy input of a denoising), sampled like ``points``, grey
    extra_colors : name -> sRGB (0-255) for some of ``extra_points``: that cloud is drawn in this colour and larger,
        with a swatch in the legend (points marked on the cloud, e.g. the worst 1% of a figure)
    normals (n, 3) of ``points``: short glyphs on a sample of ``max_normals`` (every flipped one where ``flipped``
        (n,) bool is given, up to half the glyphs), flipped ones in :data:`FLIPPED_RGB`
    figures : name -> value (a nested dict is a sub-table); stage_seconds : stage -> seconds
    links : files of the run folder (relative paths), linked from the table with their sizes
    tiles : for a tiled run, dicts with ``name``, ``bounds`` (xmin, ymin, xmax, ymax in the input's coordinates),
        ``figures`` (dict) and optionally ``link``: an overview of the grid in the panel, each tile's figures on
        hover or click, and the grid drawn in the view
    camera : ``{"direction": (3,), "up": (3,)}``, the direction from the data's centre toward the camera (default
        from +z, tilted) and the view's up vector (default +y)
    visible : the layers shown on opening, of ``mesh``, ``invented``, ``points``, ``extra``, ``normals``, ``tiles``
        (default: mesh, invented and tiles with a mesh, else the points); a page URL's ``#layers=mesh,normals``
        overrides it
    notes : lines shown under the title (what is missing, what the colours mean)
    shown_of : (the full mesh's face count, how it was decimated) where the mesh given is already a decimated
        copy (a tiled run's, decimated tile by tile); the page says so
    """
    from adafit.data.io import atomic_path

    folder = Path(folder)
    figures = dict(figures or {})
    stage_seconds = dict(stage_seconds or {})
    links = [_check_link(str(x)) for x in links]
    notes = list(notes)
    v = None if mesh_vertices is None else np.asarray(mesh_vertices, dtype=np.float64).reshape(-1, 3)
    f = None if mesh_faces is None else np.asarray(mesh_faces, dtype=np.int64).reshape(-1, 3)
    has_mesh = v is not None and f is not None and len(f) > 0 and len(v) > 0
    if has_mesh and len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"mesh_faces: expected vertex indices in [0, {len(v)}), got {f.min()} .. {f.max()}")
    vals = None
    if has_mesh and mesh_values is not None:
        vals = np.asarray(mesh_values, dtype=np.float64).ravel()
        if len(vals) != len(v):
            raise ValueError(f"mesh_values: expected one value per vertex ({len(v)}), got {len(vals)}")
    fmask = face_mask_of(invented_mask, len(v), f) if has_mesh else None
    pts = None if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts is not None and len(pts) == 0:
        pts = None
    pvals = None if point_values is None or pts is None else np.asarray(point_values, dtype=np.float64).ravel()
    if pvals is not None and len(pvals) != len(pts):
        raise ValueError(f"point_values: expected one value per point ({len(pts)}), got {len(pvals)}")
    bar_values = vals if vals is not None else pvals
    lo, hi = colour_range(bar_values if bar_values is not None else [], vmin, vmax)
    frame = _Frame([v if has_mesh else None, pts, *(extra_points or {}).values()])
    data: dict = {"frame": frame.to_dict(), "mesh": None, "points": None, "extra": [], "normals": None, "tiles": [],
                  "colors": {"invented": hex_rgb(INVENTED_RGB), "normal": hex_rgb(NORMAL_RGB),
                             "flipped": hex_rgb(FLIPPED_RGB), "background": hex_rgb(BACKGROUND_RGB)}}
    samples: list[str] = []

    if has_mesh:
        n_faces_full = len(f)
        dv, df, dvals, dmask, how = decimate(v, f, vals, fmask, max_faces)
        if shown_of is not None:
            n_faces_full, how = int(shown_of[0]), (shown_of[1] if how == "none" else f"{shown_of[1]}, then {how}")
        cols = value_colors(dvals, lo, hi) if dvals is not None else np.tile(np.uint8(MISSING_RGB), (len(dv), 1))
        inv = np.zeros(len(df), dtype=bool) if dmask is None else np.asarray(dmask, dtype=bool)
        order = np.argsort(inv, kind="stable")  # the invented faces last: one draw group each
        df = df[order]
        data["mesh"] = {"positions": frame.encode(dv), "count": len(dv),
                        "index": _b64(df.ravel(), "<u4" if len(dv) > 65535 else "<u2"),
                        "index_bytes": 4 if len(dv) > 65535 else 2, "faces": len(df), "invented": int(inv.sum()),
                        "colors": _b64(cols, "u1")}
        shown = (f"Mesh: {n_faces_full:,} faces; all shown." if how == "none" else
                 f"Mesh: {n_faces_full:,} faces; shown decimated to {len(df):,} faces by {how} (the full mesh is "
                 "in mesh.ply).")
        samples.append(shown)
        if fmask is not None:
            samples.append(f"Invented area: {int(fmask.sum()):,} of {n_faces_full:,} faces ({int(inv.sum()):,} shown).")
    else:
        notes.append("No mesh in this run" + ("" if v is None or f is None else " (the mesh has no faces)") + ".")

    if pts is not None:
        rows = sample_rows(len(pts), max_points, seed)
        if pvals is not None:
            pc = value_colors(pvals[rows], lo, hi)
        elif point_colors is not None:
            pc = np.asarray(point_colors)[rows].astype(np.uint8).reshape(-1, 3)
        else:
            pc = np.tile(np.uint8(CLOUD_RGB), (len(rows), 1))
        data["points"] = {"positions": frame.encode(pts[rows]), "count": len(rows), "colors": _b64(pc, "u1")}
        samples.append(f"Cloud: {len(pts):,} points; shown: "
                       + ("all." if len(rows) == len(pts) else f"a uniform sample of {len(rows):,}."))
        for name, extra in (extra_points or {}).items():
            e = np.asarray(extra, dtype=np.float64).reshape(-1, 3)
            er = rows if len(e) == len(pts) else sample_rows(len(e), max_points, seed)
            col = (extra_colors or {}).get(name)
            data["extra"].append({"name": str(name), "positions": frame.encode(e[er]), "count": len(er),
                                  "color": None if col is None else hex_rgb(col)})
            samples.append(f"{name}: {len(e):,} points; shown: " + ("all." if len(er) == len(e) else f"{len(er):,}."))
        if normals is not None:
            nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
            if len(nrm) != len(pts):
                raise ValueError(f"normals: expected one per point ({len(pts)}), got {len(nrm)}")
            flip = None if flipped is None else np.asarray(flipped, dtype=bool).ravel()
            if flip is not None and len(flip) != len(pts):
                raise ValueError(f"flipped: expected one flag per point ({len(pts)}), got {len(flip)}")
            if flip is None:
                nrows = sample_rows(len(pts), max_normals, seed + 1)
            else:
                fl, ok = np.flatnonzero(flip), np.flatnonzero(~flip)
                fl = fl[sample_rows(len(fl), max_normals // 2, seed + 1)]
                ok = ok[sample_rows(len(ok), max_normals - len(fl), seed + 2)]
                nrows = np.sort(np.concatenate([fl, ok]))
            unit = nrm[nrows] / np.maximum(np.linalg.norm(nrm[nrows], axis=1, keepdims=True), 1e-12)
            ext = float(frame.step * 65535)  # glyphs about as long as the gaps between them, within 0.4-3% of the box
            length = float(min(max(0.8 * ext / math.sqrt(max(len(nrows), 1)), ext * 0.004), ext * 0.03))
            data["normals"] = {"positions": frame.encode(pts[nrows]), "count": len(nrows), "length": length,
                               "dirs": _b64(np.round(np.nan_to_num(unit) * 127), "i1"),
                               "flipped": None if flip is None else _b64(flip[nrows], "u1")}
            line = f"Normals: {len(nrows):,} glyphs of {len(pts):,} points"
            if flip is not None:
                nf = int(flip.sum())
                line += (f"; flipped against the truth: {nf:,} ({100 * nf / max(len(flip), 1):.2f}%), {int(flip[nrows].sum()):,} "
                         "of them drawn (flipped ones are drawn first, up to half the glyphs).")
            else:
                line += "; no true normals to mark flipped ones against."
            samples.append(line)
        else:
            notes.append("No normals in this run.")
    else:
        notes.append("No cloud in this run.")

    tile_html = ""
    if tiles:
        rects = []
        for i, t in enumerate(tiles):
            b = [float(x) for x in t["bounds"]]
            o = frame.origin
            data["tiles"].append({"name": str(t.get("name", i)), "bounds": [b[0] - o[0], b[1] - o[1], b[2] - o[0], b[3] - o[1]],
                                  "z": float(frame.lo[2]), "skipped": bool(t.get("skipped", False))})
            rects.append((i, t, b))
        x0 = min(b[0] for _, _, b in rects)
        y0 = min(b[1] for _, _, b in rects)
        x1 = max(b[2] for _, _, b in rects)
        y1 = max(b[3] for _, _, b in rects)
        w, h = max(x1 - x0, 1e-9), max(y1 - y0, 1e-9)
        svg = [f'<svg id="tilegrid" viewBox="0 0 {w:.6g} {h:.6g}" preserveAspectRatio="xMidYMid meet">']
        for i, t, b in rects:
            cls = "tile skipped" if t.get("skipped") else "tile"
            svg.append(f'<rect class="{cls}" data-i="{i}" x="{b[0] - x0:.6g}" y="{y1 - b[3]:.6g}" width="{b[2] - b[0]:.6g}" '
                       f'height="{b[3] - b[1]:.6g}"><title>{html.escape(str(t.get("name", i)))}</title></rect>')
        svg.append("</svg>")
        infos = []
        for i, t, _ in rects:
            link = t.get("link")
            head = html.escape(str(t.get("name", i)))
            if link:
                head = f'<a href="{urllib.parse.quote(_check_link(str(link)))}">{head}</a>'
            infos.append(f'<div class="tileinfo" id="tile-{i}" hidden><b>{head}</b><table>'
                         + "".join(_rows(t.get("figures") or {})) + "</table></div>")
        tile_html = ("<h2>Tiles</h2><p class=\"small\">" f"{len(tiles)} tiles; hover or click one for its figures.</p>"
                     + "".join(svg) + "".join(infos))

    layers_default = list(visible) if visible is not None else (
        ["mesh", "invented", "tiles"] if has_mesh else ["points", "tiles"])
    cam = dict(camera or {})
    data["camera"] = {"direction": list(map(float, cam.get("direction", (0.35, -0.55, 1.0)))),
                      "up": list(map(float, cam.get("up", (0.0, 1.0, 0.0))))}
    data["visible"] = layers_default

    page = _page_html(title=title, data=data, figures=figures, stage_seconds=stage_seconds, links=links,
                      folder=folder, notes=notes, samples=samples, bar=(lo, hi), value_label=value_label,
                      value_unit=value_unit, bar_for="mesh" if vals is not None else "points" if pvals is not None else None,
                      invented=fmask is not None, invented_label=invented_label, tile_html=tile_html,
                      layers=_layer_toggles(data, layers_default))
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / PAGE_NAME
    with atomic_path(out) as tmp:
        Path(tmp).write_text(page, encoding="utf-8")
    return out


def _layer_toggles(data: dict, visible: list[str]) -> str:
    items = []
    if data["mesh"] is not None:
        items.append(("mesh", "mesh"))
        if data["mesh"]["invented"]:
            items.append(("invented", "invented area"))
    if data["points"] is not None:
        items.append(("points", "cloud sample"))
    for k, e in enumerate(data["extra"]):
        items.append((f"extra{k}", html.escape(e["name"])))
    if data["normals"] is not None:
        items.append(("normals", "normals"))
    if data["tiles"]:
        items.append(("tiles", "tile grid"))
    return "".join(f'<label><input type="checkbox" data-layer="{k}"{" checked" if (k in visible or (k.startswith("extra") and "extra" in visible)) else ""}> '
                   f"{name}</label>" for k, name in items)


def _module_url(path: Path) -> str:
    return "data:text/javascript;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


CSS = """
*{box-sizing:border-box}html,body{margin:0;height:100%;font:13px/1.35 system-ui,-apple-system,"Segoe UI",sans-serif;color:#222}
body{display:flex;background:#fff}
#view{position:relative;flex:1 1 auto;min-width:0;height:100%;background:BG}
#view canvas{display:block;width:100%;height:100%;touch-action:none}
#msg{position:absolute;left:0;right:0;top:45%;text-align:center;color:#555;padding:0 2em}
#panel{flex:0 0 380px;height:100%;overflow:auto;padding:10px 14px;border-left:1px solid #ccc}
h1{font-size:15px;margin:0 0 6px}h2{font-size:13px;margin:12px 0 4px;border-bottom:1px solid #ddd}
table{border-collapse:collapse;width:100%}td,th{padding:1px 4px;vertical-align:top;text-align:left}
td+td{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}tr.sub th{font-weight:600;color:#444}
.small{font-size:12px;color:#555;margin:3px 0}.bar{height:14px;border:1px solid #888;margin-top:3px}
.ticks{display:flex;justify-content:space-between;font-size:11px}.sw{display:inline-block;width:12px;height:12px;
border:1px solid #888;vertical-align:-2px;margin-right:4px}#layers label{display:inline-block;margin:2px 10px 2px 0}
#tilegrid{width:100%;max-height:260px;background:#fafafa;border:1px solid #ccc}
rect.tile{fill:#cfe3f7;stroke:#345;stroke-width:0.4%;vector-effect:non-scaling-stroke;cursor:pointer}
rect.tile:hover,rect.tile.sel{fill:#f7d77a}rect.tile.skipped{fill:#ddd}.tileinfo{margin-top:6px}
button{font:inherit;margin-top:4px}
"""


def _page_html(*, title, data, figures, stage_seconds, links, folder, notes, samples, bar, value_label, value_unit,
               bar_for, invented, invented_label, tile_html, layers) -> str:
    esc = html.escape
    fig_rows = "".join(_rows(figures)) or '<tr><td colspan="2">no figures</td></tr>'
    total = sum(float(s) for s in stage_seconds.values() if isinstance(s, int | float))
    stage_rows = "".join(f"<tr><td>{esc(str(k))}</td><td>{float(s):.2f} s</td></tr>" for k, s in stage_seconds.items())
    if stage_rows:
        stage_rows += f"<tr><td><b>sum</b></td><td><b>{total:.2f} s</b></td></tr>"
    link_rows = []
    for name in links:
        p = folder / name
        size = f" ({_size(p.stat().st_size)})" if p.is_file() else ""
        link_rows.append(f'<li><a href="{urllib.parse.quote(name)}">{esc(name)}</a>{size}</li>')
    lo, hi = bar
    unit = f" ({esc(value_unit)})" if value_unit else ""
    mid = (lo + hi) / 2
    if bar_for is not None:
        colour_bar = (f'<h2>Colours</h2><div class="small">{bar_for}: {esc(value_label)}{unit}; values beyond the ends are '
                      f'clipped</div><div class="bar" style="background:{colour_bar_css()}"></div><div class="ticks">'
                      f"<span>{_fmt(lo)}</span><span>{_fmt(mid)}</span><span>&ge; {_fmt(hi)}</span></div>")
    else:
        colour_bar = '<h2>Colours</h2><div class="small">No per-vertex or per-point figure to colour by.</div>'
    if invented:
        colour_bar += (f'<div class="small"><span class="sw" style="background:{hex_rgb(INVENTED_RGB)}"></span>'
                       f"{esc(invented_label)}</div>")
    for e in data["extra"]:
        if e.get("color"):
            colour_bar += (f'<div class="small"><span class="sw" style="background:{e["color"]}"></span>'
                           f'{esc(e["name"])} (drawn larger)</div>')
    if data["normals"] is not None:
        colour_bar += f'<div class="small"><span class="sw" style="background:{hex_rgb(NORMAL_RGB)}"></span>normal'
        if data["normals"]["flipped"] is not None:
            colour_bar += (f' <span class="sw" style="background:{hex_rgb(FLIPPED_RGB)}; margin-left:8px"></span>flipped '
                           "against the truth")
        colour_bar += "</div>"
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    importmap = json.dumps({"imports": {
        "three": _module_url(ASSETS / "three.module.min.js"),
        "three/addons/controls/OrbitControls.js": _module_url(ASSETS / "OrbitControls.js")}})
    script = (ASSETS / "report.js").read_text(encoding="utf-8")
    notes_html = "".join(f'<p class="small">{esc(n)}</p>' for n in notes)
    samples_html = "".join(f'<p class="small">{esc(s)}</p>' for s in samples)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{esc(title)}</title>
<script>
window.__reportErrors = [];
(function () {{
  function note(m) {{ window.__reportErrors.push(String(m)); document.documentElement.dataset.errors = window.__reportErrors.join(' | '); }}
  window.addEventListener('error', function (e) {{ note(e.message || (e.target && (e.target.src || e.target.href)) || 'error'); }}, true);
  window.addEventListener('unhandledrejection', function (e) {{ note(e.reason && e.reason.message || e.reason); }});
  var err = console.error.bind(console);
  console.error = function () {{ note(Array.prototype.join.call(arguments, ' ')); err.apply(null, arguments); }};
}})();
</script>
<style>{CSS.replace("BG", hex_rgb(BACKGROUND_RGB))}</style>
<script type="importmap">{importmap}</script>
</head><body data-state="loading">
<div id="view"><div id="msg">Loading the 3D view&hellip; (it needs JavaScript and WebGL; the figures are beside it)</div></div>
<div id="panel">
<h1>{esc(title)}</h1>
{notes_html}
<h2>Layers</h2><div id="layers">{layers}</div>
<button id="reset" type="button">Reset view</button>
<span class="small">drag: orbit; right-drag or two fingers: pan; wheel or pinch: zoom</span>
{colour_bar}
<h2>Shown</h2>{samples_html}
<h2>Figures</h2><table id="figures">{fig_rows}</table>
<h2>Stage times</h2><table id="stages">{stage_rows or '<tr><td colspan="2">not recorded</td></tr>'}</table>
<h2>Files</h2><ul id="files">{"".join(link_rows) or "<li>none</li>"}</ul>
{tile_html}
<p class="small">Viewer: three.js r{THREE_VERSION.split(".")[1]} (MIT licence), inside this page; no network is used.
Coordinates are shown relative to {", ".join(f"{c:.6g}" for c in data["frame"]["origin"])}.</p>
</div>
<script type="application/json" id="report-data">{payload}</script>
<script type="module">
{script}
</script>
</body></html>
"""


# ---------------------------------------------------------------------------------------------------------------
# the jobs' pages


def _existing(folder: Path, files, require_existing: bool = True) -> list[str]:
    """The run's files to link: those of ``files`` in ``folder`` (all of them without ``require_existing``)."""
    return [str(n) for n in files if str(n) != PAGE_NAME and (not require_existing or (Path(folder) / n).is_file())]


def _flipped(result) -> np.ndarray | None:
    """Points whose normal points against the truth's, or None without a truth to say: the source's true normals
    where it has them for the same rows, else the face normal of the nearest face (by centroid) of a true mesh."""
    src = getattr(result, "source", None)
    nrm = getattr(result, "normals", None)
    if src is None or nrm is None:
        return None
    nrm = np.asarray(nrm)
    idx = np.asarray(result.index)
    ref = getattr(src, "normals", None)
    if ref is not None and getattr(src, "rows", None) is None and len(idx) == len(nrm) and (not len(idx) or idx.max() < len(ref)):
        return (nrm * np.asarray(ref)[idx]).sum(1) < 0
    mesh = getattr(src, "mesh", None)
    if mesh is None or not len(mesh[1]):
        return None
    from scipy.spatial import cKDTree

    tv, tf = np.asarray(mesh[0], dtype=np.float64), np.asarray(mesh[1], dtype=np.int64)
    tri = tv[tf]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    near = query_tree(cKDTree(tri.mean(1)), np.asarray(result.points, dtype=np.float64))[1]
    return (nrm * fn[near]).sum(1) < 0


def _view_of(result) -> dict | None:
    """The camera's direction toward the sensor where a single viewpoint is known, else None (the default)."""
    src = getattr(result, "source", None)
    vp = None if src is None else getattr(src, "viewpoint", None)
    if vp is None or np.ndim(vp) != 1:
        return None
    pts = np.asarray(result.points)
    d = np.asarray(vp, dtype=np.float64) - (pts.min(0) + pts.max(0)) / 2
    if not np.isfinite(d).all() or np.linalg.norm(d) == 0:
        return None
    up = np.array((0.0, -1.0, 0.0) if src.viewpoint_from == "file" else (0.0, 1.0, 0.0))  # a camera's frame: y down
    return {"direction": d.tolist(), "up": up.tolist()}


def page_for_reconstruction(result, folder: Path, files=(), *, stage_seconds: dict | None = None,
                            require_existing: bool = True, extra_notes: Sequence[str] = (), **kw) -> Path:
    """The report page of a :class:`pipelines.reconstruct.ReconstructResult` in ``folder`` (call it last in the run
    folder's staging dir: ``files`` are linked where they exist there; ``require_existing=False`` links them all,
    for files written after the page). The mesh is coloured by its distance to the
    truth where there is one, else by its distance to the data in spacings (0-5) with the invented area (faces
    farther than 5 spacings from every point) in its own colour; the oriented cloud and its normals, flipped ones
    marked where the source has true normals. ``stage_seconds`` default the report's; ``extra_notes`` are shown
    after the page's own notes; ``kw`` go to :func:`write_report_page`."""
    from adafit.geometry.support import INVENTED_SPACINGS

    r = result.report
    v, f = np.asarray(result.mesh.vertices), np.asarray(result.mesh.faces)
    to_data = np.asarray(result.support.mesh_to_data, dtype=np.float64)
    invented = to_data[f].mean(1) > INVENTED_SPACINGS if len(f) and len(to_data) == len(v) else None
    notes = []
    if result.per_vertex is not None:
        values, label, unit, vmax = result.per_vertex, "distance to the truth", "of its diagonal", None
        visible = ["mesh", "tiles"]
        notes.append("Coloured by the distance to the truth; the invented area (farther than "
                     f"{INVENTED_SPACINGS:g} spacings from every point) has its own toggle.")
    else:
        values, label, unit, vmax = to_data, "distance to the nearest scanned point", "spacings", float(INVENTED_SPACINGS)
        visible = ["mesh", "invented", "tiles"]
        notes.append(f"No truth for this input: the mesh is coloured by its distance to the data; the invented area "
                     f"(farther than {INVENTED_SPACINGS:g} spacings from every point) is in its own colour.")
    notes += list(extra_notes)
    flipped = _flipped(result)
    d = r.distance or {}
    figures = {
        "input": {"shape": r.shape, "kind": r.kind, "input rows": r.input_rows, "points reconstructed": r.points,
                  "spacing": r.spacing, "denoised": r.denoised, "orientation": r.orientation.get("method")},
        "support (no truth needed)": {"invented area": f"{100 * r.invented_area:.2f}%",
                                      "data coverage": f"{100 * r.data_coverage:.2f}%",
                                      "support trim removed": f"{100 * r.support_trimmed_area:.2f}%"},
        "against the truth": ({"RMSE / diagonal": r.rmse, "Hausdorff / diagonal": d.get("hausdorff"),
                               "truth coverage": d.get("coverage"),
                               "orientation agreement": None if r.orientation_agreement is None
                               else f"{100 * r.orientation_agreement:.2f}%"}
                              if r.distance is not None else {"truth": "none for this input"}),
        "mesh": {"vertices": r.mesh.get("vertices"), "faces": r.mesh.get("faces"),
                 "Poisson depth": r.config.get("poisson", {}).get("depth"),
                 "normals": r.config.get("normals", {}).get("method")},
    }
    if r.survey:
        figures["survey"] = {"format": r.survey.get("format"), "rows": r.survey.get("rows"),
                             "CRS": (r.survey.get("crs") or {}).get("name", "none")}
    kw.setdefault("visible", visible)
    kw.setdefault("camera", _view_of(result))
    if kw["camera"] is None:
        del kw["camera"]
    return write_report_page(
        folder, title=f"Reconstruction of {r.shape}", mesh_vertices=v, mesh_faces=f, mesh_values=values,
        value_label=label, value_unit=unit, vmax=vmax, invented_mask=invented, points=result.points,
        point_colors=result.colors, normals=result.normals, flipped=flipped, figures=figures,
        stage_seconds=dict(r.stage_seconds if stage_seconds is None else stage_seconds),
        links=_existing(folder, files, require_existing), notes=notes, **kw)


def page_for_denoise(result, folder: Path, files=(), *, stage_seconds: dict | None = None, require_existing: bool = True,
                     **kw) -> Path:
    """The report page of a :class:`pipelines.denoise.DenoiseResult` in ``folder`` (call it last in the staging
    dir, as :func:`page_for_reconstruction`): the first method's denoised cloud coloured by how far each point moved
    (spacings of the input cloud), the noisy input as its own layer, the output normals (flipped ones marked where
    the source has true normals), each method's figures and seconds."""
    r = result.report
    spacing = float(r.cleaning["spacing"]) or 1.0
    moved = np.linalg.norm(np.asarray(result.points) - np.asarray(result.noisy), axis=1) / spacing
    vmax = float(np.quantile(moved, 0.95)) if len(moved) else 1.0
    figures: dict = {"input": {"shape": r.shape, "kind": r.kind, "input rows": r.input_rows, "points": r.points,
                               "spacing": spacing, "noise width": r.noise_width or "as scanned",
                               "orientation": r.orientation}}
    for m, row in r.results.items():
        figures[m] = {k.replace("_", " "): val for k, val in row.items() if k != "seconds"}
    if r.distance_mode is None:
        figures["against the truth"] = {"truth": "none for this input"}
    secs = {m: float(row.get("seconds", 0.0)) for m, row in r.results.items() if m != "noisy input"}
    notes = [f"The denoised cloud ({r.methods[0]}) coloured by how far each point moved, in spacings of the input cloud."]
    if result.normals is None:
        notes.append(f"{r.methods[0]} gives no normals.")
    kw.setdefault("visible", ["points"])
    kw.setdefault("camera", _view_of(result))
    if kw["camera"] is None:
        del kw["camera"]
    return write_report_page(
        folder, title=f"Denoising {r.shape}", points=result.points, point_values=moved, value_label="displacement",
        value_unit="spacings", vmax=vmax, normals=result.normals, flipped=_flipped(result),
        extra_points={"noisy input": result.noisy}, figures=figures,
        stage_seconds=secs if stage_seconds is None else stage_seconds, links=_existing(folder, files, require_existing), notes=notes, **kw)


def tiles_from_json(tiles_json: Mapping) -> list[dict]:
    """The tiled job's ``tiles.json`` (its dict) as :func:`write_report_page`'s ``tiles``: name, core bounds,
    figures (points, faces, depth, spacing, invented area, coverage, seconds) and a link to the tile's mesh."""
    out = []
    for t in tiles_json.get("tiles", []):
        figs = {"core points kept": t.get("core_points_kept"), "held points": t.get("held_points"), "faces": t.get("faces")}
        if not t.get("skipped"):
            figs.update({"Poisson depth": t.get("depth"), "spacing": t.get("spacing"),
                         "invented area": None if t.get("invented_area") is None else f"{100 * t['invented_area']:.2f}%",
                         "coverage": None if t.get("coverage") is None else f"{100 * t['coverage']:.2f}%",
                         "seconds": (t.get("seconds") or {}).get("tile_total")})
        else:
            figs["skipped"] = True
        out.append({"name": f"tile c{t.get('column')} r{t.get('row')}", "bounds": t["core_bounds"], "figures": figs,
                    "skipped": bool(t.get("skipped")), "link": t.get("mesh") if t.get("faces") else None})
    return out


# ---------------------------------------------------------------------------------------------------------------
# pages for run folders written before the page existed


REGENERATED_NOTE = ("This page was made afterwards from the run folder's files (report.json, the PLY/LAS files), "
                    "not by the run itself")


def _report_ns(report: Mapping):
    """report.json as the attribute view the page writers read (fields a run did not record: None)."""
    from types import SimpleNamespace

    fields = ("shape", "kind", "input_rows", "points", "spacing", "denoised", "orientation", "invented_area",
              "data_coverage", "support_trimmed_area", "distance", "rmse", "orientation_agreement", "mesh", "config",
              "survey", "stage_seconds", "noise_width", "cleaning", "methods", "results", "distance_mode")
    ns = SimpleNamespace(**{k: None for k in fields})
    ns.__dict__.update(report)
    ns.orientation = ns.orientation if ns.orientation is not None else {}
    ns.mesh, ns.config, ns.stage_seconds = ns.mesh or {}, ns.config or {}, ns.stage_seconds or {}
    return ns


def page_from_run_folder(folder: Path, *, max_faces: int = 500_000) -> Path | None:
    """Write ``report.html`` into a run folder of either job that has none, from the files the run left there,
    recomputing nothing but the mesh's per-vertex distance to the cloud (a KD-tree query). Returns the page, or
    None where ``folder`` is no run folder (no ``report.json``).

    A reconstruction (``mesh.ply``, ``points_with_normals.ply``): the mesh coloured by its distance to the saved
    cloud in spacings with the invented area marked, the cloud in its colours and its normals; a run with a truth
    says that the distance to it is not stored per vertex. A denoising (``denoised.*``): the denoised cloud and its
    normals; the noisy input and each point's displacement are not in the folder, and the page says so."""
    folder = Path(folder)
    rep_path = folder / "report.json"
    if not rep_path.is_file():
        return None
    report = json.loads(rep_path.read_text())
    if "methods" in report:
        return _page_from_denoise_folder(folder, report)
    from types import SimpleNamespace as NS

    import trimesh
    from scipy.spatial import cKDTree

    from adafit.data.io import read_ply_vertices

    m = trimesh.load(folder / "mesh.ply", process=False, force="mesh")
    v = np.asarray(m.vertices, dtype=np.float64)
    f = np.asarray(m.faces, dtype=np.int64).reshape(-1, 3)
    cloud = read_ply_vertices(folder / "points_with_normals.ply")
    r = _report_ns(report)
    spacing = float(r.spacing or (r.cleaning or {}).get("spacing") or 1.0)
    to_data = query_tree(cKDTree(cloud.points), v)[0] / spacing if len(v) else np.zeros(0)
    notes = [REGENERATED_NOTE + ": the mesh's distance to the data is measured to the saved cloud"
             + (" (denoised)" if r.denoised else "") + "."]
    if r.distance is not None:
        notes.append("The distance to the truth is not stored per vertex in the run folder; a rerun of the job "
                     "writes the page coloured by it.")
    vp = r.orientation.get("viewpoint")
    source = None  # the camera toward the sensor where the run was oriented toward one
    if isinstance(vp, list) and len(vp) == 3:
        source = NS(viewpoint=np.asarray(vp, dtype=np.float64), viewpoint_from=r.orientation.get("viewpoint_from"),
                    normals=None, mesh=None, rows=None)
    result = NS(report=r, mesh=NS(vertices=v, faces=f), support=NS(mesh_to_data=to_data), per_vertex=None,
                points=cloud.points, normals=cloud.normals, colors=cloud.colors, index=np.arange(len(cloud.points)),
                source=source)
    files = [p.name for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".")]
    return page_for_reconstruction(result, folder, files, extra_notes=notes, max_faces=max_faces)


def _page_from_denoise_folder(folder: Path, report: dict) -> Path:
    from adafit.data.io import read_ply_vertices
    from adafit.data.survey import read_survey, survey_suffix

    r = _report_ns(report)
    method = (r.methods or ["?"])[0]
    outputs = report.get("outputs") or {}
    name = Path(outputs.get(method, "")).name
    path = folder / name if name and (folder / name).is_file() else next(
        (p for p in sorted(folder.iterdir()) if p.name.startswith("denoised.")), None)
    if path is None:
        raise ValueError(f"{folder}: expected the denoised cloud (denoised.*) beside report.json, found none")
    if survey_suffix(path) is not None:
        s = read_survey(path)
        pts = np.asarray(s.points, dtype=np.float64)
        dims = s.dims
        nrm = (np.stack([np.asarray(dims[k], dtype=np.float64) for k in ("NormalX", "NormalY", "NormalZ")], 1)
               if all(k in dims for k in ("NormalX", "NormalY", "NormalZ")) else None)
        colors = s.colors
    else:
        c = read_ply_vertices(path)
        pts, nrm, colors = c.points, c.normals, c.colors
    figures: dict = {"input": {"shape": r.shape, "kind": r.kind, "input rows": r.input_rows, "points": r.points,
                               "spacing": (r.cleaning or {}).get("spacing"), "noise width": r.noise_width or "as scanned",
                               "orientation": r.orientation or None}}
    for m, row in (r.results or {}).items():
        figures[m] = {k.replace("_", " "): val for k, val in row.items() if k != "seconds"}
    secs = {m: float(row.get("seconds", 0.0)) for m, row in (r.results or {}).items() if m != "noisy input"}
    notes = [REGENERATED_NOTE + f": the denoised cloud ({method}) and its normals. The noisy input and each point's "
             "displacement are not stored in the run folder; a rerun of the job writes the page coloured by them."]
    files = [p.name for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".")]
    return write_report_page(folder, title=f"Denoising {r.shape}", points=pts, point_colors=colors, normals=nrm,
                             figures=figures, stage_seconds=secs, links=_existing(folder, files), notes=notes,
                             visible=["points"])
