# A preset of settings for pipelines.reconstruct and pipelines.denoise (--config configs/pipelines.yaml).
# Every default lives in pipelines/config.py, each documented there; a preset holds only what differs.
# Example:
#   poisson:
#     depth: 10
