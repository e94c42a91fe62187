"""Typed configuration of the AdaFit model and its training, with YAML presets in ``configs/``."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from adafit.constants import LABELS, TRAIN_SUPPORTS
from adafit.data.root import PROJECT_ROOT
from adafit.settings import apply_assignments


@dataclass
class ModelConfig:
    """The network and the fit it drives."""

    scales: tuple = (512, 192, 64)
    """Neighbourhood sizes of the cascade, largest first: the first is the input patch, the last
    the points the jet is fitted to. With ``use_csa`` off only the last is used."""
    point_dims: tuple = (64, 64, 128)
    """Widths of the per-point MLP applied to every input point."""
    csa_dim: int = 128
    """Width of the Cascaded Scale Aggregation layers (pooled vectors and per-point features)."""
    head_dims: tuple = (128, 64)
    """Hidden widths of the per-point head predicting weight and offset."""
    jet_order: int = 3
    """Order of the weighted least-squares jet."""
    use_offsets: bool = True
    """Predict per-point offsets (AdaFit); off reduces the model to weights only (DeepFit-like)."""
    use_csa: bool = True
    """Cascaded Scale Aggregation; off: a single-scale network on the last scale."""
    use_fine_branch: bool = False
    """A second per-point MLP on the fitted (last-scale) points rescaled to their own unit radius,
    its features joined to the cascade's before the head, so that fine detail is not seen only at
    the resolution of the largest patch. Off: the paper's network."""
    adaptive_ridge: bool = False
    """Predict, per patch, a ridge penalty for each curved degree of the jet (2, ..., ``jet_order``;
    :func:`adafit.geometry.jet.fit_jet`'s ``ridge``), so that one fit can be a full 3-jet at a sharp
    feature and near a plane fit where the patch is smooth and noisy. Off: the plain jet (the paper)."""
    use_point_stn: bool = False
    """Quaternion spatial transformer on the input points."""
    use_feature_stn: bool = False
    """Feature transformer after the first per-point layers."""
    weight_eps: float = 1e-3
    """Added to the sigmoid weights so that no weight is exactly zero."""

    def cascade(self, patch: int | None = None) -> tuple[int, ...]:
        """The cascade's neighbourhood sizes for input patches of ``patch`` points: ``scales`` for None or
        ``scales[0]``, else each scale times ``patch / scales[0]`` (rounded down), so that the same layers run on a
        smaller patch. ``ValueError`` unless ``patch`` is an integer of at most ``scales[0]`` whose last scale
        still holds the jet's coefficients."""
        full = tuple(int(s) for s in self.scales)
        if patch is None:
            return full
        from adafit.geometry.jet import n_coefficients

        if isinstance(patch, bool) or not isinstance(patch, (int, np.integer)) or not 0 < patch <= full[0]:
            raise ValueError(f"patch: expected an integer of at most the model's patch ({full[0]}), got {patch!r}")
        out = tuple(s * int(patch) // full[0] for s in full)
        if out[-1] < n_coefficients(self.jet_order):
            raise ValueError(f"patch: expected at least {-(-n_coefficients(self.jet_order) * full[0] // full[-1])} "
                             f"points (the jet's {n_coefficients(self.jet_order)} coefficients at the last scale), "
                             f"got {patch}")
        return out


NORMAL_LOSSES = ("sine", "sine_squared", "variant_rms")
"""Choices of :attr:`LossConfig.normal`."""


@dataclass
class LossConfig:
    """Weights of the loss terms (DeepFit's loss, which AdaFit follows)."""

    normal: str = "sine"
    """Per-patch normal term: ``sine`` (DeepFit's |n x n_gt|) or ``sine_squared`` (|n x n_gt|^2,
    the square the benchmark's RMS angle error averages, so large errors weigh more) or ``variant_rms``
    (the batch's RMS sine per noise variant, averaged over the variants: the benchmark's figure is the
    mean of per-column RMS errors, so a clean patch's error counts as much, relative to its column's,
    as a noisy one's; with ``sine_squared`` the high-noise patches dominate the gradient)."""
    consistency: float = 0.25
    """Weighted sine error of the jet's normals at the fitted points against their GT normals."""
    weight_reg: float = 0.05
    """Regulariser -log(w) averaged over the fitted points (DeepFit's). It is smallest when every weight
    is 1, so it pulls the fit toward uniform weights: at 0.05 ``adafit-lite-v1``'s weights saturated
    (126-128 effective points of 128), and with 0 they adapt (about 15 on clean clouds,
    ``research/reports/weight_usage.md``); ``adafit-lite`` trains with 0."""
    offset_reg: float = 0.1
    """Mean squared offset length (in units of the patch radius)."""

    def __post_init__(self) -> None:
        if self.normal not in NORMAL_LOSSES:
            raise ValueError(f"loss.normal: expected one of {NORMAL_LOSSES}, got {self.normal!r}")


@dataclass
class TrainConfig:
    """Optimisation and data of a training run."""

    epochs: int = 60
    """Passes over the training clouds."""
    patches_per_cloud: int = 500
    """Random patches drawn from each training cloud per epoch."""
    batch_size: int = 128
    lr: float = 5e-4
    """Adam learning rate (cosine-annealed to ``lr_min``)."""
    lr_min: float = 2e-5
    weight_decay: float = 0.0
    seed: int = 0
    variants: tuple = ("none", "low", "med", "high")
    """Benchmark variants of every train mesh used for training."""
    splits: tuple = ("train",)
    """Benchmark splits whose meshes are trained on (``train``, ``extra_train``)."""
    val_splits: tuple = ()
    """Benchmark splits of the validation patches (``val``: shapes from other collections, never
    trained on). Empty: held-out patches of the training clouds."""
    val_per_cloud: int = 40
    """Validation patches per validation cloud, centred on its benchmark test indices (never drawn
    for training)."""
    labels: str = "sample"
    """Training labels of noisy clouds: ``sample``, the normal of the sample each point was moved
    from (what the benchmark scores), or ``nearest_clean``, the normal of the clean sample nearest
    to the noisy point (CMG-Net's Chamfer normal). Validation always uses ``sample``."""
    hard_fraction: float = 0.0
    """Share of the training centres drawn by the GT normals' variation around them (sharp
    features, thin parts) instead of uniformly."""
    hard_k: int = 32
    """Neighbours over which that variation is measured."""
    fresh_noise: bool = False
    """Draw every noisy and density-varied training cloud anew each epoch (new noise, new density
    mask, the same clean samples; :meth:`~adafit.data.benchmark.Benchmark.redraw`) instead of
    training on the benchmark's one stored realisation of each."""
    stretch: float = 0.0
    """With ``fresh_noise``: each epoch's clouds, clean ones included, are first stretched along
    random orthogonal axes by factors in ``[1 / (1 + stretch), 1 + stretch]`` (normals mapped
    exactly), so every epoch also sees new shapes. 0: the meshes as they are."""
    support: str = "patch"
    """What the training patches span: ``patch``, the patch's own nearest points; ``auto``, on each cloud
    the support AdaFit's ``k="auto"`` gives it at inference (wider on dense, very noisy clouds, the
    neighbours then drawn from a random share of the cloud, new every epoch). Validation patches
    follow it."""
    init_from: str = ""
    """Start from this checkpoint's weights (same model config; a fine-tune), not from random ones."""
    max_minutes: float = 0.0
    """Stop after this wall time (minutes) at an epoch boundary; 0 for no limit."""
    threads: int = 2
    """torch CPU threads."""

    def __post_init__(self) -> None:
        self.splits, self.val_splits = tuple(self.splits), tuple(self.val_splits)
        bad = [s for s in self.splits if s not in ("train", "extra_train")]
        if bad or not self.splits:
            raise ValueError(f"train.splits: expected some of ('train', 'extra_train'), got {list(self.splits)}")
        if self.labels not in LABELS:
            raise ValueError(f"train.labels: expected one of {LABELS}, got {self.labels!r}")
        if not 0.0 <= self.hard_fraction <= 1.0:
            raise ValueError(f"train.hard_fraction: expected a share in [0, 1], got {self.hard_fraction}")
        if self.stretch < 0 or (self.stretch > 0 and not self.fresh_noise):
            raise ValueError(f"train.stretch: expected 0, or a factor > 0 with train.fresh_noise, got {self.stretch} "
                             f"with fresh_noise={self.fresh_noise}")
        if self.support not in TRAIN_SUPPORTS:
            raise ValueError(f"train.support: expected one of {TRAIN_SUPPORTS}, got {self.support!r}")
        if self.hard_k < 1:
            raise ValueError(f"train.hard_k: expected at least 1 neighbour, got {self.hard_k}")
        bad = [s for s in self.val_splits if s not in ("val", "extra_train") or s in self.splits]
        if bad:
            raise ValueError(f"train.val_splits: expected splits that are not trained on, 'val' or 'extra_train', "
                             f"got {list(self.val_splits)} with train.splits {list(self.splits)}")


@dataclass
class AdaFitConfig:
    """A full preset: model, loss and training."""

    name: str = "adafit-lite"
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, raw: dict, *, where: str = "config") -> AdaFitConfig:
        return _build(cls, raw or {}, where)

    @classmethod
    def from_yaml(cls, path: str | Path) -> AdaFitConfig:
        path = resolve_config(path)
        return cls.from_dict(yaml.safe_load(path.read_text()) or {}, where=str(path))

    def override(self, assignments: list[str]) -> AdaFitConfig:
        """A copy with dotted ``key=value`` overrides applied, e.g. ``train.epochs=5``."""
        return AdaFitConfig.from_dict(apply_assignments(self.to_dict(), assignments), where="overrides")


def resolve_config(path: str | Path) -> Path:
    """A preset name (``adafit-lite``) or a YAML path -> an existing file."""
    p = Path(path)
    for cand in (p, PROJECT_ROOT / "configs" / f"{path}.yaml", PROJECT_ROOT / "configs" / p.name):
        if cand.is_file():
            return cand
    raise ValueError(f"config: expected a preset name under configs/ or a YAML file, got {str(path)!r} (not found)")


def _build(cls, raw: Any, where: str):
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: expected a mapping for {cls.__name__}, got {type(raw).__name__}")
    known = {f.name: f for f in fields(cls)}
    extra = set(raw) - set(known)
    if extra:
        raise ValueError(f"{where}: unknown setting(s) {sorted(extra)} in {cls.__name__}; expected some of {sorted(known)}")
    kwargs = {}
    defaults = cls()
    for name, val in raw.items():
        default = getattr(defaults, name)
        if is_dataclass(default):
            kwargs[name] = _build(type(default), val, f"{where}.{name}")
        elif isinstance(default, tuple):
            kwargs[name] = tuple(val)
        elif isinstance(default, bool):
            if not isinstance(val, bool):
                raise ValueError(f"{where}: {name}: expected true/false, got {val!r}")
            kwargs[name] = val
        elif isinstance(default, (int, float)):
            num = val if isinstance(val, (int, float)) and not isinstance(val, bool) else _number_or_none(val)
            # YAML 1.1 reads 1e-4 (no dot) as a string; an integer setting takes no fraction
            if num is None or (isinstance(default, int) and not float(num).is_integer()):
                whole = " without a fraction" if isinstance(default, int) else ""
                raise ValueError(f"{where}: {name}: expected a number{whole}, got {val!r}")
            kwargs[name] = type(default)(num)
        else:
            kwargs[name] = type(default)(val) if isinstance(default, (int, float, str)) else val
    return cls(**kwargs)


def _number_or_none(val: Any) -> float | None:
    """A string such as ``1e-4`` as a float; None for anything that is not a finite number."""
    if not isinstance(val, str):
        return None
    try:
        out = float(val)
    except ValueError:
        return None
    return out if math.isfinite(out) else None
