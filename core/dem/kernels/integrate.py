"""Velocity-Verlet time integration of translation and rotation (spheres: no orientation).

Dynamic rows (``flags & NONDYN == 0``) are kicked by ``f/m + g`` and ``tq/I``; kinematic, reduced
and outlet rows keep their prescribed v, w and drift with v (reduced rows only when
``move_reduced``); sleeping rows stay put. The second half kick is fused into
:func:`granrom.core.dem.kernels.fused.finish_step`.
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT, JIT_PARALLEL
from granrom.core.dem.kernels.contacts import NONDYN

SLEEPING = 2
REDUCED = 4


@numba.njit(inline="always", **JIT)
def half_kick(i, v, w, f, tq, mass, inertia, h, g0, g1, g2):
    """Row i: v += (f / m + g) h, w += tq / I h (a half step h = dt / 2 of velocity Verlet)."""
    im = h / mass[i]
    ii = h / inertia[i]
    v[i, 0] += f[i, 0] * im + g0 * h
    v[i, 1] += f[i, 1] * im + g1 * h
    v[i, 2] += f[i, 2] * im + g2 * h
    w[i, 0] += tq[i, 0] * ii
    w[i, 1] += tq[i, 1] * ii
    w[i, 2] += tq[i, 2] * ii


@numba.njit(inline="always", **JIT)
def pack_row(i, x, v, w, radius, mass, flags, pack):
    """pack[i] = (x (3), radius, v (3), 1/mass or 0, w (3), 1.0 if dynamic else 0.0): everything the
    pair kernel reads of a row, in 1.5 cache lines and one array (m, m, m/s, 1/kg, rad/s). The
    inverse mass is 0 for rows that are not dynamic (so ``1 / (1/m_i + 1/m_j)`` is the effective
    mass of any pair with a dynamic row)."""
    pack[i, 0] = x[i, 0]
    pack[i, 1] = x[i, 1]
    pack[i, 2] = x[i, 2]
    pack[i, 3] = radius
    pack[i, 4] = v[i, 0]
    pack[i, 5] = v[i, 1]
    pack[i, 6] = v[i, 2]
    dyn = (flags[i] & NONDYN) == 0
    pack[i, 7] = 1.0 / mass[i] if dyn else 0.0
    pack[i, 8] = w[i, 0]
    pack[i, 9] = w[i, 1]
    pack[i, 10] = w[i, 2]
    pack[i, 11] = 1.0 if dyn else 0.0


@numba.njit(**JIT_PARALLEL)
def pack_state(n, x, v, w, radius, mass, flags, pack):
    """Fill pack[:n] (cap, 12) from the particle arrays (see :func:`pack_row`)."""
    for i in numba.prange(n):
        pack_row(i, x, v, w, radius[i], mass, flags, pack)


@numba.njit(**JIT_PARALLEL)
def kick_drift(n, x, v, w, f, tq, radius, mass, inertia, flags, dt, g0, g1, g2, x_build, half_skin, move_reduced,
               pack):
    """Half kick then drift; also refreshes ``pack`` (cap, 12), the pair kernel's copy of each row
    (see :func:`pack_row`).

    Returns (max squared step displacement, max squared displacement since the last neighbour
    build, m^2, both NaN when any row became non-finite; the largest ``|d_i|^2 - h_i^2 (1 - 1e-9)``
    over the rows, m^2, with ``d_i`` the displacement since the build and ``h_i`` the row's half
    skin ``half_skin[i]``: > 0 when some row may have moved beyond its own half skin, -inf when
    ``half_skin`` is empty (one skin)). The last one lets the rebuild test skip its per-row pass
    (:func:`granrom.core.dem.kernels.neighbours.lists_outrun`)."""
    h = 0.5 * dt
    m0 = 0.0
    m1 = 0.0
    m2 = -np.inf
    per_row = half_skin.shape[0] > 0
    bad = 0
    for i in numba.prange(n):
        fl = flags[i]
        if (fl & NONDYN) == 0:
            half_kick(i, v, w, f, tq, mass, inertia, h, g0, g1, g2)
        frozen = ((fl & NONDYN) != 0) and ((fl & SLEEPING) != 0 or ((fl & REDUCED) != 0 and not move_reduced))
        d0 = 0.0
        d1 = 0.0
        d2 = 0.0
        if not frozen:
            d0 = v[i, 0] * dt
            d1 = v[i, 1] * dt
            d2 = v[i, 2] * dt
            x[i, 0] += d0
            x[i, 1] += d1
            x[i, 2] += d2
        pack_row(i, x, v, w, radius[i], mass, flags, pack)
        a = x[i, 0] - x_build[i, 0]
        b = x[i, 1] - x_build[i, 1]
        c = x[i, 2] - x_build[i, 2]
        s0 = d0 * d0 + d1 * d1 + d2 * d2
        s1 = a * a + b * b + c * c
        if not (s0 <= 1e300 and s1 <= 1e300):
            bad += 1
        m0 = max(m0, s0)
        m1 = max(m1, s1)
        if per_row:
            hi = half_skin[i]
            m2 = max(m2, s1 - hi * hi * (1.0 - 1e-9))
    if bad > 0:
        return float("nan"), float("nan"), float("nan")
    return m0, m1, m2
