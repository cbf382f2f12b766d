"""Sleeping of particles at rest far from activity (a kernel on the pair/wall lists)."""
from __future__ import annotations

import math

import numba
import numpy as np

from granrom.core.jitflags import JIT
from granrom.core.dem.kernels.contacts import NONDYN

SLEEPING = np.uint8(2)
OTHER = np.uint8(1 | 4 | 8)


@numba.njit(**JIT)
def update_sleep(n, x, v, w, f, mass, radius, flags, quiet, start, nbr, wstart, widx, wall_body, body_speed,
                 gx, gy, gz, elapsed, v_sleep, a_sleep, t_sleep, v_wake, wake_gap):
    """Advance the quiet timers (s) by ``elapsed``, put still rows to sleep, wake touched ones.

    A dynamic row is quiet when |v| and |w| r are below ``v_sleep`` (m/s), |f/m + g| below
    ``a_sleep`` (m/s^2) and no touching dynamic neighbour is faster than ``v_wake``; after
    ``t_sleep`` s of quiet it sleeps (v = w = 0). A sleeping row wakes when a touching dynamic
    neighbour moves faster than ``v_wake`` or a moving body's wall is within ``wake_gap`` (m).
    Returns the number of sleeping rows.
    """
    active = np.zeros(n, dtype=np.bool_)  # "near something fast"
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            d0 = x[i, 0] - x[j, 0]
            d1 = x[i, 1] - x[j, 1]
            d2 = x[i, 2] - x[j, 2]
            rs = radius[i] + radius[j] + wake_gap
            if d0 * d0 + d1 * d1 + d2 * d2 >= rs * rs:
                continue
            if (flags[j] & NONDYN) == 0 or (flags[j] & OTHER) != 0:
                if v[j, 0] ** 2 + v[j, 1] ** 2 + v[j, 2] ** 2 > v_wake * v_wake:
                    active[i] = True
            if (flags[i] & NONDYN) == 0 or (flags[i] & OTHER) != 0:
                if v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2 > v_wake * v_wake:
                    active[j] = True
        for k in range(wstart[i], wstart[i + 1]):
            b = wall_body[widx[k]]
            if b >= 0 and body_speed[b] > 0.0:
                active[i] = True
    count = 0
    for i in range(n):
        fl = flags[i]
        if (fl & SLEEPING) != 0:
            if active[i]:
                flags[i] = fl & ~SLEEPING
                quiet[i] = 0.0
            else:
                count += 1
            continue
        if (fl & NONDYN) != 0:
            continue
        im = 1.0 / mass[i]
        a0 = f[i, 0] * im + gx
        a1 = f[i, 1] * im + gy
        a2 = f[i, 2] * im + gz
        sp = math.sqrt(v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2)
        spin = radius[i] * math.sqrt(w[i, 0] ** 2 + w[i, 1] ** 2 + w[i, 2] ** 2)
        acc = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if sp < v_sleep and spin < v_sleep and acc < a_sleep and not active[i]:
            quiet[i] += elapsed
            if quiet[i] >= t_sleep:
                flags[i] = fl | SLEEPING
                for d in range(3):
                    v[i, d] = 0.0
                    w[i, d] = 0.0
                count += 1
        else:
            quiet[i] = 0.0
    return count
