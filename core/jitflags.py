"""The one place where numba JIT options are set (as in PySDM's backend flags).

Every kernel in granrom is decorated with ``@numba.njit(**JIT)`` or, for loops that use
``numba.prange``, ``@numba.njit(**JIT_PARALLEL)``. Kernels are compiled ``nogil`` so the
service loop thread never holds the GIL while numerical work runs, and ``cache=True`` so
compiled code is kept on disk between processes (CI and tests start fast).

Setting ``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (``prange`` becomes
``range``); the test-suite is written so that it can run that way (slowly).

Environment knobs:

- ``GRANROM_FASTMATH=1`` enables fastmath everywhere (off by default).

The hot contact kernels (:data:`JIT_HOT`, :data:`JIT_PARALLEL_HOT`) allow one fastmath flag,
``contract``: LLVM may fuse ``a * b + c`` into one FMA instruction (rounded once instead of
twice). It changes results at round-off level only, keeps IEEE semantics for NaN/inf (the
engine's non-finite-state check relies on them), no reassociation and no approximate functions;
measured 7-8 % faster pair kernel. Runs stay reproducible on a given machine; across CPUs with
and without FMA they agree to round-off.
"""
from __future__ import annotations

import os

# GNU OpenMP (numba's "omp" threading layer) busy-waits for up to ~10^5 spins after every parallel
# region by default; on a machine shared with other processes that turns each of the few short
# regions per DEM step into a wait for a descheduled spinner (measured 0.43 -> 5.1 M particle-
# steps/s on 2 threads, 5000 spheres, load ~4). Sleeping waiters cost a few microseconds per region
# instead. libgomp reads it when it initialises, i.e. at the first parallel kernel; every kernel
# module imports this file first, so the default holds for all of granrom. Set it yourself to
# override.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_FASTMATH = os.environ.get("GRANROM_FASTMATH", "0") == "1"

JIT: dict = dict(nogil=True, cache=True, fastmath=_FASTMATH, error_model="numpy")
"""Options for serial kernels."""

JIT_PARALLEL: dict = dict(JIT, parallel=True)
"""Options for kernels that contain a ``numba.prange`` loop."""

JIT_HOT: dict = dict(JIT, fastmath=True if _FASTMATH else {"contract"})
"""Options for the hot contact-law kernels: FMA contraction allowed (see the module docstring)."""

JIT_PARALLEL_HOT: dict = dict(JIT_HOT, parallel=True)
""":data:`JIT_HOT` for kernels with a ``numba.prange`` loop."""


def set_num_threads(n: int | None) -> int:
    """Set numba's thread count for parallel kernels (None = all cores); returns it."""
    import numba

    if n is None:
        n = numba.config.NUMBA_NUM_THREADS
    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n
