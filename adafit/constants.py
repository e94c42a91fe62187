"""Tolerances and fixed numbers of the project, in one place (as trimesh's ``constants``)."""

#: Relative eigenvalue ratio below which a neighbourhood is degenerate:
#: ``lambda_mid / lambda_max`` under this means collinear or coincident points.
DEGENERATE_EIG_RATIO = 1e-10

#: Reciprocal condition number of the (weighted, column-scaled) jet design matrix
#: below which the least-squares solve is reported as failed.
JET_RCOND = 1e-9

#: Ridge penalty of an untrained AdaFit ridge head (``ModelConfig.adaptive_ridge``), relative to each
#: curved column's own energy: mild enough that the first fits are nearly the plain jet, large enough
#: that its log-space gradient is not vanishing.
RIDGE_INIT = 0.05

#: Bounds of the predicted log ridge penalty: from practically the plain jet to practically the lower-order fit.
RIDGE_LOG_RANGE = (-12.0, 8.0)

#: Cauchy tuning constant of the robust jet re-fit (in robust scales, the median absolute residual):
#: 2.385 is the usual 95%-efficiency choice for Gaussian residuals.
ROBUST_TUNING = 2.385

#: Distance (relative to the bounding-box diagonal) under which two points count as duplicates.
DUPLICATE_REL_TOL = 0.0

#: Number of test points per shape in the PCPNet protocol.
PCPNET_TEST_POINTS = 5000

#: Number of points sampled per benchmark shape.
PCPNET_POINTS = 100_000

#: Noise levels of the PCPNet files: full width of the uniform per-coordinate noise range
#: as a fraction of the longest bounding-box side (file suffixes 1.00e-02, 5.00e-02, 1.00e-01).
NOISE_LEVELS = {"none": 0.0, "low": 0.01, "med": 0.05, "high": 0.1}

#: The six columns of the paper's Table 1, in order.
TABLE_COLUMNS = ("none", "low", "med", "high", "stripes", "gradient")
LABELS = ("sample", "nearest_clean")
"""GT normals a benchmark cloud can be loaded with: each point's own sample's, or, on the noisy variants,
the normal of the clean sample nearest to the noisy point (CMG-Net's Chamfer normal)."""

TRAIN_SUPPORTS = ("patch", "auto")
"""What training patches can span: ``patch``, the patch's own nearest points; ``auto``, the support AdaFit's
``k="auto"`` gives each cloud at inference."""

#: Paper's names of the six columns.
TABLE_COLUMN_TITLES = {
    "none": "No noise",
    "low": "Low noise (σ=0.125%)",
    "med": "Med noise (σ=0.6%)",
    "high": "High noise (σ=1.2%)",
    "stripes": "Stripes",
    "gradient": "Gradient",
}

#: ``smooth="auto"`` in :func:`adafit.normals.estimate_normals`: the normals are filtered
#: (:func:`adafit.geometry.normal_filter.filter_normals`, SMOOTH_K neighbours, angular scale SMOOTH_SIGMA radians)
#: where the cloud's noise figure at SMOOTH_NOISE_K neighbours (``estimate_noise(points, k=256).relative``) exceeds
#: SMOOTH_NOISE_GATE and its 16-neighbour figure exceeds SMOOTH_MIN_FINE_FIGURE (a thin clean plate is thick at 256
#: neighbours, which span both its faces, and flat at 16). All read off the train split
#: (``research/reports/smooth_gate.md``).
SMOOTH_K = 256
SMOOTH_SIGMA = 1.2
SMOOTH_NOISE_K = 256
SMOOTH_NOISE_GATE = 0.22
SMOOTH_MIN_FINE_FIGURE = 0.1

#: The AdaFit models' gate (:mod:`adafit.gate`; their default, ``adafit.normals.DEFAULT_GATE``, and ``tile.gate``):
#: on a clean cloud a point goes to the network where its PCA neighbourhood is thicker than the cloud's typical one
#: by more than GATE_Z of a k-point thickness's fluctuations. Read off the train split (``research/reports/gate.md``).
GATE_Z = 3.0

#: The AdaFit models' gate (:mod:`adafit.gate`): on a cloud whose PCA ``k="auto"`` is above this (the first step of
#: its rule: the noise fills 16-neighbourhoods) every point goes to the network. Read off the train split with GATE_Z
#: (``research/reports/gate.md``; with smoothing, test and val: ``research/reports/gate_hybrid.md``).
GATE_CLEAN_K = 16

#: The AdaFit models' gate (:mod:`adafit.gate`): a PCA neighbourhood thinner than this share of its radius keeps
#: PCA's normal whatever the cloud's typical thickness (on a noise-free plane that is zero, and every point would
#: be "thicker"); its normal is then within about half a degree of the neighbourhood's plane. Read off the train
#: split with the gate's z (``research/reports/gate.md``).
GATE_FLAT = 0.01

#: The AdaFit models' gate (:mod:`adafit.gate`): on a cloud with no noise to speak of (its typical thickness at most
#: GATE_PATCH_TYPICAL) the network's patches at the points the gate sends it hold GATE_PATCH_SHARE of the model's input
#: patch, nearest first, the cascade scaled with it (``ModelConfig.cascade``; ``adafit-lite``: 256, 128 and 64 points
#: of 512, 256 and 128). There a thick neighbourhood is a crease or a bend, which the wide patch reaches across; with
#: noise the wide patch's averaging wins. Read off the train split, its clean clouds and the same with mild noise: the
#: half patch is better on all 12 of its gated clouds up to 0.02, on 7 of the 23 between 0.02 and 0.06
#: (``research/reports/gate_patch.md``).
GATE_PATCH_SHARE = 0.5
GATE_PATCH_TYPICAL = 0.02

#: What the AdaFit models' ``precision`` takes (``adafit.normals.estimate_normals``, ``normals.precision``): the
#: network's layers in ``float32`` (the default), in ``bfloat16`` (CPU only; the patches, the jet fit and the
#: normals stay in float32), or ``auto``: bfloat16 where the CPU has bfloat16 dot products
#: (``adafit.inference.native_bfloat16``), else float32. Why float32 stays the default: ``research/reports/bfloat16.md``.
PRECISIONS = ("auto", "float32", "bfloat16")
