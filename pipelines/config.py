"""Typed settings of both jobs: the one source of their defaults.

Every field is a :func:`adafit.settings.setting` with its range next to its default. A YAML preset
(``--config``, e.g. ``configs/pipelines.yaml``, empty by default) and ``--set key=value`` only override.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from adafit.constants import GATE_Z, PRECISIONS
from adafit.geometry.cleaning import MAX_POINTS, MERGE_TOLERANCE, OUTLIER_GLOBAL_RATIO, OUTLIER_K, OUTLIER_RATIO
from adafit.geometry.denoise import MAX_MOVE, MAX_NOISE_RATIO, NOISE_QUANTILE, RANGE_NORMAL_ANGLE, UPDATE_ITERATIONS, UPDATE_K
from adafit.geometry.orientation import (
    EXTERIOR_PROBE_STEPS,
    EXTERIOR_VOXEL_FACTORS,
    EXTERIOR_VOXEL_WEIGHTS,
    MIN_GRID_AGREEMENT,
    MIN_VOTE_CONSISTENCY,
    ORIENT_K,
    UP_EXTENT_RATIO,
    UP_MIN_Z,
)
from adafit.geometry.poisson import POISSON_DEPTH, POISSON_DEPTHS, POISSON_POINT_WEIGHT, POISSON_SCALE
from adafit.geometry.support import SUPPORT_SAMPLES, SUPPORT_TRIM_SPACINGS
from adafit.geometry.tiling import POISSON_CELL_SPACINGS
from adafit.normals import CLASSICAL, NormalsConfig, gate_setting, parse_gate
from adafit.settings import (
    apply_assignments,
    boolean,
    build,
    int_in,
    number_in,
    numbers,
    one_of,
    read_yaml,
    setting,
    to_dict,
)

FRACTION = number_in(0.0, 1.0, hi_open=True)


def class_codes(v):
    """The ``input.classes`` check: None, or class codes/names (``"2,6"``, ``"ground,building"``, ``[2, 6]``) as a
    sorted tuple of ASPRS codes (:func:`adafit.data.survey.parse_classes`)."""
    from adafit.data.survey import parse_classes

    if v is None:
        return None
    try:
        return parse_classes(v)
    except ValueError as exc:
        raise ValueError(str(exc).removeprefix("classes: ")) from None


class_codes.expects = "class codes or names"
NON_NEGATIVE = number_in(0.0)
POSITIVE = number_in(0.0, lo_open=True)


@dataclass
class InputConfig:
    """What is taken from the input before cleaning (survey files: LAS/LAZ classes)."""

    classes: tuple | None = setting(None, check=class_codes)
    """LAS/LAZ point classes to keep, as ASPRS codes or names (``[2, 6]``, ``"ground,building"``); None (default):
    every class except low and high noise (7, 18), which are dropped and counted. A list needs a classified input."""


@dataclass
class CleanConfig:
    """The cleaning stage (:func:`adafit.geometry.cleaning.clean_cloud`), first in both jobs."""

    enabled: bool = setting(True, check=boolean)
    """Off: the cloud must already be finite and free of duplicates (the estimators check)."""
    merge_tolerance: float = setting(MERGE_TOLERANCE, check=NON_NEGATIVE)
    """Points closer than this many spacings are merged (exact duplicates always are)."""
    outlier_ratio: float = setting(OUTLIER_RATIO, check=NON_NEGATIVE)
    """Remove points whose mean distance to ``outlier_k`` neighbours exceeds this many times their
    neighbours' median; 0 keeps every point."""
    outlier_global_ratio: float = setting(OUTLIER_GLOBAL_RATIO, check=NON_NEGATIVE)
    """... or exceeds this many times its median over the cloud (a scatter of outliers); 0 turns it off."""
    outlier_k: int = setting(OUTLIER_K, check=int_in(1))
    """Neighbours of the outlier test."""
    max_points: int = setting(MAX_POINTS, check=int_in(0))
    """Voxel-thin clouds above this many points (``results/large_scans.md``); 0 never thins."""


def _pipeline_normals() -> NormalsConfig:
    """The jobs' normals: the estimator's defaults, without smoothing (the jobs denoise noisy clouds instead;
    smoothing raised the train meshes' medium-noise RMSE, ``research/reports/pipeline_smooth_auto_2026-12-17.md``)."""
    return NormalsConfig(smooth="never")


@dataclass
class DenoiseConfig:
    """The normal-guided position update of Lu et al. 2020, where the noise can explain a move
    (:func:`adafit.geometry.denoise.surface_test`, :func:`adafit.geometry.denoise.guarded_update`)."""

    mode: str = setting("auto", check=one_of("auto", "always", "never"))
    """always, never, or auto: denoise when the noise test finds the cloud noisy (``auto_threshold``)."""
    auto_threshold: float = setting(0.00225, check=NON_NEGATIVE)
    """A cloud is noisy when its neighbourhood thickness (:func:`adafit.geometry.noise.estimate_noise`, k = 16)
    exceeds this fraction of its bounding-box diagonal (``research/reports/pipeline_tuning.md``)."""
    rounds: int = setting(1, check=int_in(1, 10))
    """Rounds of (estimate normals, move points); normals re-estimated after each round."""
    k: int = setting(UPDATE_K, check=int_in(2))
    """Neighbours of the update, the point itself included."""
    iterations: int = setting(UPDATE_ITERATIONS, check=int_in(1))
    """Position-update iterations per round."""
    classes: tuple | None = setting(None, check=class_codes)
    """A classified input's ASPRS classes that are denoised (codes or names, ``"2,6"``, ``"ground,building"``); None
    (default): every class but vegetation (3, 4, 5) and wires and towers (13, 14, 15), whose returns are no surface. Each class is denoised against its
    own points only (0 and 1, never classified and unclassified, together)."""
    max_noise_ratio: float = setting(MAX_NOISE_RATIO, check=POSITIVE)
    """A point moves only where its K-neighbourhood is a resolved surface: a plane explains it to within this many
    times its class's noise level (:func:`adafit.geometry.denoise.surface_test`)."""
    noise_quantile: float = setting(NOISE_QUANTILE, check=number_in(0.0, 1.0, lo_open=True, hi_open=True))
    """A class's noise level: this quantile of its neighbourhoods' plane residuals (the flattest show the sensor)."""
    max_move: float = setting(MAX_MOVE, check=POSITIVE)
    """No point moves farther than this many times its neighbourhood's noise estimate (its plane residual)."""
    direction: str = setting("auto", check=one_of("auto", "free"))
    """``auto``: along the range where the sensor is known (vertical for airborne LAS/LAZ, the ray to a viewpoint or
    an E57 pose), free elsewhere; ``free``: the update's own direction everywhere."""
    range_angle: float = setting(RANGE_NORMAL_ANGLE, check=number_in(0.0, 90.0, lo_open=True))
    """Along a range, only neighbours whose normals lie within this many degrees of the point's count."""


@dataclass
class OrientConfig:
    """Consistent orientation (:func:`adafit.geometry.orientation.orient_normals`)."""

    method: str = setting("auto", check=one_of("auto", "viewpoint", "exterior", "mst", "up", "reference"))
    """``auto``: toward the sensor where its position is known (a given viewpoint, an organised PCD's own, an
    E57's scan poses), else ``up`` for a LAS/LAZ cloud wider than high (``up_extent_ratio``: airborne lidar), else
    ``exterior`` (voxel exterior votes + propagation); ``viewpoint`` (a sensor position is required), ``exterior``,
    ``mst``, ``up`` (positive z, walls from their neighbours: :func:`adafit.geometry.orientation.orient_up`), or
    ``reference`` (agree with the truth's normals, on a shape that has them: the papers' protocol)."""
    k: int = setting(ORIENT_K, check=int_in(1))
    """Neighbours of the propagation graph."""
    voxel_factors: tuple = setting(EXTERIOR_VOXEL_FACTORS, check=numbers(POSITIVE))
    """Voxel sizes of the exterior test in mean 8-NN spacings, finest first (``results/orientation.md``)."""
    voxel_weights: tuple = setting(EXTERIOR_VOXEL_WEIGHTS, check=numbers(NON_NEGATIVE))
    """Weight of each voxel size's vote."""
    min_vote_consistency: float = setting(MIN_VOTE_CONSISTENCY, check=number_in(0.0, 1.0))
    """Components whose exterior votes agree on fewer kNN edges are taken as open surfaces and oriented by MST."""
    probe_steps: tuple = setting(EXTERIOR_PROBE_STEPS, check=numbers(POSITIVE))
    """Distances of the exterior test's probe pairs in voxels, nearest first."""
    min_grid_agreement: float = setting(MIN_GRID_AGREEMENT, check=number_in(0.0, 1.0))
    """A finer grid's exterior votes are used on a component only where they agree with the coarsest grid's on
    this share of the points both decide; 0 uses every grid."""
    up_min_z: float = setting(UP_MIN_Z, check=number_in(0.0, 1.0, lo_open=True))
    """``up``: normals with |n_z| at least this are turned up outright, the others follow their neighbours."""
    up_extent_ratio: float = setting(UP_EXTENT_RATIO, check=POSITIVE)
    """``auto`` takes ``up`` for a LAS/LAZ cloud whose longer horizontal side exceeds this many vertical extents."""


@dataclass
class PoissonConfig:
    """Screened Poisson (:func:`adafit.geometry.poisson.poisson_reconstruct`) and the trims after it."""

    depth: int = setting(POISSON_DEPTH, check=int_in(*POISSON_DEPTHS))
    """Octree depth: up to 2**depth cells along the longest side."""
    scale: float = setting(POISSON_SCALE, check=number_in(1.0))
    """Ratio of the reconstruction cube to the samples' bounding cube."""
    lattice: float = setting(0.0, check=NON_NEGATIVE)
    """Finest cell of a reconstruction cube on a lattice anchored at the input's origin, whatever frame the chain
    computes in (:func:`adafit.geometry.poisson.lattice_cube`; its depth replaces ``depth``, ``scale`` is unused),
    so that the solves of overlapping clouds (a survey's tiles) share their octree's cells; 0: the samples' bounding
    cube times ``scale``."""
    point_weight: float = setting(POISSON_POINT_WEIGHT, check=NON_NEGATIVE)
    """Weight of the screening term."""
    trim_quantile: float = setting(0.0, check=FRACTION)
    """Remove vertices whose Poisson density is under this quantile, on clouds the noise test calls clean."""
    noisy_trim_quantile: float = setting(0.02, check=FRACTION)
    """The same on clouds the noise test calls noisy (where low-density vertices are mostly spurious)."""
    support_trim: float = setting(SUPPORT_TRIM_SPACINGS, check=NON_NEGATIVE)
    """Remove mesh vertices farther from the data than this many spacings; 0 keeps the whole mesh."""
    threads: int = setting(1, check=int_in(0))
    """Threads of the Poisson solve; 0: all cores. One by default: Open3D's threaded solve crashes the process now and
    then (a segmentation fault in the test suite on this machine under load, 2026-12-21; Open3D issue #6828,
    PoissonRecon #298: none in 10,000 one-thread runs) and is not deterministic when the cores are shared (two runs
    gave meshes 0.07 apart); one thread is both safe and repeatable. The tiled job's parallelism is its workers'."""


@dataclass
class EvalConfig:
    """The reports' figures."""

    samples: int = setting(SUPPORT_SAMPLES, check=int_in(1000))
    """Surface samples of the support figures and of the distances to the truth."""
    coverage_tol: float = setting(0.005, check=POSITIVE)
    """A truth sample is covered when the reconstruction is within this fraction of the diagonal."""


@dataclass
class PipelineConfig:
    """Every setting of ``pipelines.reconstruct`` and ``pipelines.denoise``."""

    input: InputConfig = field(default_factory=InputConfig)
    clean: CleanConfig = field(default_factory=CleanConfig)
    normals: NormalsConfig = field(default_factory=_pipeline_normals)
    denoise: DenoiseConfig = field(default_factory=DenoiseConfig)
    orient: OrientConfig = field(default_factory=OrientConfig)
    poisson: PoissonConfig = field(default_factory=PoissonConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    @classmethod
    def from_dict(cls, raw: dict | None, where: str = "") -> PipelineConfig:
        """The defaults with a nested mapping's values (unknown keys and bad values refused)."""
        return build(cls, raw or {}, where)

    @classmethod
    def from_yaml(cls, path: str | Path) -> PipelineConfig:
        """The defaults with a YAML preset's values."""
        return cls.from_dict(read_yaml(path))

    def to_dict(self) -> dict:
        return to_dict(self)

    def override(self, assignments: list[str]) -> PipelineConfig:
        """A copy with dotted ``key=value`` overrides applied, e.g. ``poisson.depth=10``."""
        return PipelineConfig.from_dict(apply_assignments(self.to_dict(), assignments))

    def updated(self, **sections) -> PipelineConfig:
        """A copy with some sections' values replaced: ``cfg.updated(poisson={"depth": 10})``."""
        raw = self.to_dict()
        for name, values in sections.items():
            if name not in raw:
                raise ValueError(f"unknown setting {name}; expected one of {', '.join(raw)}")
            if not isinstance(values, dict):
                raise ValueError(f"setting {name}: expected a mapping of settings, got {values!r}")
            for key in values:
                if key not in raw[name]:
                    raise ValueError(f"unknown setting {name}.{key}; expected one of {', '.join(raw[name])}")
            raw[name].update(values)
        return PipelineConfig.from_dict(raw)


# ---------------------------------------------------------------------------------------------------------------
# the tiled jobs (pipelines.survey): ``--set tile.<name>=value``


def _text_or_empty(v):
    if not isinstance(v, str):
        raise ValueError("expected a name (empty: the pipelines' default)")
    return v


@dataclass
class TileConfig:
    """Settings of the tiled job (``--set tile.<name>=value``)."""

    budget: int = setting(250_000, check=int_in(1000))
    """Points a tile's core should hold (halo copies on top)."""
    size: float = setting(0.0, check=number_in(0.0))
    """Tile size (input units); 0: from ``budget`` and the density."""
    halo: float = setting(0.0, check=number_in(0.0))
    """Halo width (input units); 0: ``halo_margin * spacing * (sqrt(512 / 8) + 4)`` (adafit/geometry/tiling.py)."""
    halo_margin: float = setting(1.5, check=number_in(1.0))
    """Safety factor of the automatic halo."""
    spacing: float = setting(0.0, check=number_in(0.0))
    """Data spacing (median 8th-neighbour distance); 0: measured inside small windows of the block (any order)."""
    normals: str = setting("pca", check=_text_or_empty)
    """normals.method of every tile (empty: the pipelines' default, the AdaFit model). Default ``pca`` (k auto): on
    the 1M-point synthetic block it meshes as well as AdaFit at every point and as well as the gated AdaFit, over the
    top surface and within 1 m of creases, at a fraction of their normals' time (results/survey_scale.md,
    results/survey_creases.md), although the gated normals themselves are closer to the truth at creases: the mesh
    there is Poisson's, not the normals'."""
    gate: float | str | None = setting(GATE_Z, check=parse_gate)
    """normals.gate of every tile whose ``normals`` is an AdaFit model (:mod:`adafit.gate`): the network only where
    PCA's neighbourhood is thick, PCA's normal elsewhere; ``never``: the network at every point."""
    precision: str = setting("float32", check=one_of(*PRECISIONS))
    """normals.precision of every tile whose ``normals`` is an AdaFit model. ``float32`` (the default): every worker
    of a cluster computes the same normals whatever its CPU, and a stored tile's result is the same whichever worker
    made it; ``bfloat16`` is faster on workers with bfloat16 dot products (results/survey_creases.md); ``auto``
    lets each worker choose for itself."""
    denoise: str = setting("never", check=one_of("never", "always"))
    """Denoising of every tile (one decision for the block: the auto test is relative to a tile's diagonal)."""
    support_trim: float = setting(1.5, check=number_in(0.0))
    """``poisson.support_trim`` of every tile: mesh vertices farther than this many spacings from the data go
    (the pipelines' default is 3). 1.5 for airborne tiles: what a scanner above does not see (walls' middles, the
    undersides Poisson closes beneath crowns) is where two tiles' solves disagree in topology and a cut cannot be
    closed; trimmed at 1.5 spacings the 1M block's open seam fell from 2.65% to 0.35% of the section and the zipper's
    strips from 98 to 25 m^2, with the same truth RMSE and 100% coverage (results/survey_scale.md)."""
    depth: int = setting(0, check=int_in(0, POISSON_DEPTHS[1]))
    """Poisson depth of every tile's own cube (its points' bounding cube); 0: every tile's cube on one lattice of
    ``poisson_cell`` spacings (``poisson.lattice``), so that neighbours' octrees share their cells over the overlap
    and the two solves agree there."""
    poisson_cell: float = setting(POISSON_CELL_SPACINGS, check=POSITIVE)
    """The finest Poisson cell of every tile, in spacings (where ``depth`` is 0)."""
    weld_tol: float = setting(3.0, check=number_in(0.0))
    """Sections of two tiles within this many spacings of each other along a cut are zippered (the strip between
    them triangulated, :mod:`adafit.geometry.weld`); farther apart they stay open and are counted."""
    weld_meet: float = setting(1.0, check=number_in(0.0))
    """Zippered section vertices of the tile right of (above) a cut within this many spacings of the other tile's
    section move onto it, so the two sections meet and the strip between them is a sliver, not a curtain (a second
    sheet along the cut); 0 moves none."""
    weld_fill: float = setting(24.0, check=number_in(0.0))
    """Holes the join leaves at a cut (one tile's trimmed gap the other covers up to the cut, a neck of crown the two
    trim differently) up to this many spacings round, lying within half of it of that cut and away from the
    corners, are filled (:func:`adafit.geometry.weld.fill_holes`); 0 fills none. Each tile keeps its faces within
    half of it of its sides for the join."""
    weld_cap: float = setting(25.0, check=number_in(0.0))
    """Loops of a cut plane the zipper leaves open (two sections of different topology, a bubble one tile has and
    its neighbour not) up to this many spacings across are closed by a flat cap in the plane
    (:func:`adafit.geometry.weld.cap_loops`); 0 leaves them open."""
    chunk_size: int = setting(1_000_000, check=int_in(1000))
    """Points read per chunk of the partition pass."""
    classes: str = setting("", check=_text_or_empty)
    """LAS classes to keep (``2,6`` or ``ground,building``); empty: every class but noise (7, 18)."""
    samples: int = setting(20_000, check=int_in(1000))
    """Surface samples per tile of the invented-area figure."""
    single_mesh: str = setting("auto", check=one_of("auto", "always", "never"))
    """One ``mesh.ply`` of the whole block beside the tiles' meshes: ``auto`` up to
    :data:`pipelines.survey.output.SINGLE_MESH_FACES` faces, ``always`` (``--single-mesh``), ``never``."""
    poisson_threads: int = setting(1, check=int_in(0))
    """``poisson.threads`` of every tile; 0: all cores. Open3D's threaded solve is not deterministic when the cores
    are shared (two workers on two cores gave meshes 0.07 apart), one thread is: the parallelism is the workers'."""

    @classmethod
    def from_dict(cls, raw: dict | None) -> TileConfig:
        return build(cls, raw or {}, "tile")

    def to_dict(self) -> dict:
        return to_dict(self)

    def updated(self, **values) -> TileConfig:
        return TileConfig.from_dict({**self.to_dict(), **values})


def tile_normals(cfg: TileConfig) -> dict:
    """The ``normals`` section override of every tile of ``cfg``: its method (none: the pipelines' default model)
    and, for an AdaFit model, its gate and precision."""
    method = cfg.normals or NormalsConfig().method
    return {"method": method} if method in CLASSICAL else {"method": method, "gate": cfg.gate, "precision": cfg.precision}


def tile_cache_settings(cfg_dict: dict) -> dict:
    """What a stored tile result of ``cfg_dict`` (``TileConfig.to_dict()``) is keyed by: its settings, and where its
    normals are an AdaFit model the gate's own rule (:func:`adafit.normals.gate_setting`, ``gate_rule``: its constants
    change the normals); a tile of classical normals is keyed by its settings alone."""
    cfg = TileConfig.from_dict(cfg_dict)
    normals = tile_normals(cfg)
    rule = gate_setting(normals["method"], normals.get("gate"))
    return {**cfg_dict, "gate_rule": rule} if rule else dict(cfg_dict)
