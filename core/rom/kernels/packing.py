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
from granrom.core.rom.kernels.cells import cell_list, largest_radius_and_count
from granrom.core.rom.kernels.interp import project_walls_point


@numba.njit(**JIT, inline="always")
def _move(x, x0, k, s, n0, n1, n2, cap, r, wp, wvel, wn, wu, wv, hu, hv, one_sided):
    """Move row ``k`` by ``s`` (m) along the unit vector ``n``, its total move since ``x0`` capped
    at ``cap`` (m) and projected out of the walls; returns ``(moved, along)``: whether the row
    moved, and by how much along ``n`` (m)."""
    t0 = x[k, 0] + s * n0 - x0[k, 0]
    t1 = x[k, 1] + s * n1 - x0[k, 1]
    t2 = x[k, 2] + s * n2 - x0[k, 2]
    tm = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if tm > cap:
        t0 *= cap / tm
        t1 *= cap / tm
        t2 *= cap / tm
    p0, p1, p2 = project_walls_point(x[k, 0], x[k, 1], x[k, 2], x0[k, 0] + t0, x0[k, 1] + t1, x0[k, 2] + t2, r,
                                     wp, wvel, 0.0, wn, wu, wv, hu, hv, one_sided)
    if p0 == x[k, 0] and p1 == x[k, 1] and p2 == x[k, 2]:
        return False, 0.0
    along = (p0 - x[k, 0]) * n0 + (p1 - x[k, 1]) * n1 + (p2 - x[k, 2]) * n2
    x[k, 0] = p0
    x[k, 1] = p1
    x[k, 2] = p2
    return True, along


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
    rmax, nm = largest_radius_and_count(radius, movable, n)
    if nm == 0:
        return 0, 0.0
    # cells of 2 r_max + the moves of both rows of a pair: every pair that can touch is in the
    # 27 cells around a row's cell of the start positions
    _lo, _cell, d0, d1, d2, cof, cstart, rows = cell_list(x, n, 2.0 * rmax * (1.0 + max_move),
                                                          np.ones(n, dtype=np.uint8))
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
                                mj, along = _move(x, x0, j, -0.5 * excess, n0, n1, n2, max_move * radius[j],
                                                  radius[j], wp, wvel, wn, wu, wv, hu, hv, one_sided)
                                if mj:
                                    moved[j] = 1
                                    changed = True
                                rest = excess - max(0.0, min(-along, excess))
                            if rest <= 0.0:
                                continue
                            mi, _along = _move(x, x0, i, rest, n0, n1, n2, max_move * ri, ri, wp, wvel, wn, wu, wv,
                                               hu, hv, one_sided)
                            if mi:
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


@numba.njit(**JIT)
def settle_gaps(x: np.ndarray, radius: np.ndarray, movable: np.ndarray, n: int, max_drop: float, z_floor: float,
                wp: np.ndarray, wvel: np.ndarray, wn: np.ndarray, wu: np.ndarray, wv: np.ndarray,
                hu: np.ndarray, hv: np.ndarray, one_sided: np.ndarray):
    """Close the gaps under the ``movable`` rows: each drops straight down (-z) until it touches a
    row below or a wall, by at most ``max_drop`` (m), in place.

    The rows are taken bottom-up (ascending z), so a column of rows with gaps between them
    collapses in one pass, each row onto the one below it after that one has dropped. Every live
    row is a support (movable rows as dropped, the others -- resolved rows, the outlet's pistons
    -- where they are). A row ``i`` above a row ``j`` at horizontal distance ``r_h < r_i + r_j``
    may drop by ``z_i - z_j - sqrt((r_i + r_j)^2 - r_h^2)``: to contact, never into an overlap
    (a pair that overlaps already blocks the drop: a packing at rest, whose rows all touch the
    rows under them, is left as it is). The walls cap the drop where the dropped position would
    have to be moved out of one (the largest such drop, found by bisection to 1e-4 of the row's
    radius; a row resting on a wall is found by one test: the rows move only along z). Drops below
    1e-6 of the row's radius are not made (a row in contact to rounding stays put, so a second call
    on a settled column moves nothing).

    Args:
        x: (cap, 3) positions, m (movable rows modified). radius: (cap,) m.
        movable: (cap,) uint8, 1 for the rows that may drop. n: live rows.
        max_drop: the largest drop of a row in this call, m (> 0).
        z_floor: no row's centre is dropped below this height, m (the reduced model's domain:
            the grid's bottom face; a row below it already stays; ``-inf``: no floor).
        wp, wvel, wn, wu, wv, hu, hv, one_sided: the walls (points m, velocities m/s, normals,
            in-plane axes, half sizes m, one-sidedness).
    Returns ``(moved, total)``: how many rows dropped, and the sum of their drops (m).
    """
    if n < 1 or max_drop <= 0.0:
        return 0, 0.0
    rmax, nm = largest_radius_and_count(radius, movable, n)
    if nm == 0:
        return 0, 0.0
    # Rows lower than 2 r_max under the floor support no row that may drop (those stay above it):
    # not binned, so the rows on their way to the sink do not stretch the cells. Cells of side
    # r_max; each row searches the cells its supports can lie in (below)
    zmin = z_floor - 2.0 * rmax - max_drop
    sel = np.zeros(n, dtype=np.uint8)
    for a in range(n):
        if x[a, 2] >= zmin:
            sel[a] = 1
    lo, cs, d0, d1, d2, _cof, cstart, rows = cell_list(x, n, rmax, sel)
    idx = np.empty(nm, dtype=np.int64)
    zs = np.empty(nm)
    k = 0
    for a in range(n):
        if movable[a] != 0:
            idx[k] = a
            zs[k] = x[a, 2]
            k += 1
    order = np.argsort(zs, kind="mergesort")
    moved = 0
    total = 0.0
    for q0 in range(nm):
        i = idx[order[q0]]
        ri = radius[i]
        drop = min(max_drop, x[i, 2] - z_floor)
        if drop <= 0.0:
            continue
        # a support j lies within r_i + r_max horizontally (rows move only along z) and, as binned,
        # between r_i + r_max + drop under i and i's height: the rows taken before i (lower as
        # binned) may have dropped since (binned higher than they are), the rows after it (as high
        # or higher) have not moved
        reach = ri + rmax
        xi0 = x[i, 0]
        xi1 = x[i, 1]
        xi2 = x[i, 2]
        ax0 = min(max(int((xi0 - reach - lo[0]) / cs), 0), d0 - 1)
        ax1 = min(max(int((xi0 + reach - lo[0]) / cs), 0), d0 - 1)
        ay0 = min(max(int((xi1 - reach - lo[1]) / cs), 0), d1 - 1)
        ay1 = min(max(int((xi1 + reach - lo[1]) / cs), 0), d1 - 1)
        az0 = min(max(int((xi2 - reach - drop - lo[2]) / cs), 0), d2 - 1)
        az1 = min(max(int((xi2 - lo[2]) / cs), 0), d2 - 1)
        for z in range(az0, az1 + 1):
            for y in range(ay0, ay1 + 1):
                # cells ax0..ax1 of this (y, z) line are consecutive: one run of rows
                base = d0 * (y + d1 * z)
                for q in range(cstart[base + ax0], cstart[base + ax1 + 1]):
                    j = rows[q]
                    if j == i:
                        continue
                    ez = xi2 - x[j, 2]
                    if ez <= 0.0:
                        continue
                    e0 = xi0 - x[j, 0]
                    e1 = xi1 - x[j, 1]
                    rs = ri + radius[j]
                    h2 = e0 * e0 + e1 * e1
                    if h2 >= rs * rs:
                        continue
                    free = ez - np.sqrt(rs * rs - h2)
                    if free < drop:
                        drop = free
                        if drop <= 0.0:
                            break
                if drop <= 0.0:
                    break
            if drop <= 0.0:
                break
        tiny = 1e-6 * ri
        if drop <= tiny:
            continue  # in contact (to rounding) with the row under it
        ox = x[i, 0]
        oy = x[i, 1]
        oz = x[i, 2]
        p0, p1, p2 = project_walls_point(ox, oy, oz, ox, oy, oz - drop, ri, wp, wvel, 0.0, wn, wu, wv, hu, hv,
                                         one_sided)
        if p0 != ox or p1 != oy or p2 != oz - drop:
            # a wall in the way. Resting on it (the smallest drop made needs a projection): stays.
            p0, p1, p2 = project_walls_point(ox, oy, oz, ox, oy, oz - tiny, ri, wp, wvel, 0.0, wn, wu, wv, hu, hv,
                                             one_sided)
            if p0 != ox or p1 != oy or p2 != oz - tiny:
                continue
            # else the largest drop that needs no wall projection, by bisection to 1e-4 of the radius
            lo_d = tiny
            hi_d = drop
            while hi_d - lo_d > 1e-4 * ri:
                mid = 0.5 * (lo_d + hi_d)
                p0, p1, p2 = project_walls_point(ox, oy, oz, ox, oy, oz - mid, ri, wp, wvel, 0.0, wn, wu, wv, hu,
                                                 hv, one_sided)
                if p0 == ox and p1 == oy and p2 == oz - mid:
                    lo_d = mid
                else:
                    hi_d = mid
            drop = lo_d
        if drop <= tiny:
            continue  # in contact to rounding: a packing at rest stays put
        x[i, 2] = oz - drop
        moved += 1
        total += drop
    return moved, total
