"""LightningModules: training logic around the plain models of :mod:`semloc.models`."""
