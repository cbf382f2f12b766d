"""The one place where numba JIT options are set (as in PySDM's backend flags).

Every kernel in granrom is decorated with ``@numba.njit(**JIT)`` or, for loops that use
``numba.prange``, ``@numba.njit(**JIT_PARALLEL)``. Kernels are compiled ``nogil`` so the
service loop thread never holds the GIL while numerical work runs, and ``cache=True`` so
compiled code is kept on disk between processes (CI and tests start fast).

Setting ``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (``prange`` becomes
``range``); the test-suite is written so that it can run that way (slowly).

Environment knobs:

- ``GRANROM_FASTMATH=1`` enables fastmath (off by default: results are bitwise reproducible).
"""
from __future__ import annotations

import os

_FASTMATH = os.environ.get("GRANROM_FASTMATH", "0") == "1"

JIT: dict = dict(nogil=True, cache=True, fastmath=_FASTMATH, error_model="numpy")
"""Options for serial kernels."""

JIT_PARALLEL: dict = dict(JIT, parallel=True)
"""Options for kernels that contain a ``numba.prange`` loop."""


def set_num_threads(n: int | None) -> int:
    """Set numba's thread count for parallel kernels (None = all cores); returns it."""
    import numba

    if n is None:
        n = numba.config.NUMBA_NUM_THREADS
    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n
