"""Survey-scale reconstruction in tiles over Dask: ``python -m pipelines.tiled --shape survey/ --out out/survey``.

Every point at full detail (no thinning): the block is cut into an xy grid of tiles
(:mod:`adafit.geometry.tiling`), each tile holds its core and a halo wide enough for every neighbourhood the stages
use, and each tile runs the reconstruct chain (:func:`pipelines.reconstruct.run`) as a ``dask.distributed`` task.
One module a step (PDAL's readers/filters/writers as the model):

1. **Read** (:mod:`~pipelines.survey.read`, :mod:`~pipelines.survey.copc`): one LAS/LAZ/COPC file, a folder, a
   glob or a list; the client reads headers only (bounds, counts, scales, offsets, CRS, each checked).
2. **Plan** (:mod:`~pipelines.survey.plan`): spacing from every kept point inside five small xy windows (the same in
   any point order; ``tile.spacing`` overrides), tile size from ``tile.budget`` points per core, halo from the
   spacing.
3. **Store** (:mod:`~pipelines.survey.store`): each range of ``tile.chunk_size`` points of each file read by a task
   and appended, with its halo copies, to per-tile files keyed by (files, sizes, mtimes, grid, settings); COPC files
   need no partition: each tile reads its region by bounds. Every tile's input is sorted by position.
4. **Tiles** (:mod:`~pipelines.survey.tasks`, :mod:`~pipelines.survey.cluster`): the reconstruct chain on core +
   halo, thinning off, normals ``tile.normals``, Poisson depth from the tile, orientation ``up``, one Poisson thread,
   density trims off; the mesh clipped to the core; each result kept in the store (a rerun after a crash recomputes
   only the missing tiles).
5. **Join** (:mod:`~pipelines.survey.join`): one task per pair of neighbouring columns zips their cuts from the
   tiles' cut faces; one task per tile builds its final mesh (core plus its strips).
6. **Output** (:mod:`~pipelines.survey.output`, :mod:`~pipelines.survey.tileset`): each tile's PLY and 3D Tiles
   leaf written by its task, the tileset's parents by tasks of their own; a single ``mesh.ply`` only up to
   :data:`~pipelines.survey.output.SINGLE_MESH_FACES` faces or when asked (``tile.single_mesh``).
7. **Report** (:mod:`~pipelines.survey.report`): figures, seams, the client/worker split; ``report.html``.

The job is :func:`pipelines.survey.job.run_tiled`, the denoising in tiles
:func:`pipelines.survey.denoise.run_tiled_denoise`, the command line :mod:`pipelines.survey.cli`. Local cluster by
default (``--workers N``, one thread each); ``--scheduler tcp://host:port`` uses a running one.
"""
