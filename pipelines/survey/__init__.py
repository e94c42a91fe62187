"""The survey engine's parts, one module a step (PDAL's readers/filters/writers as the model).

- :mod:`pipelines.survey.read`: survey inputs as delivered (a file, a folder, a glob or a list of LAS/LAZ/COPC
  files), their headers checked, cut into point ranges that workers read themselves.
"""
