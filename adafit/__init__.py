"""AdaFit: robust point-cloud normals by adaptive weighted 3-jet fitting.

The public entry point is :func:`estimate_normals` (strict: finite points without duplicates;
:func:`clean_cloud` makes a raw scan so); methods ``pca``, ``jet``, ``open3d``,
``cgal-jet``, ``cgal-pca``, ``cgal-vcm`` and the trained AdaFit models share it.
"""

from adafit.geometry.cleaning import CleanedCloud, clean_cloud
from adafit.normals import available_methods, estimate_normals

__all__ = ["CleanedCloud", "available_methods", "clean_cloud", "estimate_normals"]
__version__ = "0.1.0"
