"""Saving and loading AdaFit checkpoints, with clear errors for missing, truncated or mismatched files."""

from __future__ import annotations

import logging
from pathlib import Path

import torch

from adafit.data.io import atomic_path
from adafit.model.config import AdaFitConfig
from adafit.model.network import AdaFitNet

log = logging.getLogger(__name__)

FORMAT = "adafit-checkpoint/1"


def save_checkpoint(path: str | Path, net: AdaFitNet, cfg: AdaFitConfig, *, extra: dict | None = None) -> None:
    """Write the model's weights, its config and ``extra`` (epoch, optimiser state, metrics) atomically."""
    payload = {"format": FORMAT, "config": cfg.to_dict(), "state_dict": net.state_dict(), **(extra or {})}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def read_checkpoint(path: str | Path) -> dict:
    """The raw checkpoint dict; ``ValueError`` if the file is missing, truncated or not ours."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path}: expected an existing file, got none")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError, ValueError) as exc:
        raise ValueError(f"checkpoint {path}: expected a torch checkpoint, could not read it (truncated or corrupt: {exc})") from None
    except Exception as exc:  # noqa: BLE001 - the unpickler raises arbitrary types on foreign files
        raise ValueError(f"checkpoint {path}: expected a torch checkpoint, could not read it ({type(exc).__name__}: {exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"checkpoint {path}: expected format {FORMAT!r}, got {payload.get('format') if isinstance(payload, dict) else type(payload).__name__!r}")
    return payload


def load_model(path: str | Path, *, device: str | torch.device = "cpu") -> tuple[AdaFitNet, AdaFitConfig, dict]:
    """Model (in eval mode), config and the checkpoint's other entries."""
    payload = read_checkpoint(path)
    cfg = AdaFitConfig.from_dict(payload["config"], where=f"checkpoint {path}")
    net = AdaFitNet(cfg.model)
    try:
        net.load_state_dict(payload["state_dict"])
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise ValueError(f"checkpoint {path}: weights do not match its config ({first})") from None
    net.to(device).eval()
    rest = {k: v for k, v in payload.items() if k not in ("state_dict", "config", "format")}
    return net, cfg, rest
