"""ONNX Runtime against PyTorch for the shipped network (not the jet fit), on one thread, the same patches.

    pip install onnxruntime onnx && python research/studies/onnx_network.py

Exports ``adafit-lite``'s network (batch norm folded, plain layers) to ONNX, checks its outputs against PyTorch's,
and times 2,048 patches of the clean cow (the speed benchmark's cloud) in batches of 128 (``ADAFIT_BATCH``) with
PyTorch's fused oneDNN kernels (the product's path) and with ONNX Runtime's CPU provider, best of 5.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def best_of(f, reps: int = 5) -> float:
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> int:
    import onnxruntime as ort
    import torch

    from adafit.data.benchmark import Benchmark
    from adafit.geometry.patches import extract_patches
    from adafit.inference import ADAFIT_BATCH
    from adafit.model.checkpoint import load_model
    from adafit.model.fit import height_field_patches
    from adafit.model.registry import resolve_checkpoint

    torch.set_num_threads(1)
    net, _, _ = load_model(resolve_checkpoint("adafit-lite"))
    net.fuse_batchnorm_().eval()

    class Outputs(torch.nn.Module):
        """The network's prediction as a tuple of tensors (what the exporter takes)."""

        def __init__(self, n):
            super().__init__()
            self.n = n

        def forward(self, x):
            p = self.n(x)
            return tuple(t for t in (p.weights, p.offsets, p.rotation) if t is not None)

    model = Outputs(net).eval()
    pts = Benchmark().load("cow", "none").points
    idx = np.linspace(0, len(pts) - 1, 2048).astype(int)
    local, _ = height_field_patches(extract_patches(pts, idx, 512, dtype=torch.float32).points)
    x = local[:ADAFIT_BATCH].contiguous()
    with torch.inference_mode():
        ref = model(x)
    path = Path(tempfile.mkdtemp()) / "net.onnx"
    torch.onnx.export(model, (x,), str(path), input_names=["x"], dynamic_axes={"x": {0: "b"}}, opset_version=17,
                      dynamo=False)
    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    out = sess.run(None, {"x": x.numpy()})
    print("largest difference from PyTorch:", max(float(np.abs(o - r.numpy()).max()) for o, r in zip(out, ref)))
    batches = [local[i:i + ADAFIT_BATCH].contiguous() for i in range(0, len(local), ADAFIT_BATCH)]
    net.use_fused_kernels_()
    with torch.inference_mode():
        t_torch = best_of(lambda: [model(b) for b in batches])
    t_ort = best_of(lambda: [sess.run(None, {"x": b.numpy()}) for b in batches])
    print(f"{len(local)} patches, 1 thread: PyTorch (fused kernels) {t_torch:.3f} s, ONNX Runtime {t_ort:.3f} s "
          f"({t_torch / t_ort:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
