"""Coarse-graining (paper section 4.1): particle states onto a voxel grid.

    from granrom.core.cg import coarse_grain, CGFields

:mod:`.fields` (the fields, surface heights and occupancy under a height map), :mod:`.kernels`
(the numba deposit kernels), :mod:`.commands` (``granrom bench cg``).
"""
from granrom.core.cg.fields import (METHODS, CGFields, bulk_threshold, coarse_grain, default_R, inside_fraction,
                                    occupancy, occupancy_from_height, particle_surface_height, surface_height)

__all__ = ["METHODS", "CGFields", "bulk_threshold", "coarse_grain", "default_R", "inside_fraction", "occupancy",
           "occupancy_from_height", "particle_surface_height", "surface_height"]
