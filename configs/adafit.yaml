# AdaFit at the paper's sizes (700 -> 350 -> 175, STN and feature transform on). For a GPU.
name: adafit
model:
  scales: [700, 350, 175]
  point_dims: [64, 64, 128, 256, 512]
  csa_dim: 128
  head_dims: [256, 128, 64]
  jet_order: 3
  use_offsets: true
  use_csa: true
  use_point_stn: true
  use_feature_stn: true
train:
  epochs: 600
  patches_per_cloud: 1000
  batch_size: 256
  lr: 5.0e-4
  variants: [none, low, med, high]
