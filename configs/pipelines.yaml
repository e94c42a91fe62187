# Defaults of pipelines.reconstruct and pipelines.denoise (pipelines/config.py documents each field).
clean:
  enabled: true
  merge_tolerance: 0.001  # near duplicates: closer than this many spacings
  outlier_ratio: 3.0      # mean 16-NN distance over the neighbours' median (docs/studies/cleaning.md)
  outlier_global_ratio: 8.0  # ... or over the cloud's median
  outlier_k: 16
  max_points: 500000      # voxel-thin above (results/large_scans.md)
normals:
  method: adafit-lite-v1  # the model the pipeline reports were made with; adafit-lite is worse at noise here (docs/studies/reconstruction_lite_2026-12-16.md)
  k: 128                  # classical methods
  adafit_k: 512           # AdaFit: nearest points the patch spans; auto (wider if very noisy) raised the train med-noise RMSE by 3% (docs/studies/pipeline_adafit_k_auto_2026-12-17.md)
  smooth: never           # never / auto / always; auto raised the train med-noise RMSE by 3% (docs/studies/pipeline_smooth_auto_2026-12-17.md)
denoise:
  mode: auto              # always / never / auto (denoise when thickness / diagonal > auto_threshold)
  auto_threshold: 0.00225
  rounds: 1               # one round of K = 20 beat two of K = 15 with AdaFit normals (docs/studies/pipeline_tuning_rounds_adafit.md)
  k: 20                   # Lu et al. use 15; 30 (two rounds, PCA normals) collapses thin test parts (README)
  iterations: 15
orient:
  method: exterior
  use_viewpoint: true             # toward the sensor when its position is known
  k: 10
  voxel_factors: [1.2, 1.5, 3.0]  # exterior-test voxel sizes in point spacings (results/orientation.md)
  voxel_weights: [1.0, 1.0, 0.5]  # weight of each size's vote
  probe_steps: [1.5, 2.5]         # exterior-test probe distances in voxels (docs/studies/probe_reliability.md)
  min_vote_consistency: 0.85      # below: an open surface, oriented by MST
  min_grid_agreement: 0.65        # finer grids agreeing less with the coarsest are not used (leaked fill)
poisson:
  depth: 9
  scale: 1.1
  point_weight: 4.0
  trim_quantile: 0.0         # clouds the noise test calls clean
  noisy_trim_quantile: 0.02  # clouds it calls noisy
  support_trim: 3.0          # drop mesh farther than this many spacings from the data (results/real_scans.md)
eval:
  samples: 200000
  coverage_tol: 0.005
