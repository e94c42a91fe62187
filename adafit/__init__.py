"""AdaFit: robust point-cloud normals by adaptive weighted 3-jet fitting.

The public entry point is :func:`estimate_normals` (strict: finite points without duplicates;
:func:`clean_cloud` makes a raw scan so); methods ``pca``, ``jet``, ``open3d``,
``cgal-jet``, ``cgal-pca``, ``cgal-vcm`` and the trained AdaFit models share it.

The exports are loaded on first use (module ``__getattr__``): ``import adafit`` (and every command line's
``--help`` or early error) does not import torch, scipy or Open3D.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from adafit.geometry.cleaning import CleanedCloud, clean_cloud
    from adafit.normals import available_methods, estimate_normals

#: export -> the module it comes from
_EXPORTS = {
    "CleanedCloud": "adafit.geometry.cleaning",
    "clean_cloud": "adafit.geometry.cleaning",
    "available_methods": "adafit.normals",
    "estimate_normals": "adafit.normals",
}

__all__ = ["CleanedCloud", "available_methods", "clean_cloud", "estimate_normals"]
__version__ = "0.1.0"


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value  # later lookups skip this function
        return value
    raise AttributeError(f"module 'adafit' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
