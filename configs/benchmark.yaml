# The PCPNet-protocol mesh benchmark (adafit/data/benchmark.py documents each field).
n_points: 100000
n_test: 5000
seed: 20211011
noise:            # full width of the uniform per-coordinate noise range / longest bbox side
  low: 0.01
  med: 0.05
  high: 0.1
density_min_keep: 0.1
stripes: 8
subdivide_min_faces: 30000
subdivide:        # coarse organic/smooth meshes: Loop-subdivided until >= subdivide_min_faces
  - cow
  - fertility
  - horse
  - three_holes
  - screwdriver
  - cheburashka
  - elephant
  - homer
  - max_planck
  - camelhead
  # extra_train and val: the coarse organic / smooth ones (CAD parts, the many-part truck and fuze,
  # the unjoined-face quadknot and the already fine beast are sampled as they are)
  - camel_b
  - capsule
  - spot
  - teapot
  - suzanne
  - arm
  - ballA
  - inspired_mesh
  - lilium
