"""A cell list of particle rows for the reduced DEM's pair corrections (numba).

Used by the overlap release at B -> A turns (:func:`granrom.core.rom.kernels.split.release_overlaps`)
and the packing corrections (:func:`granrom.core.rom.kernels.packing.relax_overlaps`,
:func:`~granrom.core.rom.kernels.packing.settle_gaps`): one binning of the rows at the start of a
correction, searched in the cells around a row's cell.
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.dem.kernels.neighbours import bin_particles
from granrom.core.jitflags import JIT


@numba.njit(**JIT)
def cell_list(x: np.ndarray, n: int, cell: float, sel: np.ndarray):
    """Bin the rows ``a < n`` of ``x`` (cap, 3), m, with ``sel[a] != 0`` ((>= n,) uint8) into
    cubic cells over their bounding box.

    The side starts at ``cell`` (m) and grows by 1.26 until there are at most ``8 m + 64`` cells
    (``m`` rows selected). Returns ``(lo, cell, d0, d1, d2, cof, cstart, rows)``: the box's lower
    corner (3,) m and the side used (m), the cell counts per axis, ``cof`` (n,) each selected
    row's flat cell ``c = i + d0 (j + d1 k)`` (-1 for the others), and the rows of cell ``c`` as
    ``rows[cstart[c]:cstart[c + 1]]`` (``cstart`` (d0 d1 d2 + 1,), ``rows`` (m,), int64; within a
    cell in row order). The binning is :func:`~granrom.core.dem.kernels.neighbours.bin_particles`.
    """
    lo0 = np.inf
    lo1 = np.inf
    lo2 = np.inf
    hi0 = -np.inf
    hi1 = -np.inf
    hi2 = -np.inf
    m = 0
    for a in range(n):
        if sel[a] == 0:
            continue
        m += 1
        lo0 = min(lo0, x[a, 0])
        lo1 = min(lo1, x[a, 1])
        lo2 = min(lo2, x[a, 2])
        hi0 = max(hi0, x[a, 0])
        hi1 = max(hi1, x[a, 1])
        hi2 = max(hi2, x[a, 2])
    while True:
        d0 = int((hi0 - lo0) / cell) + 1
        d1 = int((hi1 - lo1) / cell) + 1
        d2 = int((hi2 - lo2) / cell) + 1
        if d0 * d1 * d2 <= 8 * m + 64:
            break
        cell *= 1.26
    # the selected rows, compacted in row order, binned by the engine's counting sort
    idx = np.empty(m, dtype=np.int64)
    k = 0
    for a in range(n):
        if sel[a] != 0:
            idx[k] = a
            k += 1
    lo = np.empty(3)
    lo[0] = lo0
    lo[1] = lo1
    lo[2] = lo2
    dims = np.empty(3, dtype=np.int64)
    dims[0] = d0
    dims[1] = d1
    dims[2] = d2
    cell_of, cstart, local = bin_particles(x[idx], m, lo, dims, cell, np.arange(3))
    cof = np.full(n, -1, dtype=np.int64)
    cof[idx] = cell_of
    rows = idx[local]
    return lo, cell, d0, d1, d2, cof, cstart, rows


@numba.njit(**JIT)
def largest_radius_and_count(radius: np.ndarray, sel: np.ndarray, n: int):
    """``(r_max, m)``: the largest radius of the rows ``a < n`` (m) and how many of them have
    ``sel[a] != 0`` (the rows a pair correction moves)."""
    rmax = 0.0
    m = 0
    for a in range(n):
        rmax = max(rmax, radius[a])
        if sel[a] != 0:
            m += 1
    return rmax, m
