"""The bound's noise estimate of the guarded denoising: the plane residual over k = 20 alone, against the larger of
the residuals over k and 4k (the default, ``adafit.geometry.denoise.NOISE_SCALE``), on train and val meshes at the
benchmark's medium noise.

    python -m research.studies.denoise_noise_scale --shapes fandisk bunny armadillo arm lilium

Prints the mean point-to-surface distance (/ diagonal) of the noisy input and of each variant.
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--shapes", nargs="+", default=["fandisk", "bunny", "armadillo", "arm", "lilium"])
    args = ap.parse_args()
    import adafit.geometry.denoise as geometry
    from pipelines import denoise, stages

    default = geometry.surface_test

    def k_only(points, groups, **kw):
        t = default(points, groups, **kw)
        res = geometry.neighbourhood_shape(points, geometry.group_neighbours(points, groups, kw["k"])).noise
        return t._replace(noise=res, limit=np.where(t.held == 0, kw["max_move"] * res, 0.0))

    print("| shape | noisy input | k only | k and 4k (default) |\n|---|---|---|---|")
    for shape in args.shapes:
        row = []
        for variant in (k_only, default):
            stages.surface_test = variant
            r = denoise.run(shape, noise="med", methods=["lu:adafit-lite"], cache=True).report.results
            row.append(r["lu:adafit-lite"]["mean"])
        stages.surface_test = default
        print(f"| {shape} | {r['noisy input']['mean']:.5f} | {row[0]:.5f} | {row[1]:.5f} |", flush=True)


if __name__ == "__main__":
    main()
