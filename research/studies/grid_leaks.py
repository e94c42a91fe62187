"""The measurements behind ``orient.min_grid_agreement`` and ``denoise.max_disagreement``:
``python -m research.studies.grid_leaks`` (train meshes, PCA normals k = 128, or 32 on clean clouds).

1. adis16480 at medium noise, denoised 2 rounds with K = 30: each exterior grid's agreement with GT
   on the points it decides, and the orientation with and without the grid-agreement rule.
2. Each finer grid's sign agreement with the coarsest grid, on train meshes at no and medium noise.
3. How far the K = 30 update lands from the K = 15 one (first round), in noise thicknesses.
Writes ``research/reports/grid_leaks.md``.
"""

from __future__ import annotations

import sys

import numpy as np
import trimesh

from adafit.cli import cli_main
from adafit.data.io import atomic_path
from adafit.data.root import PROJECT_ROOT
from adafit.geometry import orientation as O
from adafit.geometry.denoise import normal_guided_update
from adafit.geometry.noise import estimate_noise
from adafit.normals import estimate_normals
from evaluation.normals import machine_line
from pipelines.source import noisy_points, resolve_shape


def _cloud(shape: str, noise):
    src = resolve_shape(shape)
    p = noisy_points(src.points, noise, 0)
    return src, p, estimate_normals(p, "pca", k=32 if noise is None else 128)


def _cross(grids: np.ndarray) -> list[float]:
    comp = np.zeros(grids.shape[1], dtype=int)
    return [float(O.grid_agreement(v, grids[-1], comp, 1)[0]) for v in grids[:-1]]


@cli_main
def main(argv: list[str] | None = None) -> int:
    md = ["# Exterior-grid leaks and wide-neighbourhood displacement (train meshes)", "",
          "Command: `python -m research.studies.grid_leaks`  ", f"Machine: {machine_line()}", ""]
    src, p, n = _cloud("adis16480", "med")
    for _ in range(2):
        p = normal_guided_update(p, n, k=30)
        n = estimate_normals(p, "pca", k=128)
    tm = trimesh.Trimesh(*src.mesh, process=False)
    gt = tm.face_normals[trimesh.proximity.closest_point(tm, p)[2]]
    grids = O.grid_exterior_votes(p, n)
    md += ["## 1. adis16480, medium noise, denoised with K = 30", ""]
    for f, v in zip(O.EXTERIOR_VOXEL_FACTORS, grids):
        ok = ((np.sign(v)[:, None] * n * gt).sum(1) > 0)[v != 0].mean()
        md.append(f"- grid {f}: agrees with GT on {100 * ok:.1f}% of the points it decides")
    for label, q in (("every grid used", 0.0), ("grid-agreement rule", O.MIN_GRID_AGREEMENT)):
        out = O.orient_normals(p, n, min_grid_agreement=q).normals
        md.append(f"- orientation, {label}: {100 * ((out * gt).sum(1) > 0).mean():.1f}% agree with GT")
    md += ["", "## 2. Finer grids' agreement with the coarsest grid", "", "| shape | noise | " +
           " | ".join(f"grid {f}" for f in O.EXTERIOR_VOXEL_FACTORS[:-1]) + " |", "|---|---|" + "---|" * (len(O.EXTERIOR_VOXEL_FACTORS) - 1)]
    md.append("| adis16480 | med, denoised K = 30 | " + " | ".join(f"{c:.3f}" for c in _cross(grids)) + " |")
    for shape in ("tray_bottom", "adis16480", "fandisk", "bunny"):
        for noise in (None, "med"):
            _, q, m = _cloud(shape, noise)
            md.append(f"| {shape} | {noise or 'none'} | " + " | ".join(f"{c:.3f}" for c in _cross(O.grid_exterior_votes(q, m))) + " |")
    md += ["", "## 3. |K = 30 result - K = 15 result| / noise thickness, first round, medium noise", "",
           "| shape | median | 90% | 95% | 99% |", "|---|---|---|---|---|"]
    for shape in ("adis16480", "armadillo", "fandisk"):
        _, q, m = _cloud(shape, "med")
        d = np.linalg.norm(normal_guided_update(q, m, k=30) - normal_guided_update(q, m, k=15), axis=1) / estimate_noise(q).thickness
        md.append(f"| {shape} | " + " | ".join(f"{x:.2f}" for x in np.quantile(d, [0.5, 0.9, 0.95, 0.99])) + " |")
    with atomic_path(PROJECT_ROOT / "docs" / "studies" / "grid_leaks.md") as tmp:
        tmp.write_text("\n".join(md + [""]))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
