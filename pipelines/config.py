"""Typed settings of the pipelines, with the YAML preset ``configs/pipelines.yaml`` and CLI overrides."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from adafit.data.root import PROJECT_ROOT
from adafit.geometry.cleaning import MAX_POINTS, MERGE_TOLERANCE, OUTLIER_GLOBAL_RATIO, OUTLIER_K, OUTLIER_RATIO
from adafit.geometry.orientation import (
    EXTERIOR_PROBE_STEPS,
    EXTERIOR_VOXEL_FACTORS,
    EXTERIOR_VOXEL_WEIGHTS,
    MIN_GRID_AGREEMENT,
    MIN_VOTE_CONSISTENCY,
)
from adafit.model.config import _build, apply_assignments


@dataclass
class CleanConfig:
    """The cleaning stage (:func:`adafit.geometry.cleaning.clean_cloud`), first in both pipelines."""

    enabled: bool = True
    """Off: the cloud must already be finite and free of duplicates (the estimators check)."""
    merge_tolerance: float = MERGE_TOLERANCE
    """Points closer than this many spacings are merged (exact duplicates always are)."""
    outlier_ratio: float = OUTLIER_RATIO
    """Remove points whose mean distance to ``outlier_k`` neighbours exceeds this many times their
    neighbours' median (``docs/studies/cleaning.md``); 0 keeps every point."""
    outlier_global_ratio: float = OUTLIER_GLOBAL_RATIO
    """... or exceeds this many times its median over the cloud (a scatter of outliers); 0 turns it off."""
    outlier_k: int = OUTLIER_K
    """Neighbours of the outlier test."""
    max_points: int = MAX_POINTS
    """Voxel-thin clouds above this many points (``results/large_scans.md``); 0 never thins."""


@dataclass
class NormalsConfig:
    method: str = "adafit-lite-v1"
    """Normal source: adafit-lite, adafit-lite-v2, adafit-lite-v1, adafit, pca, jet, open3d, cgal-jet, ... or gt.
    The pipelines' defaults and reports were measured with ``adafit-lite-v1``. The later models are better on
    the normals tables (``results/adafit.md``); through the reconstruction chain ``adafit-lite`` is better on
    clean clouds and worse at noise (``docs/studies/reconstruction_lite_2026-12-16.md``)."""
    k: int = 128
    """Neighbourhood size of the classical methods."""
    adafit_k: str = "512"
    """AdaFit models: how many nearest points their patch spans (``k`` of :func:`adafit.normals.estimate_normals`),
    ``auto`` (wider on clouds whose noise fills 256-neighbourhoods) or an integer of at least the patch (512).
    ``auto``, the estimator's default, raised the symmetric RMSE of the 14 train meshes at medium noise from
    0.00232 to 0.00238 of the diagonal, lower on 2 and equal on 6 of them
    (``docs/studies/pipeline_adafit_k_{512,auto}_2026-12-17.md``), so the pipelines keep the plain patch."""
    smooth: str = "never"
    """never, auto or always: ``smooth`` of :func:`adafit.normals.estimate_normals` (``auto``: the normals of a
    cloud whose noise fills its 256-neighbourhoods are filtered over them). ``auto`` raised the symmetric RMSE
    of the 14 train meshes at medium noise from 0.00232 to 0.00239 of the diagonal, lower on 4 of them
    (``docs/studies/pipeline_smooth_{off,auto}_2026-12-17.md``), so the pipelines do not smooth."""


@dataclass
class DenoiseConfig:
    mode: str = "auto"
    """always, never, or auto: denoise when the noise test finds the cloud noisy (``auto_threshold``)."""
    auto_threshold: float = 0.00225
    """A cloud is noisy when its neighbourhood thickness (:func:`adafit.geometry.noise.estimate_noise`,
    k = 16) exceeds this fraction of its bounding-box diagonal. On the six tuning meshes of the train
    split: clean 0.00000-0.00042, low noise 0.00132-0.00179, medium 0.00253-0.00313; denoising helped at
    medium noise and not at low noise there (``docs/studies/pipeline_tuning.md``)."""
    rounds: int = 1
    """Rounds of (estimate normals, move points); normals re-estimated after each round. With AdaFit
    normals on the 14 train meshes at medium noise one round of K = 20 beat two of K = 15 on average
    (``docs/studies/pipeline_tuning_rounds_adafit.md``); see the README."""
    k: int = 20
    """Neighbours of the update (Lu et al.'s default is 15). 30 (in two rounds) was better on 13 of
    the 14 train meshes with PCA normals (``docs/studies/pipeline_tuning_denoise.md``) and worse on the thin
    test parts and netsuke (``docs/studies/reconstruction_k30.md``); see the README."""
    iterations: int = 15
    """Position-update iterations per round (Lu et al.'s default)."""
    k_wide: int = 0
    """When > k: each round also runs the update with this many neighbours and keeps its result
    wherever it lands within ``max_disagreement`` noise thicknesses of the K result (thin parts keep
    the K result); 0 turns it off."""
    max_disagreement: float = 1.5
    """In units of the input cloud's neighbourhood thickness (:func:`adafit.geometry.noise.estimate_noise`).
    On three train meshes at medium noise (PCA normals, first round) 99% of points moved by under
    1.4-1.5 thicknesses more with K = 30 than with K = 15 (``docs/studies/grid_leaks.md``)."""


@dataclass
class OrientConfig:
    method: str = "exterior"
    """exterior (voxel exterior votes + propagation), mst, or gt (the papers' protocol), used when no
    sensor position is known."""
    use_viewpoint: bool = True
    """Orient toward the sensor where its position is known (``--viewpoint``, or the file's own for an
    organised PCD cloud or a non-default PCD VIEWPOINT) instead of by ``method``."""
    k: int = 10
    """Neighbours of the propagation graph (exterior and mst)."""
    voxel_factors: tuple = EXTERIOR_VOXEL_FACTORS
    """Voxel sizes of the exterior test in mean 8-NN spacings, finest first (``results/orientation.md``)."""
    voxel_weights: tuple = EXTERIOR_VOXEL_WEIGHTS
    """Weight of each voxel size's vote."""
    min_vote_consistency: float = MIN_VOTE_CONSISTENCY
    """Components whose exterior votes agree on fewer kNN edges are taken as open surfaces and
    oriented by MST; 0 disables the check."""
    probe_steps: tuple = EXTERIOR_PROBE_STEPS
    """Distances of the exterior test's probe pairs in voxels, nearest first (the nearest pair that
    tells the two sides apart decides)."""
    min_grid_agreement: float = MIN_GRID_AGREEMENT
    """A finer grid's exterior votes are used on a component only where they agree with the coarsest
    grid's on this share of the points both decide (a flood fill that leaked through a noisy cloud's
    gaps votes at chance level); 0 uses every grid."""


@dataclass
class PoissonConfig:
    depth: int = 9
    scale: float = 1.1
    point_weight: float = 4.0
    trim_quantile: float = 0.0
    """Remove vertices whose Poisson density is under this quantile, on clouds the noise test calls clean."""
    noisy_trim_quantile: float = 0.02
    """The same on clouds the noise test calls noisy (where low-density vertices are mostly spurious)."""
    support_trim: float = 3.0
    """Remove mesh vertices farther from the data than this many spacings (the larger of the cloud's
    spacing and the nearest point's own), on every cloud: what Poisson closes over holes and open
    boundaries (``results/real_scans.md``); 0 keeps the whole mesh."""


@dataclass
class EvalConfig:
    samples: int = 200_000
    """Samples per surface for the distances."""
    coverage_tol: float = 0.005
    """A GT sample is covered when the reconstruction is within this fraction of the diagonal."""


@dataclass
class PipelineConfig:
    clean: CleanConfig = field(default_factory=CleanConfig)
    normals: NormalsConfig = field(default_factory=NormalsConfig)
    denoise: DenoiseConfig = field(default_factory=DenoiseConfig)
    orient: OrientConfig = field(default_factory=OrientConfig)
    poisson: PoissonConfig = field(default_factory=PoissonConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    @classmethod
    def from_yaml(cls, path: str | Path = PROJECT_ROOT / "configs" / "pipelines.yaml") -> PipelineConfig:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"--config: expected a YAML file, got {str(path)!r} (not found)")
        return _build(cls, yaml.safe_load(path.read_text()) or {}, str(path))

    def to_dict(self) -> dict:
        return asdict(self)

    def override(self, assignments: list[str]) -> PipelineConfig:
        """A copy with dotted ``key=value`` overrides applied, e.g. ``poisson.depth=10``."""
        return _build(PipelineConfig, apply_assignments(self.to_dict(), assignments), "overrides")
