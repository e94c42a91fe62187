"""A tiled run's report: the figures (``report.json``), ``report.md``, ``tiles.json`` and the report page, from the
tasks' small figures (nothing here reads the block's points or mesh)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adafit.geometry.tiling import TileGrid
from pipelines.survey.output import CRACK_SPACINGS, DOUBLED_SPACINGS, Joined
from pipelines.survey.plan import BlockInput
from pipelines.survey.tasks import tile_settings

#: Faces of the report page's mesh (each tile's mesh decimated to its share by vertex clustering).
PAGE_FACES = 500_000


@dataclass
class TiledResult:
    """The tiled job's outcome: ``report`` (dict, as report.json), ``grid``, ``out`` (the run folder, or None).
    The mesh (float64, input coordinates) is ``out/mesh.ply`` when a folder was written (it is never held
    whole), else in memory: :meth:`mesh` gives it either way."""

    report: dict
    grid: TileGrid
    out: Path | None
    _mesh: tuple[np.ndarray, np.ndarray] | None = None

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (v, 3) float64 input coordinates, faces (f, 3) int64) of the joined mesh."""
        if self._mesh is not None:
            return self._mesh
        from adafit.data.io import read_ply_mesh

        if not (self.out / "mesh.ply").is_file():
            raise ValueError(f"{self.out}: expected a single mesh.ply, the run wrote the tiles' meshes only "
                             f"(tiles/*.ply; tile.single_mesh=always or --single-mesh writes one)")
        return read_ply_mesh(self.out / "mesh.ply")  # the exact file: no vertex merging


#: Core points shown on the report page, spread over the tiles.
PAGE_POINTS = 200_000


def block_report(block, grid, cfg, spacing, manifest, results, joined: Joined, times) -> dict:
    done = [r for r in results.values() if not r["skipped"]]
    tot_area = sum(r["area"] for r in done)
    stage_sum: dict[str, float] = {}
    for r in done:
        for k, s in r["seconds"].items():
            stage_sum[k] = round(stage_sum.get(k, 0.0) + s, 2)
    kept = sum(r["core_kept"] for r in done)
    seams = joined.seams
    return {
        "shape": block.name, "input_rows": block.count, "kept_rows": manifest["kept_rows"],
        "points_reconstructed": kept, "spacing": spacing, "crs_wkt": block.crs_wkt,
        "grid": grid.to_dict(), "tiles": len(results), "tiles_skipped": sum(r["skipped"] for r in results.values()),
        "tiles_cached": sum(bool(r.get("cached")) for r in results.values()),
        "halo_copies": int(sum(manifest["held"]) - sum(manifest["core"])),
        "config": cfg.to_dict(), "pipeline_settings": tile_settings(cfg, spacing),
        "invented_area": (sum(r["invented_area"] * r["area"] for r in done) / tot_area) if tot_area else 0.0,
        "data_coverage": (sum(r["covered"] for r in done) / kept) if kept else 0.0,
        "seams": {**seams._asdict(), "open_share_of_cut_line": seams.open_length / seams.cut_line_length
                  if seams.cut_line_length else 0.0, **joined.seam},
        "mesh": {"vertices": joined.n_vertices, "faces": joined.n_faces, "area": joined.area},
        "stage_seconds": times, "tile_stage_seconds_sum": stage_sum,
        "depths": sorted({r["depth"] for r in done}),
        "doubled_share": (sum(r["doubled_share"] * r["area"] for r in done) / tot_area) if tot_area else 0.0,
        "task_seconds": {"tile": {"tasks": len(done), "seconds_sum": round(sum(r["seconds"].get("tile_total", 0.0)
                                                                              for r in done), 2),
                                  "seconds_max": round(max((r["seconds"].get("tile_total", 0.0) for r in done),
                                                           default=0.0), 2)},
                         **(joined.task_seconds or {})},
    }


def write_tiled(tmp: Path, joined: Joined, results, grid: TileGrid, report: dict, block: BlockInput, *,
                report_page: bool = True, progress: Callable[[str], None] | None = None) -> None:
    """Write the rest of the run folder into the staging folder ``tmp`` (the tiles' files are already there, and
    ``mesh.ply`` where one was written): ``tiles.json``, ``report.md`` and, with ``report_page``, ``report.html``
    (the mesh in 3D coloured by height, decimated per tile, a sample of the core points and the tile grid, each
    tile's figures on hover). From the tasks' small figures: nothing here reads the block."""
    from pipelines.survey.output import tile_name

    t0 = time.perf_counter()
    tiles = []
    for t in sorted(results):
        r = results[t]
        ix, iy = grid.ij(t)
        name = tile_name(grid, t)
        entry = {"tile": t, "column": ix, "row": iy, "core_bounds": list(grid.core_bounds(t)),
                 "held_points": r["held"], "core_rows": r["core_rows_in"], "core_points_kept": r["core_kept"],
                 "faces": r["n_faces"], "skipped": r["skipped"], "crs_wkt": block.crs_wkt}
        if not r["skipped"]:
            entry.update({"depth": r["depth"], "spacing": r["spacing"], "held_bounds": r["bounds_held"],
                          "invented_area": r["invented_area"], "coverage": r["covered"] / max(r["core_kept"], 1),
                          "seconds": r["seconds"]})
        o = joined.outputs.get(t)
        if o is not None:
            entry.update({"faces": o.faces, "strip_faces": o.strip_faces, "mesh": f"tiles/{name}.ply",
                          "points": f"tiles/{name}_points.ply"})
            if t in joined.face_ranges:
                entry["faces_in_mesh_ply"] = list(joined.face_ranges[t])
        tiles.append(entry)
    (tmp / "tiles.json").write_text(json.dumps({"grid": grid.to_dict(), "crs_wkt": block.crs_wkt, "tiles": tiles},
                                               indent=1))
    report["stage_seconds"]["write"] = round(time.perf_counter() - t0, 2)
    if report_page:
        from pipelines.report_page import tiles_from_json, write_report_page

        t1 = time.perf_counter()
        pv, pf = joined.page_mesh
        z = pv[:, 2] - (pv[:, 2].min() if len(pv) else 0.0)
        sample = [o.sample for o in joined.outputs.values() if len(o.sample)]
        figures = {k: report[k] for k in ("input_rows", "kept_rows", "points_reconstructed", "spacing", "invented_area",
                                          "data_coverage", "doubled_share") if k in report}
        links = (["mesh.ply"] if report.get("single_mesh") else []) + ["tiles.json", "report.json", "report.md"]
        write_report_page(tmp, title=f"Tiled reconstruction of {report.get('shape', tmp.name)}", mesh_vertices=pv,
                          mesh_faces=pf, mesh_values=z, value_label="height above the lowest vertex",
                          value_unit="m", points=np.concatenate(sample) if sample else None,
                          figures={**figures, "seams": report.get("seams", {})}, stage_seconds=report["stage_seconds"],
                          links=links, tiles=tiles_from_json({"tiles": tiles}), shown_of=(joined.n_faces, joined.page_how))
        report["stage_seconds"]["report_page"] = round(time.perf_counter() - t1, 2)
    (tmp / "report.md").write_text("\n".join(report_markdown(report)))


def summary_line(res: TiledResult) -> str:
    """The command lines' one line on a tiled reconstruction."""
    r = res.report
    return (f"{r['shape']}: {r['tiles']} tiles, every point ({r['points_reconstructed']:,}); invented area "
            f"{100 * r['invented_area']:.2f}%, data coverage {100 * r['data_coverage']:.2f}%, open on the cuts "
            f"{100 * r['seams']['open_share']:.2f}%, cracks near them {100 * r['seams'].get('crack_share_of_cut_line', 0):.2f}% "
            f"of the cut length; wrote {res.out}")


def report_markdown(r: dict) -> list[str]:
    g, s = r["grid"], r["seams"]
    times = ", ".join(f"{k} {v:.1f} s" for k, v in r["stage_seconds"].items())
    per_tile = ", ".join(f"{k} {v:.1f} s" for k, v in r["tile_stage_seconds_sum"].items())
    return [f"# Tiled reconstruction of {r['shape']}", "",
            f"{r['input_rows']:,} input rows, {r['kept_rows']:,} kept by class, {r['points_reconstructed']:,} reconstructed "
            f"(every point, no thinning; spacing {r['spacing']:.4g}).", "",
            f"Grid {g['nx']} x {g['ny']} tiles of {g['size']:.2f}, halo {g['halo']:.2f} ({r['halo_copies']:,} halo copies); "
            f"Poisson depths {r['depths']}.", "",
            f"Invented area **{100 * r['invented_area']:.3f}%**, data coverage **{100 * r['data_coverage']:.3f}%**.", "",
            f"Seams: interior cuts {s['cut_line_length']:.1f} long (xy), the mesh's section with them {s['cut_length']:.1f}; "
            f"boundary edges left on them {s['open_length']:.2f} ({100 * s['open_share']:.3f}% of the section, "
            f"{100 * s['open_share_of_cut_line']:.3f}% of the cut length); the zipper added {s['strip_faces']:,} faces "
            f"({s['strip_area']:.2f} of area, widest gap closed {s['rung_max']:.3f}), largest vertex move "
            f"{s['moved_max']:.3f}. Doubled area (another sheet within {DOUBLED_SPACINGS} spacing): "
            f"{100 * s['doubled_share']:.4f}% of the band within one spacing of the cuts, "
            f"{100 * r['doubled_share']:.4f}% of the whole mesh. Cracks near the cuts (every boundary edge within "
            f"{CRACK_SPACINGS} spacing of a cut line, the data's own borders there included): "
            f"{s.get('crack_length', 0.0):.2f} ({100 * s.get('crack_share_of_cut_line', 0.0):.3f}% of the cut length).", "",
            f"{r['mesh']['faces']:,} faces. Time: {times}. Summed over tiles: {per_tile}.", "",
            *split_lines(r)]


def split_lines(r: dict) -> list[str]:
    """The report's line on the client/worker split (:func:`pipelines.survey.cluster.serial_share`), if measured."""
    sp = r.get("split")
    if not sp:
        return []
    return [f"Client/worker split: the client's own work {sp['client_seconds']:.1f} s (headers, plan, merging counts, "
            f"the join, writing), waiting on tasks {sp['waiting_on_tasks_seconds']:.1f} s: serial share "
            f"{100 * sp['serial_share']:.1f}%.", ""]
