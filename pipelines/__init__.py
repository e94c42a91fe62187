"""The jobs users run: ``python -m pipelines.reconstruct`` and ``python -m pipelines.denoise``."""
