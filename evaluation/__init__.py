"""Metrics and reports: normal-angle errors in the PCPNet convention, surface distances, tables."""
