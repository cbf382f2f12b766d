"""Numba kernels of the outlet (pure functions on particle arrays, ``nogil``, no allocation).

Orchestration (exit-time records, removal, triggers) is in :mod:`granrom.core.scene.outlet`.
Rows ``0..n-1`` are live; ``flags`` is the (cap,) uint8 particle flag array and the bits are
passed in as ints.
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT


@numba.njit(**JIT)
def capture(x: np.ndarray, v: np.ndarray, w: np.ndarray, flags: np.ndarray, mass: np.ndarray, n: int,
            z_outlet: float, x_centre: float, half_width: float, z_sink: float, velocity: float,
            outlet_bits: int, outlet_bit: int, captured: np.ndarray, gone: np.ndarray):
    """Capture particles entering the outlet and mark those below the sink.

    A live row not yet in the outlet with ``x[i, 2] < z_outlet`` and ``|x[i, 0] - x_centre| <
    half_width`` gets ``flags |= outlet_bits`` and its row is written to ``captured`` (cap,)
    int64; every outlet row gets ``v = (0, 0, -velocity)`` (m/s) and ``w = 0``; ``gone[i]``
    (cap,) bool is set for the outlet rows below ``z_sink`` (m) and cleared for the others.

    Returns ``(n_captured, n_gone, mass_gone)`` (kg).
    """
    nc = 0
    ng = 0
    mg = 0.0
    for i in range(n):
        fl = int(flags[i])
        inq = (fl & outlet_bit) != 0
        if not inq and x[i, 2] < z_outlet and abs(x[i, 0] - x_centre) < half_width:
            flags[i] = np.uint8(fl | outlet_bits)
            captured[nc] = i
            nc += 1
            inq = True
        g = False
        if inq:
            v[i, 0] = 0.0
            v[i, 1] = 0.0
            v[i, 2] = -velocity
            w[i, 0] = 0.0
            w[i, 1] = 0.0
            w[i, 2] = 0.0
            if x[i, 2] < z_sink:
                g = True
                ng += 1
                mg += mass[i]
        gone[i] = g
    return nc, ng, mg


@numba.njit(**JIT)
def advance_flagged(x: np.ndarray, v: np.ndarray, flags: np.ndarray, n: int, bit: int, dt: float) -> None:
    """``x[i] += v[i] * dt`` for the live rows with ``flags & bit`` (outlet particles moved as
    kinematic pistons when no engine integrates them); dt in s."""
    for i in range(n):
        if int(flags[i]) & bit:
            x[i, 0] += v[i, 0] * dt
            x[i, 1] += v[i, 1] * dt
            x[i, 2] += v[i, 2] * dt
