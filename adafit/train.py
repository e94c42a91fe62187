"""Train an AdaFit preset: ``python -m adafit.train --config adafit-lite [--resume] [--set train.epochs=5]``."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from adafit.cli import cli_main, make_parser
from adafit.data.root import PROJECT_ROOT


@cli_main
def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    from adafit.model.config import AdaFitConfig
    from adafit.training.trainer import train

    ap = make_parser("python -m adafit.train", __doc__, script="adafit-train", examples=[
        "python -m adafit.train --config adafit-lite                      # writes runs/adafit-lite/",
        "python -m adafit.train --config adafit-lite --resume             # goes on from runs/adafit-lite/last.pt",
        "python -m adafit.train --config adafit-lite --set train.epochs=5 --out runs/try",
    ])
    ap.add_argument("--config", default="adafit-lite", help="preset name under configs/ or a YAML file")
    ap.add_argument("--out", type=Path, default=None, help="run directory (default runs/<config name>)")
    ap.add_argument("--resume", action="store_true", help="continue from <out>/last.pt")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides, e.g. train.epochs=5")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    cfg = AdaFitConfig.from_yaml(args.config).override(args.set)
    out = args.out or PROJECT_ROOT / "runs" / cfg.name
    bar = None

    def on_batch(i, n, loss):
        nonlocal bar
        if args.quiet:
            return
        if bar is None:
            bar = tqdm(total=n, unit="batch", leave=False, mininterval=5)
        bar.update(1)
        bar.set_postfix(loss=f"{loss:.3f}", refresh=False)
        if i == n:
            bar.close()
            bar = None

    def on_epoch(r):
        v = " ".join(f"{k}={x:.2f}" for k, x in r.val_rms_deg.items())
        print(f"epoch {r.epoch}/{cfg.train.epochs} {r.seconds:.0f}s loss={r.loss:.4f} sin={r.normal_loss:.4f} "
              f"val RMS° {v}", flush=True)

    best = train(cfg, out, resume=args.resume, on_batch=on_batch, on_epoch=on_epoch)
    print(f"best checkpoint: {best}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
