"""How the outlier test's setting was chosen: ``python -m research.studies.cleaning_study``.

Train-split clouds (clean and medium noise, and the stripes density variant) get 1% extra points drawn
uniformly in their bounding box grown by 10%; the outlier test (:func:`adafit.geometry.cleaning.outlier_mask`,
16 neighbours) at several ratios, and Open3D's statistical outlier removal (20 neighbours, 2 standard
deviations, the usual recipe), are scored by the share of injected points they remove (recall) and the
share of genuine points they remove (false removals). Then the share of each real scan's cleaned points
each setting removes (no truth there: a lidar terrain or a room has few true outliers), and how many
near duplicates each merge tolerance merges. Writes
``research/reports/cleaning.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path, read_scan
from adafit.data.root import PROJECT_ROOT, data_root
from adafit.geometry.cleaning import clean_cloud, outlier_mask
from evaluation.normals import machine_line
from evaluation.reconstruction import markdown_table

RATIOS = (2.0, 2.5, 3.0, 4.0, 6.0)
GLOBAL_RATIOS = (4.0, 6.0, 8.0, 12.0)
TOLERANCES = (0.001, 0.01, 0.02, 0.05)
VARIANTS = ("none", "med", "stripes")


def open3d_statistical(points: np.ndarray, k: int = 20, std_ratio: float = 2.0) -> np.ndarray:
    """(n,) bool, True where Open3D's ``remove_statistical_outlier`` removes the point."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, keep = pcd.remove_statistical_outlier(nb_neighbors=k, std_ratio=std_ratio)
    out = np.ones(len(points), dtype=bool)
    out[np.asarray(keep, dtype=np.int64)] = False
    return out


def methods() -> dict:
    m = {f"ratio {r:g}": (lambda p, r=r: outlier_mask(p, ratio=r, global_ratio=0)) for r in RATIOS}
    m.update({f"ratio 3, global {g:g}": (lambda p, g=g: outlier_mask(p, ratio=3.0, global_ratio=g)) for g in GLOBAL_RATIOS})
    m["Open3D statistical (20, 2.0)"] = open3d_statistical
    return m


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.studies.cleaning_study", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=PROJECT_ROOT / "docs" / "studies" / "cleaning.md")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    bench = Benchmark()
    ms = methods()
    stats = {v: {name: [] for name in ms} for v in VARIANTS}
    for shape in bench.names("train"):
        for v in VARIANTS:
            pts = bench.load(shape, v).points
            rng = np.random.default_rng(7)
            lo, hi = pts.min(0), pts.max(0)
            pad = 0.1 * (hi - lo)
            extra = rng.uniform(lo - pad, hi + pad, size=(len(pts) // 100, 3))
            cloud = np.concatenate([pts, extra])
            injected = np.r_[np.zeros(len(pts), bool), np.ones(len(extra), bool)]
            for name, fn in ms.items():
                out = fn(cloud)
                stats[v][name].append((out[injected].mean(), out[~injected].mean()))
    md = ["# The outlier test's setting", "",
          f"Command: `python -m research.studies.cleaning_study` ({{minutes}} min). Machine: {machine_line()}.", "",
          __doc__.split("\n\n", 1)[1].split("Writes")[0].strip(), "",
          "## Injected outliers (14 train meshes; mean over shapes)", ""]
    rows = []
    for name in ms:
        row = [name]
        for v in VARIANTS:
            rec, false = np.mean(stats[v][name], axis=0)
            row.append(f"{100 * rec:.1f}% / {100 * false:.3f}%")
        rows.append(row)
    md += markdown_table(["setting"] + [f"{v}: recall / false removals" for v in VARIANTS], rows) + [""]
    scans = sorted(p for p in (data_root() / "real").iterdir() if p.suffix.lower() == ".pcd") if (data_root() / "real").is_dir() else []
    if scans:
        md += ["## Real scans: share of the cleaned points (NaN rows and duplicates gone) each setting removes", ""]
        rows = []
        for p in scans:
            c = clean_cloud(read_scan(p).points - np.nanmean(read_scan(p).points, axis=0), outlier_ratio=0)
            rows.append([p.name, f"{len(c.points):,}"] + [f"{100 * fn(c.points).mean():.3f}%" for fn in ms.values()])
        md += markdown_table(["scan", "points"] + list(ms), rows) + [""]
        md += ["## Real scans: near duplicates merged at each tolerance (spacings), after exact duplicates", ""]
        rows = []
        for p in scans:
            raw = read_scan(p).points
            local = raw - np.nanmean(raw, axis=0)
            rows.append([p.name] + [f"{clean_cloud(local, merge_tolerance=t, outlier_ratio=0).removed['near_duplicates']:,}"
                                    for t in TOLERANCES])
        md += markdown_table(["scan"] + [f"{t:g}" for t in TOLERANCES], rows) + [""]
    text = "\n".join(md).replace("{minutes}", f"{(time.perf_counter() - t0) / 60:.1f}")
    with atomic_path(args.out) as tmp:
        tmp.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
