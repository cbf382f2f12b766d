"""In-place stable compaction of particle rows (removal at the outlet, every few steps).

``compact_*(a, keep, n)`` moves the rows ``i < n`` with ``keep[i]`` to the front of ``a`` in
their order and returns how many were kept; one pass, no allocation (numpy fancy indexing on
ten arrays cost ~11 ms per removal at 1e5 particles).
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT


@numba.njit(**JIT)
def compact_1d(a: np.ndarray, keep: np.ndarray, n: int) -> int:
    m = 0
    for i in range(n):
        if keep[i]:
            if m != i:
                a[m] = a[i]
            m += 1
    return m


@numba.njit(**JIT)
def compact_2d(a: np.ndarray, keep: np.ndarray, n: int) -> int:
    m = 0
    cols = a.shape[1]
    for i in range(n):
        if keep[i]:
            if m != i:
                for c in range(cols):
                    a[m, c] = a[i, c]
            m += 1
    return m
