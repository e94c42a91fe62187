"""Training AdaFit: patch sampling from the benchmark, the loss, the resumable loop."""
