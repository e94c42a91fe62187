"""Data: the data root, file formats, the shape record, the mesh benchmark and the PCPNet download."""

from adafit.data.shape import Shape

__all__ = ["Shape"]
