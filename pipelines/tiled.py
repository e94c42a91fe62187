"""``python -m pipelines.tiled``: the survey engine's command line (:mod:`pipelines.survey.cli`), and the names a
Python user of the tiled jobs needs, in one place (the engine itself: :mod:`pipelines.survey`)."""

from __future__ import annotations

import sys

from pipelines.config import TileConfig
from pipelines.survey.cli import main
from pipelines.survey.cluster import job_client, progress_bar, worker_memory_limit
from pipelines.survey.denoise import run_tiled_denoise
from pipelines.survey.job import run_tiled
from pipelines.survey.plan import open_block, sample_spacing
from pipelines.survey.report import TiledResult, summary_line
from pipelines.survey.tasks import tile_settings

__all__ = ["TileConfig", "TiledResult", "job_client", "main", "open_block", "progress_bar", "run_tiled",
           "run_tiled_denoise", "sample_spacing", "summary_line", "tile_settings", "worker_memory_limit"]

if __name__ == "__main__":
    sys.exit(main())
