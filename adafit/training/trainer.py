"""The resumable training loop. Library code: it logs and returns; the CLI shows progress."""

from __future__ import annotations

import json
import logging
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from adafit.constants import JET_RCOND
from adafit.data.benchmark import Benchmark
from adafit.data.io import save_figure
from adafit.model.checkpoint import read_checkpoint, save_checkpoint
from adafit.model.config import AdaFitConfig
from adafit.model.fit import adafit_forward
from adafit.model.network import AdaFitNet
from adafit.training.loss import adafit_loss
from adafit.training.sampler import PatchBatch, PatchSampler

log = logging.getLogger(__name__)


@dataclass
class EpochResult:
    epoch: int
    seconds: float
    loss: float
    normal_loss: float
    val_rms_deg: dict
    failed_solves: int


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)


def training_shapes(cfg: AdaFitConfig, bench: Benchmark | None = None, *, splits: tuple | None = None,
                    labels: str = "sample", draw: int | None = None, stretch: float = 0.0):
    """The benchmark's clouds of ``splits`` (default ``cfg.train.splits``) at the configured variants,
    with the GT normals named by ``labels`` (:data:`adafit.constants.LABELS`). With ``draw`` the
    noisy and density-varied clouds are that fresh realisation (:meth:`Benchmark.redraw`), not the
    stored one; ``stretch`` as in :meth:`Benchmark.redraw` (then the clean clouds are redrawn too)."""
    bench = bench or Benchmark()
    splits = cfg.train.splits if splits is None else splits

    def one(name: str, variant: str):
        if draw is None or (variant == "none" and not stretch):
            return bench.load(name, variant, labels=labels)
        return bench.redraw(name, variant, draw, labels=labels, stretch=stretch)

    return [one(n, v) for sp in splits for n in bench.names(sp) for v in cfg.train.variants]


def validate(net: AdaFitNet, val: PatchBatch, variants: list[str], batch_size: int = 512) -> dict:
    """RMS unoriented angle error (degrees) on the validation patches, per variant and overall."""
    net.eval()
    errs = []
    with torch.no_grad():
        for s in range(0, len(val.patches), batch_size):
            out = adafit_forward(net, val.patches[s : s + batch_size], check=False, neighbour_normals=False)
            cos = (out.normals * val.normals[s : s + batch_size]).sum(-1).abs().clamp(max=1.0)
            errs.append(torch.rad2deg(torch.acos(cos)))
    net.train()
    err = torch.cat(errs).numpy()
    res = {"all": float(np.sqrt(np.mean(err**2)))}
    var = np.asarray(variants)[val.cloud]
    for v in dict.fromkeys(variants):
        res[v] = float(np.sqrt(np.mean(err[var == v] ** 2)))
    res["mean"] = selection_figure(res)
    return res


def selection_figure(res: dict) -> float:
    """What checkpoints are selected on: the mean of the per-variant RMS errors (the benchmark's own
    average over its columns), not the RMS over all patches, which the high-noise ones dominate."""
    per_variant = [v for k, v in res.items() if k not in ("all", "mean")]
    return float(np.mean(per_variant))


def train(
    cfg: AdaFitConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    bench: Benchmark | None = None,
    on_batch: Callable[[int, int, float], None] | None = None,
    on_epoch: Callable[[EpochResult], None] | None = None,
) -> Path:
    """Train ``cfg`` into ``out_dir`` (``last.pt``, ``best.pt``, ``log.jsonl``, ``val.png``).

    With ``resume`` training continues from ``out_dir/last.pt`` (its config must equal ``cfg``'s
    model config); patches are drawn from a generator seeded per epoch, so a resumed run repeats
    an uninterrupted one. ``on_batch(batch, n_batches, loss)`` and ``on_epoch(result)`` report progress.
    Returns the path of the best checkpoint.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tc = cfg.train
    torch.set_num_threads(tc.threads)
    seed_everything(tc.seed)
    net = AdaFitNet(cfg.model)
    opt = torch.optim.Adam(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    start_epoch, best, history, wall = 0, math.inf, [], 0.0
    if tc.init_from and not resume:
        init = read_checkpoint(tc.init_from)
        if AdaFitConfig.from_dict(init["config"], where=str(tc.init_from)).model != cfg.model:
            raise ValueError(f"train.init_from: {tc.init_from} was trained with another model config than {cfg.name}'s")
        net.load_state_dict(init["state_dict"])
        log.info("initialised from %s", tc.init_from)
    if resume:
        last = out / "last.pt"
        ck = read_checkpoint(last)
        saved = AdaFitConfig.from_dict(ck["config"], where=str(last))  # defaults fill settings newer than the run
        if saved.model != cfg.model:
            raise ValueError(f"--resume: {last} was trained with another model config; use a new output directory")
        saved_loss = saved.loss
        if saved_loss != cfg.loss:
            raise ValueError(f"--resume: {last} was trained with loss {saved_loss}, not {cfg.loss}; pass the same "
                             "loss settings (e.g. --set loss.normal=...) or use a new output directory")
        net.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optimizer"])
        start_epoch, history, wall = ck["epoch"], ck["history"], ck.get("wall_seconds", 0.0)
        best = min((selection_figure(h["val_rms_deg"]) for h in history), default=math.inf)
        torch.set_rng_state(ck["torch_rng"])
        log.info("resumed %s at epoch %d", last, start_epoch)
    bench = bench or Benchmark()
    shapes = training_shapes(cfg, bench, labels=tc.labels)
    variants = [s.meta["variant"] for s in shapes]
    variant_ids = {v: i for i, v in enumerate(dict.fromkeys(variants))}
    cloud_group = torch.tensor([variant_ids[v] for v in variants])
    sampler = PatchSampler(shapes, cfg.model.scales[0], seed=tc.seed, hard_fraction=tc.hard_fraction, hard_k=tc.hard_k,
                           support=tc.support)
    if tc.val_splits:
        val_shapes = training_shapes(cfg, bench, splits=tc.val_splits)
        val = PatchSampler(val_shapes, cfg.model.scales[0], seed=tc.seed, support=tc.support).validation(tc.val_per_cloud)
        variants = [s.meta["variant"] for s in val_shapes]
    else:
        val = sampler.validation(tc.val_per_cloud)
    n_batches = max(1, (tc.patches_per_cloud * len(shapes)) // tc.batch_size)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=tc.epochs * n_batches, eta_min=tc.lr_min)
    if resume and "scheduler" in ck:
        sched.load_state_dict(ck["scheduler"])
    elif resume:  # checkpoints from before the scheduler state was saved: replay its steps
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            for _ in range(start_epoch * n_batches):
                sched.step()
    t_run = time.perf_counter()
    net.train()
    for epoch in range(start_epoch, tc.epochs):
        t0 = time.perf_counter()
        if tc.fresh_noise:
            shapes = training_shapes(cfg, bench, labels=tc.labels, draw=epoch, stretch=tc.stretch)
            sampler = PatchSampler(shapes, cfg.model.scales[0], seed=tc.seed, hard_fraction=tc.hard_fraction,
                                   hard_k=tc.hard_k, support=tc.support)
        sampler.rng = np.random.default_rng([tc.seed, epoch])
        sampler.draw_sources([tc.seed, epoch])
        tot = nl = 0.0
        failed = 0
        for bi in range(n_batches):
            batch = sampler.batch(tc.batch_size)
            o = adafit_forward(net, batch.patches, check=False)
            ok = o.rcond > JET_RCOND
            failed += int((~ok).sum())
            s = o.weights.shape[1]
            terms = adafit_loss(o.normals, batch.normals, o.neighbour_normals, batch.neighbour_normals[:, :s],
                                o.weights, o.offsets, cfg.loss, mask=ok, groups=cloud_group[batch.cloud])
            if not torch.isfinite(terms.total):
                raise FloatingPointError(f"training diverged at epoch {epoch + 1}, batch {bi + 1} (loss {terms.total.item()})")
            opt.zero_grad(set_to_none=True)
            terms.total.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            opt.step()
            sched.step()
            tot += terms.total.item()
            nl += terms.normal.item()
            if on_batch is not None:
                on_batch(bi + 1, n_batches, terms.total.item())
        if failed:
            log.warning("epoch %d: %d patches had an ill-conditioned jet solve and were left out of the loss", epoch + 1, failed)
        vres = validate(net, val, variants)
        dt = time.perf_counter() - t0
        wall += dt
        res = EpochResult(epoch + 1, dt, tot / n_batches, nl / n_batches, vres, failed)
        history.append(res.__dict__)
        extra = {"epoch": epoch + 1, "best": min(best, vres["mean"]), "history": history, "wall_seconds": wall,
                 "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "torch_rng": torch.get_rng_state()}
        if vres["mean"] < best:
            best = vres["mean"]
            save_checkpoint(out / "best.pt", net, cfg, extra={k: extra[k] for k in ("epoch", "history", "wall_seconds")})
        save_checkpoint(out / "last.pt", net, cfg, extra=extra)
        with open(out / "log.jsonl", "a") as fh:
            fh.write(json.dumps(res.__dict__) + "\n")
        plot_validation(history, out / "val.png", title=cfg.name)
        if on_epoch is not None:
            on_epoch(res)
        if tc.max_minutes and (time.perf_counter() - t_run) / 60 > tc.max_minutes:
            log.info("stopping after %.1f min (train.max_minutes)", (time.perf_counter() - t_run) / 60)
            break
    return out / "best.pt"


def plot_validation(history: list[dict], path: Path, *, title: str = "") -> None:
    """Validation RMS angle error per epoch and variant, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    epochs = [h["epoch"] for h in history]
    for key in history[0]["val_rms_deg"]:
        ax.plot(epochs, [h["val_rms_deg"][key] for h in history], label=key, lw=2 if key == "all" else 1)
    ax.set_xlabel("epoch")
    ax.set_ylabel("validation RMS angle error (°)")
    ax.set_title(f"{title}: validation patches")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path)
