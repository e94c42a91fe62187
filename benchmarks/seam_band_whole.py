"""The doubled share of the band along the cuts of a tiled run, measured on the whole band at once (every tile's
written mesh near a cut, vertices at one position made one, 100,000 samples), against the report's figure (each
tile's part measured by its output task):

    python benchmarks/seam_band_whole.py outputs/survey_scale/10000000/tiled
"""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    from adafit.data.io import read_ply_mesh
    from adafit.geometry.support import _face_areas
    from adafit.geometry.tiling import TileGrid
    from adafit.geometry.weld import doubled_area
    from pipelines.survey.output import DOUBLED_SPACINGS, SEAM_BAND_SPACINGS, SEAM_REACH_SPACINGS, near_cut

    run = Path((argv or sys.argv[1:])[0])
    info = json.loads((run / "tiles.json").read_text())
    rep = json.loads((run / "report.json").read_text())
    grid = TileGrid.from_dict(info["grid"])
    sp = rep["spacing"]
    shift = np.array([grid.origin[0], grid.origin[1], 0.0])
    tris = []
    for t in info["tiles"]:
        if t.get("mesh"):
            v, f = read_ply_mesh(run / t["mesh"])
            tri = (v - shift)[np.asarray(f, dtype=np.int64)]
            tris.append(tri[near_cut(tri.mean(1), grid, SEAM_REACH_SPACINGS * sp)])
    v, inv = np.unique(np.concatenate(tris).reshape(-1, 3), axis=0, return_inverse=True)
    f = inv.reshape(-1, 3)
    band = near_cut(v[f].mean(1), grid, SEAM_BAND_SPACINGS * sp)
    share, _ = doubled_area(v, f, DOUBLED_SPACINGS * sp, samples=100_000, where=band)
    print(json.dumps({"whole_band_doubled_share": share, "band_area": float(_face_areas(v, f[band]).sum()),
                      "report_doubled_share": rep["seams"]["doubled_share"],
                      "report_band_area": rep["seams"]["seam_band_area"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
