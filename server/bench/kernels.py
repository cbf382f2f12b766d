"""The fixed numeric work of the stall probe (:mod:`granrom.server.bench.stalls`)."""
from __future__ import annotations

import numba

from granrom.core.jitflags import JIT


@numba.njit(**JIT)
def spin(n: int) -> float:
    """``n`` iterations of a dependent floating-point recurrence (no memory traffic, nothing
    the compiler can fold away); returns its value so the work is kept."""
    s = 0.0
    x = 1.0001
    for _ in range(n):
        s = s * 0.999999 + x
        x = x * 0.9999999 + 1e-7
    return s
