# AdaFit sized for a 2-core CPU: the paper's input scale kept large (CSA), narrow layers.
name: adafit-lite
model:
  scales: [512, 256, 128]
  point_dims: [32, 64, 64]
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
  weight_reg: 0.05
  offset_reg: 0.1
train:
  epochs: 80
  patches_per_cloud: 500
  batch_size: 128
  lr: 5.0e-4
  lr_min: 2.0e-5
  seed: 0
  variants: [none, low, med, high]
  val_per_cloud: 40
  threads: 2
