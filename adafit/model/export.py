"""Ship a trained model: ``python -m adafit.model.export runs/adafit-lite/best.pt --name adafit-lite``.

Writes ``adafit/checkpoints/<name>.pt`` (weights, config, training history; no optimiser state)
and ``<name>.json``, a card with what it was trained on, for how long, and its validation error.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from adafit.cli import cli_main
from adafit.data.benchmark import Benchmark
from adafit.data.io import atomic_path
from adafit.model.checkpoint import load_model, save_checkpoint
from adafit.model.registry import CHECKPOINT_DIR


def export(src: Path, name: str, dest_dir: Path = CHECKPOINT_DIR) -> tuple[Path, Path]:
    """Copy a training checkpoint's model into the shipped checkpoints with its card."""
    net, cfg, extra = load_model(src)
    cfg.name = name
    hist = extra.get("history", [])
    dest_dir.mkdir(parents=True, exist_ok=True)
    pt = dest_dir / f"{name}.pt"
    keep = {k: extra[k] for k in ("epoch", "history", "wall_seconds") if k in extra}
    save_checkpoint(pt, net, cfg, extra=keep)
    bench = Benchmark()
    card = {
        "name": name,
        "source": str(src),
        "config": cfg.to_dict(),
        "trained_on": {"benchmark": bench.config.digest(), "splits": list(cfg.train.splits),
                       "shapes": [n for split in cfg.train.splits for n in bench.names(split)],
                       "variants": list(cfg.train.variants)},
        "selected_on": {"splits": list(cfg.train.val_splits) or list(cfg.train.splits),
                        "patches_per_cloud": cfg.train.val_per_cloud},
        "epoch": extra.get("epoch"),
        "epochs_planned": cfg.train.epochs,
        "wall_seconds": extra.get("wall_seconds"),
        "final_validation_rms_deg": hist[-1]["val_rms_deg"] if hist else None,
        "parameters": sum(p.numel() for p in net.parameters()),
    }
    js = dest_dir / f"{name}.json"
    with atomic_path(js) as tmp:
        tmp.write_text(json.dumps(card, indent=1))
    return pt, js


@cli_main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m adafit.model.export", description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--name", required=True)
    args = ap.parse_args(argv)
    pt, js = export(args.checkpoint, args.name)
    print(f"wrote {pt} ({pt.stat().st_size / 1e6:.2f} MB) and {js}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
