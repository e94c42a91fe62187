"""AdaFit inference: normals of a whole cloud or of query points from a trained checkpoint."""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numpy as np
import torch
from scipy.spatial import cKDTree

from adafit.auto_k import auto_k
from adafit.constants import PRECISIONS
from adafit.geometry.knn import random_sources
from adafit.geometry.ordering import spatial_order
from adafit.geometry.patches import extract_patches
from adafit.geometry.validate import as_indices, as_points, check_no_duplicates
from adafit.model.checkpoint import load_model
from adafit.model.fit import adafit_forward
from adafit.model.registry import resolve_checkpoint

log = logging.getLogger(__name__)


def resolve_device(device: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; other names are checked."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device: expected an available device, got {device!r} (no CUDA here)")
    try:
        return torch.device(device)
    except RuntimeError:
        raise ValueError(f"device: expected 'auto', 'cpu' or 'cuda[:n]', got {device!r}") from None


@lru_cache(maxsize=1)
def native_bfloat16() -> bool:
    """Whether this CPU has bfloat16 dot-product instructions (x86 ``avx512_bf16`` or ``amx_bf16``, as Linux
    reports them in ``/proc/cpuinfo``); False where that cannot be read."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            flags = next((line.split(":", 1)[1].split() for line in fh if line.startswith("flags")), [])
    except OSError:
        return False
    return bool({"avx512_bf16", "amx_bf16"} & set(flags)) and torch.ops.mkldnn._is_mkldnn_bf16_supported()


def resolve_precision(precision: str, device: torch.device) -> str:
    """``precision`` (:data:`adafit.constants.PRECISIONS`) as the network runs it on ``device``: ``float32`` or ``bfloat16``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "bfloat16" and device.type != "cpu":
        raise ValueError(f"precision: bfloat16 runs on a CPU, got device {device}")
    if precision == "auto":
        return "bfloat16" if device.type == "cpu" and native_bfloat16() else "float32"
    return precision


@lru_cache(maxsize=4)
def _cached_model(path: str, mtime: float, device: str, precision: str = "float32"):
    net, cfg, extra = load_model(path, device=device)
    net.fuse_batchnorm_()
    if not net.use_fused_kernels_():
        log.info("%s: oneDNN fused kernels unavailable or not equal here; plain layers", path)
    if precision == "bfloat16":
        net.use_bfloat16_()
    return net, cfg, extra


def model_patch_size(model: str = "adafit-lite", device: str = "auto", precision: str = "float32") -> int:
    """The fewest points a cloud needs for ``model``'s normals: its input patch (``scales[0]``). ``precision``: the
    one the normals will be computed in (the model is loaded once for both)."""
    path = resolve_checkpoint(model)
    dev = resolve_device(device)
    return int(_cached_model(str(path), path.stat().st_mtime, str(dev), resolve_precision(precision, dev))[1]
               .model.scales[0])


#: Patches per forward pass. Small batches keep the per-point features in the CPU's caches (20,000 normals,
#: one thread: 14 s at 128 against 25 s at 1,024, ``benchmarks/batch_size.py``, beside other jobs); the
#: outputs do not depend on it (tested).
ADAFIT_BATCH = 128

#: Queries per kNN search in inference (their float32 patches: 4096 x 512 x 3 x 4 bytes = 25 MB).
KNN_CHUNK = 4096


def estimate_normals_adafit(points, model: str = "adafit-lite", *, query=None, batch_size: int = ADAFIT_BATCH,
                            device: str = "auto", progress=None, refit: int = 0,
                            support: int | str | None = None, precision: str = "float32") -> np.ndarray:
    """AdaFit normals: (n, 3) points -> (m, 3) unit normals at ``query`` (all points if None).

    The cloud needs at least as many points as the model's input patch (``scales[0]``). On a CPU the
    chunks of queries run on ``torch.get_num_threads()`` threads, one each; for the call's duration torch's
    own thread count is set to 1 (and then restored), and ``progress`` may be called from those threads.

    ``support``: how many of the nearest points a patch spans. None, or the patch size: the ``scales[0]`` nearest
    points. More: the query and its nearest points among a random ``scales[0] / support`` of the cloud
    (:func:`adafit.geometry.knn.random_sources`, the same for every call on the cloud), a wider patch
    with the same number of points. ``"auto"``: from the cloud's measured noise (:func:`adafit.auto_k.auto_k`).
    """
    pts = as_points(points, min_points=model_patch_size(model, device, precision))
    check_no_duplicates(pts)
    idx = np.arange(len(pts)) if query is None else as_indices(query, len(pts))
    return network_normals(pts, idx, model, tree=cKDTree(pts), batch_size=batch_size, device=device,
                           progress=progress, refit=refit, support=support, precision=precision)


def network_normals(pts: np.ndarray, idx: np.ndarray, model: str, *, tree: cKDTree, batch_size: int = ADAFIT_BATCH,
                    device: str = "auto", progress=None, refit: int = 0,
                    support: int | str | None = None, precision: str = "float32",
                    patch: int | None = None) -> np.ndarray:
    """:func:`estimate_normals_adafit` on a cloud already checked: ``pts`` (n, 3) float64 without duplicates and of
    at least the model's patch, ``idx`` (m,) valid indices, ``tree`` a KD-tree built on ``pts`` (shared with the
    caller's own searches). ``patch``: the points of each input patch, at most the model's (None: the model's;
    fewer: the same layers over a proportionally smaller cascade, ``ModelConfig.cascade``)."""
    path = resolve_checkpoint(model)
    dev = resolve_device(device)
    net, cfg, _ = _cached_model(str(path), path.stat().st_mtime, str(dev), resolve_precision(precision, dev))
    check_batch_size(batch_size)
    k = cfg.model.cascade(patch)[0]
    sources = patch_sources(pts, k, support, tree=tree)
    if sources is not None:
        tree = cKDTree(pts[sources])
    out = np.empty((len(idx), 3))
    # Queries in Z-order, so that each search's tree nodes and gathered points stay in the caches. The kNN
    # search runs over many queries at once (one call per KNN_CHUNK: thread start-up per call is what made
    # it slow), the network over ``batch_size`` patches at a time.
    order = spatial_order(pts[idx])
    chunk = max(batch_size, KNN_CHUNK // batch_size * batch_size)
    starts = list(range(0, len(idx), chunk))

    stop = threading.Event()  # set when the caller is interrupted: the other threads end after their batch

    def run(my_starts, knn_workers):
        with torch.inference_mode():
            for c in my_starts:
                if stop.is_set():
                    return
                rows = order[c:c + chunk]
                patches = extract_patches(pts, idx[rows], k, tree=tree, dtype=torch.float32, workers=knn_workers,
                                          sources=sources).points
                for s in range(0, len(patches), batch_size):
                    if stop.is_set():
                        return
                    p = patches[s:s + batch_size].to(dev)
                    res = adafit_forward(net, p, check=True, neighbour_normals=False, refit=refit, patch=k)
                    out[rows[s:s + len(p)]] = res.normals.double().cpu().numpy()
                    if progress is not None:
                        progress(len(p))

    threads = torch.get_num_threads()
    if dev.type != "cpu" or threads == 1 or len(starts) == 1:
        run(starts, -1)
    else:
        # On a CPU, one chunk per thread, each single-threaded: the network's many small operations then
        # run without the thread pool's hand-overs (0.85x the time of 100k normals on 2 cores)
        torch.set_num_threads(1)
        pool = ThreadPoolExecutor(threads)
        try:
            for done in [pool.submit(run, starts[i::threads], 1) for i in range(threads)]:
                done.result()
        finally:  # an interrupt (SIGINT, SIGTERM) lands here without waiting for the other chunks
            stop.set()
            pool.shutdown(wait=True, cancel_futures=True)
            torch.set_num_threads(threads)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    if not np.isfinite(out).all():
        raise ValueError(f"estimate_normals: {model} produced non-finite normals")
    return out


def patch_sources(points: np.ndarray, patch: int, support: int | str | None, *,
                  tree: cKDTree | None = None) -> np.ndarray | None:
    """The points AdaFit's patches of ``patch`` points draw from to span ``support`` of an (n, 3) cloud
    (:func:`estimate_normals_adafit`): ascending (m,) int indices, or None for all points. ``tree``: a KD-tree
    already built on ``points``."""
    check_support(support, patch)
    if isinstance(support, str):
        support = auto_k(points, "adafit", tree=tree)
    elif support is None:
        return None
    support = min(int(support), len(points))
    return None if support <= patch else random_sources(len(points), patch / support)


def check_support(support, patch: int) -> None:
    """``ValueError`` unless ``support`` is what :func:`estimate_normals_adafit` takes for a model of ``patch``
    points: None, ``"auto"`` or an integer of at least ``patch``."""
    if support is None or (isinstance(support, str) and support == "auto"):
        return
    if not isinstance(support, (int, np.integer)) or isinstance(support, bool) or support < patch:
        raise ValueError(f"support: expected None, 'auto' or an integer of at least the model's patch ({patch}), "
                         f"got {support!r}")


def check_batch_size(batch_size) -> None:
    """``ValueError`` unless ``batch_size`` (patches per forward pass) is a positive integer."""
    if not isinstance(batch_size, (int, np.integer)) or isinstance(batch_size, bool) or batch_size < 1:
        raise ValueError(f"estimate_normals: expected a positive batch_size, got {batch_size!r}")
