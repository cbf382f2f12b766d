"""Numba kernel of the reduced DEM's packing correction: reduced particles kept apart.

Reduced particles follow the predicted field without contacts, and the field need not conserve
volume: where it converges they pack ever closer, deeper than any granular packing, and the
surface sinks (issue 15). :func:`relax_overlaps` moves them apart again, as a position-based
(Gauss-Seidel) projection onto non-overlapping positions: no forces, no velocities, no energy.

Conventions as in :mod:`granrom.core.rom.kernels.interp` (rows ``0..n-1`` live, uint8 masks,
walls as the :class:`~granrom.core.dem.state.Walls` arrays).
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT
from granrom.core.rom.kernels.interp import project_walls_point


@numba.njit(**JIT)
def relax_overlaps(x: np.ndarray, radius: np.ndarray, movable: np.ndarray, partner: np.ndarray, n: int, allow: float, iters: int,
                   max_move: float, x0: np.ndarray, wp: np.ndarray, wvel: np.ndarray, wn: np.ndarray,
                   wu: np.ndarray, wv: np.ndarray, hu: np.ndarray, hv: np.ndarray, one_sided: np.ndarray):
    """Move the ``movable`` rows out of their overlaps with the ``partner`` rows, in place.

    A pair ``i, j`` at centre distance ``d`` overlaps by ``delta = r_i + r_j - d``; its excess
    over ``allow * (r_i + r_j)`` is removed along the line of centres: half by ``j`` when both
    are movable (as far as its cap and the walls let it, so a row on the floor does not give way)
    and the rest by ``i``, all by the movable one otherwise (rows with ``movable == 0``, e.g. the
    outlet's pistons or resolved rows, do not move); two rows at the same centre part along +z. Gauss-Seidel in row order for at most
    ``iters`` sweeps (stops early when nothing moves); each row's total move in this call is
    capped at ``max_move`` times its radius and projected out of the walls (time shift 0).

    Args:
        x: (cap, 3) positions, m (movable rows modified). radius: (cap,) m.
        movable: (cap,) uint8, 1 for the rows that may move.
        partner: (cap,) uint8, 1 for the rows whose overlaps count (movable rows should be
            partners too).
        n: live rows. allow: overlap kept, a fraction of ``r_i + r_j`` (>= 0).
        iters: sweeps (>= 1). max_move: cap of a row's move, in its radii (> 0).
        x0: (cap, 3) scratch (start positions).
        wp, wvel, wn, wu, wv, hu, hv, one_sided: the walls (points m, velocities m/s, normals,
            in-plane axes, half sizes m, one-sidedness).
    Returns ``(moved, worst)``: how many rows moved, and the largest remaining
    ``delta / (r_i + r_j)`` over the pairs with a movable row at the end.
    """
    if n < 2:
        return 0, 0.0
    rmax = 0.0
    lo0 = np.inf
    lo1 = np.inf
    lo2 = np.inf
    hi0 = -np.inf
    hi1 = -np.inf
    hi2 = -np.inf
    nm = 0
    for a in range(n):
        rmax = max(rmax, radius[a])
        lo0 = min(lo0, x[a, 0])
        lo1 = min(lo1, x[a, 1])
        lo2 = min(lo2, x[a, 2])
        hi0 = max(hi0, x[a, 0])
        hi1 = max(hi1, x[a, 1])
        hi2 = max(hi2, x[a, 2])
        if movable[a] != 0:
            nm += 1
    if nm == 0:
        return 0, 0.0
    # cells of 2 r_max + the moves of both rows of a pair: every pair that can touch is in the
    # 27 cells around a row's cell of the start positions
    cell = 2.0 * rmax * (1.0 + max_move)
    while True:
        d0 = int((hi0 - lo0) / cell) + 1
        d1 = int((hi1 - lo1) / cell) + 1
        d2 = int((hi2 - lo2) / cell) + 1
        if d0 * d1 * d2 <= 8 * n + 64:
            break
        cell *= 1.26
    nc = d0 * d1 * d2
    cstart = np.zeros(nc + 1, dtype=np.int64)
    cof = np.empty(n, dtype=np.int64)
    for a in range(n):
        c = (min(int((x[a, 0] - lo0) / cell), d0 - 1)
             + d0 * (min(int((x[a, 1] - lo1) / cell), d1 - 1) + d1 * min(int((x[a, 2] - lo2) / cell), d2 - 1)))
        cof[a] = c
        cstart[c + 1] += 1
    for c in range(nc):
        cstart[c + 1] += cstart[c]
    fill = cstart[:-1].copy()
    rows = np.empty(n, dtype=np.int64)
    for a in range(n):
        rows[fill[cof[a]]] = a
        fill[cof[a]] += 1
    for a in range(n):
        x0[a, 0] = x[a, 0]
        x0[a, 1] = x[a, 1]
        x0[a, 2] = x[a, 2]
    moved = np.zeros(n, dtype=np.uint8)
    worst = 0.0
    it = 0
    last = False  # the last pass only measures
    while True:
        changed = False
        for i in range(n):
            if movable[i] == 0:
                continue
            ci = cof[i]
            cx = ci % d0
            cy = (ci // d0) % d1
            cz = ci // (d0 * d1)
            ri = radius[i]
            for dz in range(-1, 2):
                z = cz + dz
                if z < 0 or z >= d2:
                    continue
                for dy in range(-1, 2):
                    y = cy + dy
                    if y < 0 or y >= d1:
                        continue
                    for dx in range(-1, 2):
                        xx = cx + dx
                        if xx < 0 or xx >= d0:
                            continue
                        c = xx + d0 * (y + d1 * z)
                        for q in range(cstart[c], cstart[c + 1]):
                            j = rows[q]
                            if j == i or partner[j] == 0 or (movable[j] != 0 and j < i and last):
                                continue
                            e0 = x[i, 0] - x[j, 0]
                            e1 = x[i, 1] - x[j, 1]
                            e2 = x[i, 2] - x[j, 2]
                            rs = ri + radius[j]
                            d2_ = e0 * e0 + e1 * e1 + e2 * e2
                            if d2_ >= rs * rs:
                                continue
                            d = np.sqrt(d2_)
                            if last:
                                worst = max(worst, (rs - d) / rs)
                                continue
                            excess = rs - d - allow * rs
                            if excess <= 0.0:
                                continue
                            if d <= 1e-9 * rs:
                                # the same centre: i goes up (as a heap would)
                                e0 = 0.0
                                e1 = 0.0
                                e2 = 1.0
                                d = 1.0
                            # unit normal from j to i
                            n0 = e0 / d
                            n1 = e1 / d
                            n2 = e2 / d
                            rest = excess
                            if movable[j] != 0:
                                # j takes half, as far as its cap and the walls let it; i the rest
                                rj = radius[j]
                                h = 0.5 * excess
                                u0 = x[j, 0] - h * n0 - x0[j, 0]
                                u1 = x[j, 1] - h * n1 - x0[j, 1]
                                u2 = x[j, 2] - h * n2 - x0[j, 2]
                                um = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
                                cj = max_move * rj
                                if um > cj:
                                    u0 *= cj / um
                                    u1 *= cj / um
                                    u2 *= cj / um
                                p0, p1, p2 = project_walls_point(x[j, 0], x[j, 1], x[j, 2], x0[j, 0] + u0,
                                                                 x0[j, 1] + u1, x0[j, 2] + u2, rj, wp, wvel, 0.0,
                                                                 wn, wu, wv, hu, hv, one_sided)
                                got = (x[j, 0] - p0) * n0 + (x[j, 1] - p1) * n1 + (x[j, 2] - p2) * n2
                                if p0 != x[j, 0] or p1 != x[j, 1] or p2 != x[j, 2]:
                                    x[j, 0] = p0
                                    x[j, 1] = p1
                                    x[j, 2] = p2
                                    moved[j] = 1
                                    changed = True
                                rest = excess - max(0.0, min(got, excess))
                            if rest <= 0.0:
                                continue
                            t0 = x[i, 0] + rest * n0 - x0[i, 0]
                            t1 = x[i, 1] + rest * n1 - x0[i, 1]
                            t2 = x[i, 2] + rest * n2 - x0[i, 2]
                            tm = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
                            cap = max_move * ri
                            if tm > cap:
                                t0 *= cap / tm
                                t1 *= cap / tm
                                t2 *= cap / tm
                            p0, p1, p2 = project_walls_point(x[i, 0], x[i, 1], x[i, 2], x0[i, 0] + t0,
                                                             x0[i, 1] + t1, x0[i, 2] + t2, ri, wp, wvel, 0.0,
                                                             wn, wu, wv, hu, hv, one_sided)
                            if p0 != x[i, 0] or p1 != x[i, 1] or p2 != x[i, 2]:
                                x[i, 0] = p0
                                x[i, 1] = p1
                                x[i, 2] = p2
                                moved[i] = 1
                                changed = True
        if last:
            break
        it += 1
        last = it >= iters or not changed
    cnt = 0
    for a in range(n):
        cnt += moved[a]
    return cnt, worst
