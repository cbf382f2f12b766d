"""Numba kernels of the adaptive split (paper 3.5) and the reduced-set bookkeeping.

Pure functions on arrays, ``nogil``, writing into preallocated outputs; orchestration is in
:mod:`granrom.core.rom.adaptive` and :mod:`granrom.core.rom.reduced`. Conventions as in
:mod:`granrom.core.rom.kernels.interp` (grid ``origin``/``h``/``shape``, live rows ``0..n-1``, uint8
``mask`` rows, particle ``flags`` bits passed in as ints).
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.dem.kernels.neighbours import neighbour_cell
from granrom.core.jitflags import JIT, JIT_PARALLEL
from granrom.core.rom.kernels.cells import cell_list, largest_radius_and_count
from granrom.core.rom.kernels.interp import project_walls_point


@numba.njit(**JIT_PARALLEL)
def settled_mask(v: np.ndarray, u: np.ndarray, flags: np.ndarray, n: int, speed: float, reduced_bit: int,
                 outlet_bit: int, out: np.ndarray) -> None:
    """``out[a] = 1`` for particles that belong to the bulk: reduced ones, and resolved ones
    moving with the field to within ``speed`` (m/s); outlet particles excluded."""
    for a in numba.prange(n):
        fl = int(flags[a])
        if fl & outlet_bit:
            out[a] = 0
        elif fl & reduced_bit:
            out[a] = 1
        else:
            d0 = v[a, 0] - u[a, 0]
            d1 = v[a, 1] - u[a, 1]
            d2 = v[a, 2] - u[a, 2]
            out[a] = 1 if d0 * d0 + d1 * d1 + d2 * d2 <= speed * speed else 0


@numba.njit(**JIT_PARALLEL)
def classify(x: np.ndarray, v: np.ndarray, w: np.ndarray, f: np.ndarray, mass: np.ndarray, radius: np.ndarray,
             flags: np.ndarray,
             n: int, u: np.ndarray, inside: np.ndarray, origin: np.ndarray, h: np.ndarray, shape: np.ndarray,
             surface: np.ndarray, use_depth: bool, depth: float, threshold: float, impulse_speed: float,
             impulse_dt: float, occ: np.ndarray, need_support: bool, outside_rest: bool, rest_threshold: float,
             reduced_bits: int, reduced_bit: int,
             outlet_bit: int, turned: np.ndarray, support_accel: float = 0.0, sleeping_bit: int = 0,
             released_bit: int = 0, frozen_bit: int = 0, gz: float = 0.0, rest_accel: float = 0.0) -> None:
    """Adaptive split into resolved (A) and reduced (B) sets (paper 3.5), in place on ``flags``.

    Per live particle ``a`` (outlet particles untouched), with ``u[a]`` the field at its
    position and ``inside[a]`` whether it lies in the grid:

    - outside the grid: resolved; with ``outside_rest`` (zero field outside) it turns reduced
      (frozen, u = 0) once ``|v| <= rest_threshold`` (m/s) and stays so while outside;
    - outside the grid with ``outside_rest`` and the engine's sleeping (``sleeping_bit`` != 0,
      the paper's "particles exiting the co-moving grid become dynamic, simulated using resolved
      DEM, until they are at relative rest to the particle bed"): a reduced particle that leaves
      the grid turns resolved (``released_bit`` set); a resolved one turns reduced (frozen:
      ``frozen_bit`` set, ``sleeping_bit`` cleared) once the engine has put it to sleep (still and
      in equilibrium for the sleep policy's time), or, released, once ``|v| <= rest_threshold``
      and its acceleration ``|f/m + (0, 0, gz)| <= rest_accel`` (m/s^2; ``gz`` the engine's
      gravity z, m/s^2; ``rest_accel <= 0`` waits for the engine's sleep), or, never released
      (e.g. the settled bed outside the grid at the start), once ``|v| <= rest_threshold``;
      a frozen one stays frozen while
      outside. (The engine does not see ``frozen_bit``: its wake-up rule, a touching neighbour
      faster than 1 cm/s, would spread from the released heap through the whole frozen bed.)
      Rows inside the grid lose ``released_bit`` and ``frozen_bit`` when they turn or stay reduced;
    - inside, within ``depth`` (m) below ``surface`` (nx, ny) of its column (``use_depth``):
      resolved;
    - inside, resolved: turns reduced when ``|v - u| <= threshold`` (m/s) and it is supported
      (the voxel below its lowest point is occupied in ``occ`` (nx, ny, nz), or it is in the
      bottom layer; checked only with ``need_support``), or its last contact force carries it
      (``f_z / m >= support_accel``, m/s^2, e.g. half of gravity; 0 disables: a particle at rest
      on a wall with no particle below) -- a particle momentarily at rest in the air stays
      resolved;
    - inside, reduced: turns resolved when the last contact impulse ``|f| impulse_dt / m``
      exceeds ``impulse_speed`` (m/s; <= 0 disables) and it lacks that support.

    Reduced particles get ``flags |= reduced_bits`` (REDUCED | KINEMATIC) and ``v = u``, ``w = 0``;
    particles turning resolved get those bits cleared and start from ``v = u``; ``turned`` (cap,)
    uint8 is 1 for them and 0 for every other live row (see :func:`release_overlaps`).
    """
    for a in numba.prange(n):
        turned[a] = 0
        fl = int(flags[a])
        if fl & outlet_bit:
            continue
        was_b = (fl & reduced_bit) != 0
        to_b = False
        out = inside[a] == 0
        if out:
            if outside_rest:
                if sleeping_bit == 0:
                    if was_b:
                        to_b = True
                    else:
                        sp = np.sqrt(v[a, 0] ** 2 + v[a, 1] ** 2 + v[a, 2] ** 2)
                        to_b = sp <= rest_threshold
                elif was_b:
                    to_b = (fl & frozen_bit) != 0  # frozen stays; a reduced row that left: resolved
                elif (fl & sleeping_bit) != 0:
                    to_b = True  # the engine found it at rest
                elif (fl & released_bit) != 0:
                    if rest_accel > 0.0 and mass[a] > 0.0:
                        sp = np.sqrt(v[a, 0] ** 2 + v[a, 1] ** 2 + v[a, 2] ** 2)
                        im = 1.0 / mass[a]
                        a2 = (f[a, 0] * im) ** 2 + (f[a, 1] * im) ** 2 + (f[a, 2] * im + gz) ** 2
                        to_b = sp <= rest_threshold and a2 <= rest_accel * rest_accel
                else:
                    sp = np.sqrt(v[a, 0] ** 2 + v[a, 1] ** 2 + v[a, 2] ** 2)
                    to_b = sp <= rest_threshold
        else:
            i = min(max(int(np.floor((x[a, 0] - origin[0]) / h[0])), 0), shape[0] - 1)
            j = min(max(int(np.floor((x[a, 1] - origin[1]) / h[1])), 0), shape[1] - 1)
            # support: the voxel under the one holding the particle's lowest point is occupied
            # (or that point is in the bottom layer); the particle's own box cannot reach it
            kb = int(np.floor((x[a, 2] - radius[a] - origin[2]) / h[2]))
            supported = (not need_support) or kb <= 0 or kb > shape[2] or occ[i, j, kb - 1]
            if use_depth and surface[i, j] - x[a, 2] < depth:
                to_b = False
            elif was_b:
                to_b = True
                if impulse_speed > 0.0 and mass[a] > 0.0:
                    fm = np.sqrt(f[a, 0] ** 2 + f[a, 1] ** 2 + f[a, 2] ** 2)
                    if fm * impulse_dt / mass[a] > impulse_speed:
                        to_b = supported
            else:
                d0 = v[a, 0] - u[a, 0]
                d1 = v[a, 1] - u[a, 1]
                d2 = v[a, 2] - u[a, 2]
                carried = support_accel > 0.0 and mass[a] > 0.0 and f[a, 2] >= support_accel * mass[a]
                to_b = (supported or carried) and d0 * d0 + d1 * d1 + d2 * d2 <= threshold * threshold
        if to_b:
            if sleeping_bit == 0:
                flags[a] = np.uint8(fl | reduced_bits)
            elif out and outside_rest:
                flags[a] = np.uint8((fl | reduced_bits | frozen_bit) & ~(released_bit | sleeping_bit))
            else:
                flags[a] = np.uint8((fl | reduced_bits) & ~(frozen_bit | released_bit))
            v[a, 0] = u[a, 0]
            v[a, 1] = u[a, 1]
            v[a, 2] = u[a, 2]
            w[a, 0] = 0.0
            w[a, 1] = 0.0
            w[a, 2] = 0.0
        elif was_b:
            if sleeping_bit != 0 and out and outside_rest:
                flags[a] = np.uint8((fl & ~(reduced_bits | sleeping_bit | frozen_bit)) | released_bit)
            else:
                flags[a] = np.uint8(fl & ~reduced_bits)
            turned[a] = 1
            v[a, 0] = u[a, 0]
            v[a, 1] = u[a, 1]
            v[a, 2] = u[a, 2]


@numba.njit(**JIT_PARALLEL)
def copy_masked(dst: np.ndarray, src: np.ndarray, mask: np.ndarray, n: int) -> None:
    """``dst[a] = src[a]`` (rows of (cap, 3)) where ``mask[a] == 1``."""
    for a in numba.prange(n):
        if mask[a] != 0:
            dst[a, 0] = src[a, 0]
            dst[a, 1] = src[a, 1]
            dst[a, 2] = src[a, 2]


@numba.njit(**JIT)
def surface_height(x: np.ndarray, radius: np.ndarray, mask: np.ndarray, n: int, origin: np.ndarray,
                   h: np.ndarray, shape: np.ndarray, base: float, out: np.ndarray) -> None:
    """Tracked surface: ``out`` (nx, ny) = max(z + r) of the masked particles per grid column
    (m, world); particles outside the columns are ignored; empty columns get ``base``."""
    out[:, :] = base
    for a in range(n):
        if mask[a] == 0:
            continue
        i = int(np.floor((x[a, 0] - origin[0]) / h[0]))
        j = int(np.floor((x[a, 1] - origin[1]) / h[1]))
        if i < 0 or j < 0 or i >= shape[0] or j >= shape[1]:
            continue
        top = x[a, 2] + radius[a]
        if top > out[i, j]:
            out[i, j] = top


@numba.njit(**JIT_PARALLEL)
def mark_reduced(flags: np.ndarray, n: int, outlet_bit: int, reduced_bit: int, mask: np.ndarray) -> None:
    """Fully reduced, no engine: every live row not in the outlet gets ``reduced_bit`` and
    ``mask = 1``; outlet rows lose ``reduced_bit`` and get ``mask = 0``."""
    for a in numba.prange(n):
        fl = int(flags[a])
        if fl & outlet_bit:
            flags[a] = np.uint8(fl & ~reduced_bit)
            mask[a] = 0
        else:
            flags[a] = np.uint8(fl | reduced_bit)
            mask[a] = 1


@numba.njit(**JIT)
def release_captured(flags: np.ndarray, n: int, reduced_bit: int, outlet_bit: int) -> int:
    """Rows flagged both ``outlet_bit`` and ``reduced_bit`` (reduced particles the outlet captured
    during the engine steps) lose ``reduced_bit``: from now on they are outlet particles (moved
    by the engine as kinematic pistons, not by the field). Returns how many were released."""
    k = 0
    for a in range(n):
        fl = int(flags[a])
        if (fl & outlet_bit) != 0 and (fl & reduced_bit) != 0:
            flags[a] = np.uint8(fl & ~reduced_bit)
            k += 1
    return k


@numba.njit(inline="always", **JIT)
def _allowed_overlap(mi: float, mj: float, ri: float, rj: float, dyn_j: bool, e_star: float, v_design: float) -> float:
    """Hertz overlap, m, of an impact at ``v_design`` (m/s) between sphere i and j (j kinematic:
    m* = m_i, as in the engine's contact law), the overlap the engine's time step was sized for."""
    m_eff = mi * mj / (mi + mj) if dyn_j else mi
    r_eff = ri * rj / (ri + rj)
    return (15.0 * m_eff * v_design * v_design / (16.0 * e_star * np.sqrt(r_eff))) ** 0.4


@numba.njit(inline="always", **JIT)
def _excess(i: int, x, radius, mass, flags, turned, cof, cstart, rows, d0: int, d1: int, d2: int, e_star: float,
            v_design: float, nondyn_bits: int, outlet_bit: int):
    """For row i: the correction (3 values, m) that brings every overlap with a live non-outlet
    neighbour down to its allowed overlap (a turned neighbour takes half), and the largest
    ``overlap / allowed overlap`` (0 without contact). Neighbours from the cell list."""
    ri = radius[i]
    c = cof[i]
    cz = c // (d0 * d1)
    cy = (c // d0) % d1
    cx = c % d0
    p0 = 0.0
    p1 = 0.0
    p2 = 0.0
    worst = 0.0
    for t in range(27):
        cc = neighbour_cell(cx, cy, cz, t, d0, d1, d2)
        if cc < 0:
            continue
        for q in range(cstart[cc], cstart[cc + 1]):
            j = rows[q]
            if j == i or (int(flags[j]) & outlet_bit) != 0:
                continue
            e0 = x[i, 0] - x[j, 0]
            e1 = x[i, 1] - x[j, 1]
            e2 = x[i, 2] - x[j, 2]
            rs = ri + radius[j]
            dist2 = e0 * e0 + e1 * e1 + e2 * e2
            if dist2 >= rs * rs:
                continue
            dist = np.sqrt(dist2)
            dyn_j = (int(flags[j]) & nondyn_bits) == 0
            allow = _allowed_overlap(mass[i], mass[j], ri, radius[j], dyn_j, e_star, v_design)
            ov = rs - dist
            if ov > worst * allow:
                worst = ov / allow
            ex = ov - allow
            if ex <= 0.0:
                continue
            if dist < 1e-12 * rs:  # coincident centres: push up
                e0, e1, e2, dist = 0.0, 0.0, 1.0, 1.0
            s = ex / dist * (0.5 if turned[j] != 0 else 1.0)
            p0 += s * e0
            p1 += s * e1
            p2 += s * e2
    return p0, p1, p2, worst


@numba.njit(**JIT)
def release_overlaps(x: np.ndarray, v: np.ndarray, radius: np.ndarray, mass: np.ndarray, flags: np.ndarray,
                     n: int, turned: np.ndarray, u: np.ndarray, x0: np.ndarray, e_star: float, v_design: float,
                     iters: int, keep_ratio: float, wp: np.ndarray, wvel: np.ndarray, wn: np.ndarray,
                     wu: np.ndarray, wv: np.ndarray, hu: np.ndarray, hv: np.ndarray, one_sided: np.ndarray,
                     nondyn_bits: int, reduced_bits: int, outlet_bit: int):
    """Relax the overlaps of particles that just turned from reduced to resolved (``turned[a] == 1``).

    Reduced advection does not keep particles apart (no contacts in set B, and the field need
    not conserve volume), so a reduced particle can overlap its neighbours by a large fraction
    of its radius. Hertz contact at such an overlap holds an elastic energy that no physical
    impact put there; handed to the engine it launches the particle. Here each turned particle
    ``i`` is moved along the contact normals until every overlap ``delta_ij`` with a live,
    non-outlet neighbour ``j`` (A or B) is at most ``delta_allow_ij``, the Hertz overlap of an
    impact at ``v_design`` (m/s; the engine's ``impact_velocity``, for which its time step is
    sized): Gauss-Seidel over the turned particles, at most ``iters`` sweeps, a turned neighbour
    taking half of the correction; the total move is capped at the particle's radius and
    projected out of the walls (``wp`` ... ``one_sided``: the :class:`Walls` arrays, ``wvel``
    their velocities, at time shift 0). A turned particle whose largest ``delta / delta_allow``
    is still above ``keep_ratio`` afterwards stays reduced for this step (back to its position,
    flags ``|= reduced_bits``, ``v = u``, ``turned = 0``) and is tried again at the next split.

    Args:
        x, v: (cap, 3) m, m/s (turned rows modified). radius, mass: (cap,) m, kg. flags: (cap,).
        turned: (cap,) uint8. u: (cap, 3) field at the rows, m/s. x0: (cap, 3) scratch.
        e_star: effective Young's modulus E*, Pa. nondyn_bits: flags of rows that are not
            accelerated by forces (kinematic partners, m* = m_i).
    Returns ``(n_moved, n_kept_reduced, max_move)`` (max_move in m).
    """
    rmax, nt = largest_radius_and_count(radius, turned, n)
    if nt == 0 or n < 2:
        return 0, 0, 0.0
    # cell list at the start; a turned row moves at most its radius, so two rows touching after
    # the moves were closer than 4 r_max before: cells of 4 r_max, 27 neighbour cells
    _lo, _cell, d0, d1, d2, cof, cstart, rows = cell_list(x, n, 4.0 * rmax, np.ones(n, dtype=np.uint8))
    for a in range(n):
        if turned[a] != 0:
            x0[a, 0] = x[a, 0]
            x0[a, 1] = x[a, 1]
            x0[a, 2] = x[a, 2]
    for _it in range(iters):
        changed = False
        for i in range(n):
            if turned[i] == 0:
                continue
            p0, p1, p2, _w = _excess(i, x, radius, mass, flags, turned, cof, cstart, rows, d0, d1, d2, e_star,
                                     v_design, nondyn_bits, outlet_bit)
            if p0 == 0.0 and p1 == 0.0 and p2 == 0.0:
                continue
            ri = radius[i]
            t0 = x[i, 0] + p0 - x0[i, 0]
            t1 = x[i, 1] + p1 - x0[i, 1]
            t2 = x[i, 2] + p2 - x0[i, 2]
            tm = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
            if tm > ri:
                t0 *= ri / tm
                t1 *= ri / tm
                t2 *= ri / tm
            c0, c1, c2 = project_walls_point(x[i, 0], x[i, 1], x[i, 2], x0[i, 0] + t0, x0[i, 1] + t1,
                                             x0[i, 2] + t2, ri, wp, wvel, 0.0, wn, wu, wv, hu, hv, one_sided)
            if c0 != x[i, 0] or c1 != x[i, 1] or c2 != x[i, 2]:
                changed = True
            x[i, 0] = c0
            x[i, 1] = c1
            x[i, 2] = c2
        if not changed:
            break
    moved = 0
    kept = 0
    max_move = 0.0
    for i in range(n):
        if turned[i] == 0:
            continue
        _p0, _p1, _p2, worst = _excess(i, x, radius, mass, flags, turned, cof, cstart, rows, d0, d1, d2, e_star,
                                       v_design, nondyn_bits, outlet_bit)
        if worst > keep_ratio:
            x[i, 0] = x0[i, 0]
            x[i, 1] = x0[i, 1]
            x[i, 2] = x0[i, 2]
            flags[i] = np.uint8(int(flags[i]) | reduced_bits)
            v[i, 0] = u[i, 0]
            v[i, 1] = u[i, 1]
            v[i, 2] = u[i, 2]
            turned[i] = 0
            kept += 1
        else:
            e0 = x[i, 0] - x0[i, 0]
            e1 = x[i, 1] - x0[i, 1]
            e2 = x[i, 2] - x0[i, 2]
            mv = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            if mv > 0.0:
                moved += 1
                max_move = max(max_move, mv)
    return moved, kept, max_move


@numba.njit(**JIT)
def mark_far_reduced(x: np.ndarray, v: np.ndarray, radius: np.ndarray, flags: np.ndarray, n: int, interval: float,
                     u_max: float, skin: float, g: float, reduced_bit: int, outlet_bit: int, far: np.ndarray) -> int:
    """``far[a] = 1`` for the reduced, non-outlet rows that no resolved row can touch within the
    next ``interval`` s; 0 for every other live row. Returns the number of far rows.

    Row ``a`` is far when it is farther than ``r_a + r_i + reach_i`` from every resolved (not
    reduced, not outlet) row ``i``, ``reach_i = skin + (|v_i| + u_max) interval + g interval^2 / 2``
    (m): what the two can approach each other in the interval at the resolved row's speed plus
    gravity, the reduced row moving with the field (at most ``u_max``, m/s), plus the Verlet skin
    (``g`` in m/s^2)."""
    rmax = 0.0
    reach_max = 0.0
    na = 0
    base = skin + u_max * interval + 0.5 * g * interval * interval
    sel = np.zeros(n, dtype=np.uint8)
    for a in range(n):
        far[a] = 0
        rmax = max(rmax, radius[a])
        fl = int(flags[a])
        if (fl & (reduced_bit | outlet_bit)) == 0:
            na += 1
            sel[a] = 1
            sp = np.sqrt(v[a, 0] * v[a, 0] + v[a, 1] * v[a, 1] + v[a, 2] * v[a, 2])
            reach_max = max(reach_max, base + sp * interval)
    if na == 0:
        return 0
    lo, cell, d0, d1, d2, cof, cstart, rows = cell_list(x, n, 2.0 * rmax + reach_max, sel)
    lo0 = lo[0]
    lo1 = lo[1]
    lo2 = lo[2]
    nfar = 0
    for a in range(n):
        fl = int(flags[a])
        if (fl & reduced_bit) == 0 or (fl & outlet_bit) != 0:
            continue
        # cell of a (may lie outside the resolved rows' box: clamp, the distance test decides)
        cx = int(np.floor((x[a, 0] - lo0) / cell))
        cy = int(np.floor((x[a, 1] - lo1) / cell))
        cz = int(np.floor((x[a, 2] - lo2) / cell))
        near = False
        for t in range(27):
            cc = neighbour_cell(cx, cy, cz, t, d0, d1, d2)
            if cc < 0:
                continue
            for q in range(cstart[cc], cstart[cc + 1]):
                i = rows[q]
                e0 = x[a, 0] - x[i, 0]
                e1 = x[a, 1] - x[i, 1]
                e2 = x[a, 2] - x[i, 2]
                sp = np.sqrt(v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2])
                cut = radius[a] + radius[i] + base + sp * interval
                if e0 * e0 + e1 * e1 + e2 * e2 < cut * cut:
                    near = True
                    break
            if near:
                break
        if not near:
            far[a] = 1
            nfar += 1
    return nfar
