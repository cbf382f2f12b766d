"""Sensor height maps -> surface heights over the grid's columns -> occupancy.

A height map (``in/height_map``) is a 2D array ``h[i, j]`` (m, world z) over cells of size
``spacing[:2]`` whose lower corner is ``origin[:2]`` (world x, y); cell (i, j) covers
``[x0 + i dx, x0 + (i+1) dx) x [y0 + j dy, y0 + (j+1) dy)``.
"""
from __future__ import annotations

import numpy as np

from granrom.core.grid import GridSpec


def columns_from_map(h: np.ndarray, origin, spacing, grid: GridSpec,
                     grid_origin: np.ndarray | None = None) -> np.ndarray:
    """Sample a height map at the grid's column centres (nearest cell).

    Args:
        h: (mx, my) heights, m.
        origin: map lower corner (x0, y0, ...), m.
        spacing: map cell size (dx, dy, ...), m; must be > 0.
        grid: the voxel grid; ``grid_origin`` (3,) its world lower corner (default grid.origin).

    Returns:
        (nx, ny) float32 surface heights, m.

    Raises:
        ValueError: if the map is not 2D, its spacing is not positive, or it does not cover
            every column centre of the grid.
    """
    h = np.asarray(h)
    if h.ndim != 2 or h.size == 0:
        raise ValueError(f"height map must be a non-empty 2D array, got shape {h.shape}")
    dx, dy = float(spacing[0]), float(spacing[1])
    if not (dx > 0 and dy > 0):
        raise ValueError(f"height map spacing must be positive, got ({dx}, {dy})")
    go = np.asarray(grid.origin if grid_origin is None else grid_origin, dtype=np.float64)
    vs = grid.voxel_size
    xc = go[0] + (np.arange(grid.shape[0]) + 0.5) * vs[0]
    yc = go[1] + (np.arange(grid.shape[1]) + 0.5) * vs[1]
    with np.errstate(over="ignore", invalid="ignore"):
        fi = np.floor((xc - float(origin[0])) / dx)
        fj = np.floor((yc - float(origin[1])) / dy)
    # cell indices as floats first: an origin of 1e38 or a spacing of 1e-45 gives indices no
    # int64 holds (the cast would wrap); those maps do not cover the grid
    if not (np.isfinite(fi).all() and np.isfinite(fj).all()) or fi.min() < 0 or fi.max() >= h.shape[0] \
            or fj.min() < 0 or fj.max() >= h.shape[1]:
        x_cov = (float(origin[0]), float(origin[0]) + dx * h.shape[0])
        y_cov = (float(origin[1]), float(origin[1]) + dy * h.shape[1])
        raise ValueError(f"height map covers x {x_cov}, y {y_cov} m but the grid's columns span "
                         f"x [{xc[0]:.3g}, {xc[-1]:.3g}], y [{yc[0]:.3g}, {yc[-1]:.3g}] m")
    i, j = fi.astype(np.int64), fj.astype(np.int64)
    return np.ascontiguousarray(h[np.ix_(i, j)], dtype=np.float32)


def occupancy_under(surface: np.ndarray, grid: GridSpec, grid_origin: np.ndarray | None = None) -> np.ndarray:
    """(nv,) bool: voxels whose centre lies below the column's surface height (flat C order).

    ``surface`` is (nx, ny) in m (world z); delegates to granrom.core.cg.occupancy_from_height.
    """
    from granrom.core.cg.fields import occupancy_from_height

    s = np.asarray(surface, dtype=np.float64)
    if s.shape != grid.shape[:2]:
        raise ValueError(f"surface shape {s.shape} != grid columns {grid.shape[:2]}")
    return np.asarray(occupancy_from_height(s, grid, origin=grid_origin), dtype=bool).reshape(-1)
