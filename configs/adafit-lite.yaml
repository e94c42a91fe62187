# AdaFit sized for a 2-core CPU: the paper's input scale kept large (CSA), narrow layers.
# `python -m adafit.train --config adafit-lite --out runs/adafit-lite-density300` trained the shipped model
# (docs/experiments.md, 2026-12-16, "density variants").
name: adafit-lite
model:
  scales: [512, 256, 128]
  point_dims: [32, 64]    # one layer fewer over the 512-point input than [32, 64, 64]: same val mean (docs/experiments.md)
  csa_dim: 64
  head_dims: [64, 32]
  jet_order: 3
  use_offsets: true
  use_csa: true
  use_fine_branch: true  # a second per-point MLP on the fitted points at their own radius (results/adafit.md)
  use_point_stn: false
  use_feature_stn: false
loss:
  normal: sine_squared   # DeepFit's sine squared: the benchmark's RMS weighs large errors (results/adafit.md)
  consistency: 0.25
  weight_reg: 0.0       # at 0.05 the fit weights stay uniform (docs/studies/weight_usage.md)
  offset_reg: 0.1
train:
  epochs: 60
  patches_per_cloud: 300
  batch_size: 128
  lr: 5.0e-4
  lr_min: 2.0e-5
  seed: 0
  variants: [none, low, med, high, stripes, gradient]  # the density variants too: val 8.34 against 8.44 without (docs/experiments.md)
  splits: [train, extra_train]
  val_splits: [val]
  val_per_cloud: 200
  threads: 2
