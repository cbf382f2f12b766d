"""Numba kernels of the resolved DEM engine: pure functions on arrays (no classes, no I/O)."""
