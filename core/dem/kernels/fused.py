"""The second half of a DEM step in one parallel pass over the rows.

After :func:`granrom.core.dem.kernels.contacts.pair_forces` (one parallel region), one more
region per step finishes the forces and integrates: for every row it adds the pair-force halos
of the other chunks and its wall contacts, then applies the second half kick. Rows are split into
``row_bounds`` chunks (one per thread, balanced by work); each chunk sums its body reactions and
contact count into its own slot, so the pass is race-free and its result does not depend on
the scheduling. Wall contacts are collected in blocks and run through the vectorised law
(:func:`granrom.core.dem.kernels.contacts._wall_block`), like the pairs.

:func:`run_steps` runs many whole steps in one call (scenes without bodies, operations or
sleeping between steps), so Python is entered only at neighbour rebuilds.
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT, JIT_HOT, JIT_PARALLEL_HOT
from granrom.core.dem.kernels.contacts import BLOCK_FIELDS, NONDYN, PAIR_BLOCK, _wall_block, law_tuple, pair_forces
from granrom.core.dem.kernels.integrate import half_kick, kick_drift
from granrom.core.dem.kernels.neighbours import lists_outrun, wall_gap
from granrom.core.dem.kernels.sleeping import update_sleep

_B = PAIR_BLOCK


@numba.njit(inline="always", **JIT_HOT)
def _flush_walls(m, bb, ib, law, dt, x, f, tq, whist, whrol, body_pos, bf, bt):
    """Run the wall law on the m gathered contacts and add the results to rows and bodies."""
    _wall_block(m, bb, law, dt)
    for q in range(m):
        k = ib[0, q]
        i = ib[1, q]
        b = ib[2, q]
        f0 = bb[20 * _B + q]
        f1 = bb[21 * _B + q]
        f2 = bb[22 * _B + q]
        f[i, 0] += f0
        f[i, 1] += f1
        f[i, 2] += f2
        tq[i, 0] -= bb[23 * _B + q]
        tq[i, 1] -= bb[24 * _B + q]
        tq[i, 2] -= bb[25 * _B + q]
        for d in range(3):
            whist[k, d] = bb[(26 + d) * _B + q]
            whrol[k, d] = bb[(29 + d) * _B + q]
        if b >= 0:
            # contact point and the torque of -F about the body's reference point
            ri = bb[4 * _B + q]
            p0 = x[i, 0] - ri * bb[0 * _B + q] - body_pos[b, 0]
            p1 = x[i, 1] - ri * bb[1 * _B + q] - body_pos[b, 1]
            p2 = x[i, 2] - ri * bb[2 * _B + q] - body_pos[b, 2]
            bf[b, 0] -= f0
            bf[b, 1] -= f1
            bf[b, 2] -= f2
            bt[b, 0] -= p1 * f2 - p2 * f1
            bt[b, 1] -= p2 * f0 - p0 * f2
            bt[b, 2] -= p0 * f1 - p1 * f0


@numba.njit(**JIT_PARALLEL_HOT)
def finish_step(row_bounds, bounds, halo_hi, ft, hbuf, x, v, w, radius, mass, inertia, flags, wstart, widx, wrow,
                whist, whrol, point, normal, axis_u, axis_v, half_u, half_v, one_sided, depth, wall_mu, wall_mu_r,
                wall_body, body_pos, body_vel, f, tq, body_fbuf, body_tbuf, wcount, blk, blk_idx, lawv, dt, g0, g1,
                g2, kick):
    """Halos + walls (+ second half kick of dynamic rows when ``kick``) for rows 0..n-1.

    Args:
        row_bounds: (nrc+1,) row chunks of this pass (n = row_bounds[-1]).
        bounds, halo_hi: the pair pass's chunks. ft: (cap, 6) its force/torque of the owned rows,
            hbuf: (nchunks, cap, 6) its halo buffers.
        x, v, w: (cap, 3) m, m/s, rad/s. radius, mass, inertia: (cap,) m, kg, kg m^2. flags: (cap,).
        wstart, widx, whist, whrol: wall candidates (CSR) and their history (K, 3), m; wrow (K,)
            int64: the row of each candidate (:func:`~granrom.core.dem.kernels.neighbours.csr_rows`).
        point ... wall_body: wall geometry arrays of :class:`~granrom.core.dem.state.Walls`;
        depth: how far behind a bounded one-sided wall a centre still counts, m.
        body_pos, body_vel: (B, 3) body positions m, velocities m/s.
        f, tq: (cap, 3) contact force N / torque N m (rows 0..n-1 overwritten with pairs + walls).
        body_fbuf, body_tbuf: (nrc, B, 3) per-chunk wall reactions on the bodies (overwritten).
        wcount: (nrc,) int64 per-chunk number of wall contacts (overwritten).
        blk, blk_idx: (>= nrc, BLOCK_FIELDS * PAIR_BLOCK) float64 / (>= nrc, 3, PAIR_BLOCK) int64
            scratch block buffers (as for the pair kernel).
        lawv: (12,) the law array (:attr:`~granrom.core.dem.contact_law.ContactParameters.law`).
        dt: s. g0, g1, g2: gravity, m/s^2. kick: apply the half kick ``v += (f/m + g) dt/2``,
            ``w += tq/I dt/2``.

    Walls move with their body's velocity ``body_vel[wall_body[w]]`` (static when -1). Only the
    candidates ``widx[wstart[i]:wstart[i+1]]`` (found at the neighbour build) are tested; the
    history of a candidate that does not touch restarts from zero.
    """
    nrc = row_bounds.shape[0] - 1
    nchunks = bounds.shape[0] - 1
    nb = body_fbuf.shape[1]
    h = 0.5 * dt
    # PAIR_BLOCK is compiled in (also into numba's on-disk cache of this module, which does not
    # notice a change in contacts.py): a stale build must not write past smaller buffers
    if blk.shape[0] < nrc or blk.shape[1] < BLOCK_FIELDS * _B or blk_idx.shape[2] < _B:
        raise ValueError("finish_step: block buffers smaller than (nrc, BLOCK_FIELDS * PAIR_BLOCK)")
    law = law_tuple(lawv)
    for c in numba.prange(nrc):
        bf = body_fbuf[c]
        bt = body_tbuf[c]
        bb = blk[c]
        ib = blk_idx[c]
        for b in range(nb):
            for d in range(3):
                bf[b, d] = 0.0
                bt[b, d] = 0.0
        cnt = 0
        m = 0
        lo = row_bounds[c]
        hi = row_bounds[c + 1]
        for i in range(lo, hi):
            for d in range(3):
                f[i, d] = ft[i, d]
                tq[i, d] = ft[i, d + 3]
            for q in range(nchunks):
                if bounds[q + 1] <= i < halo_hi[q]:
                    for d in range(3):
                        f[i, d] += hbuf[q, i, d]
                        tq[i, d] += hbuf[q, i, d + 3]
        # wall candidates of the chunk's rows, in list order (one loop, no per-row trip counts)
        for k in range(wstart[lo], wstart[hi]):
            i = wrow[k]
            wl = widx[k]
            ri = radius[i]
            gap, n0, n1, n2, hit = 0.0, 0.0, 0.0, 0.0, False
            if (flags[i] & NONDYN) == 0:  # kinematic, sleeping, reduced, outlet rows touch no wall
                gap, n0, n1, n2, hit = wall_gap(x[i, 0], x[i, 1], x[i, 2], ri, wl, point, normal, axis_u, axis_v,
                                                half_u, half_v, one_sided, depth)
            if not hit or gap >= 0.0:
                for d in range(3):
                    whist[k, d] = 0.0
                    whrol[k, d] = 0.0
                continue
            b = wall_body[wl]
            wv0 = 0.0
            wv1 = 0.0
            wv2 = 0.0
            if b >= 0:
                wv0 = body_vel[b, 0]
                wv1 = body_vel[b, 1]
                wv2 = body_vel[b, 2]
            s0 = ri * w[i, 0]
            s1 = ri * w[i, 1]
            s2 = ri * w[i, 2]
            bb[0 * _B + m] = n0
            bb[1 * _B + m] = n1
            bb[2 * _B + m] = n2
            bb[3 * _B + m] = -gap
            bb[4 * _B + m] = ri
            bb[5 * _B + m] = mass[i]
            bb[6 * _B + m] = v[i, 0] - wv0 - (s1 * n2 - s2 * n1)
            bb[7 * _B + m] = v[i, 1] - wv1 - (s2 * n0 - s0 * n2)
            bb[8 * _B + m] = v[i, 2] - wv2 - (s0 * n1 - s1 * n0)
            for d in range(3):
                bb[(9 + d) * _B + m] = w[i, d]
                bb[(12 + d) * _B + m] = whist[k, d]
                bb[(15 + d) * _B + m] = whrol[k, d]
            bb[18 * _B + m] = wall_mu[wl]
            bb[19 * _B + m] = wall_mu_r[wl]
            ib[0, m] = k
            ib[1, m] = i
            ib[2, m] = b
            m += 1
            if m == _B:
                _flush_walls(m, bb, ib, law, dt, x, f, tq, whist, whrol, body_pos, bf, bt)
                cnt += m
                m = 0
        if m > 0:
            _flush_walls(m, bb, ib, law, dt, x, f, tq, whist, whrol, body_pos, bf, bt)
            cnt += m
        if kick:
            for i in range(lo, hi):
                if (flags[i] & NONDYN) == 0:
                    half_kick(i, v, w, f, tq, mass, inertia, h, g0, g1, g2)
        wcount[c] = cnt


@numba.njit(**JIT)
def run_steps(nsteps, skin, n, x, v, w, f, tq, radius, mass, inertia, flags, x_build, move_reduced, pack, start, nbr,
              hist, hrol, bounds, halo_hi, ft, hbuf, ncontact, blk, blk_idx, row_bounds, wstart, widx, wrow, whist, whrol,
              point, normal, axis_u, axis_v, half_u, half_v, one_sided, depth, wall_mu, wall_mu_r, wall_body, body_pos,
              body_vel, body_fbuf, body_tbuf, wcount, lawv, mu, mu_r, dt, g0, g1, g2, reach, half_skin):
    """Up to ``nsteps`` whole velocity-Verlet steps in one call (no bodies, operations, sleeping).

    Each step is the same three parallel kernels as a step driven from Python:
    :func:`~granrom.core.dem.kernels.integrate.kick_drift`, :func:`pair_forces`,
    :func:`finish_step` (with the second half kick). The loop stops after the kick-drift of a
    step whose state needs the caller: a non-finite row, a displacement above ``skin`` (m) in one
    step, or a neighbour rebuild (:func:`~granrom.core.dem.kernels.neighbours.lists_outrun` with
    ``reach`` and the list's per-row ``half_skin``, (0,) for one skin).
    Arguments are those of the three kernels.

    Returns (steps completed, m_step, m_build, m_over): when fewer than ``nsteps`` steps completed,
    step number ``completed`` has been kicked and drifted (its kick-drift results, m^2, are
    returned) and the caller finishes it (checks, rebuild, forces).
    """
    for s in range(nsteps):
        m_step, m_build, m_over = kick_drift(n, x, v, w, f, tq, radius, mass, inertia, flags, dt, g0, g1, g2,
                                             x_build, half_skin, move_reduced, pack)
        if not (m_step <= skin * skin):
            return s, m_step, m_build, m_over
        if lists_outrun(n, x, x_build, m_build, m_over, skin, half_skin, reach, 0.0):
            return s, m_step, m_build, m_over
        pair_forces(pack, start, nbr, hist, hrol, bounds, halo_hi, ft, hbuf, ncontact, blk, blk_idx, lawv, mu, mu_r,
                    dt)
        finish_step(row_bounds, bounds, halo_hi, ft, hbuf, x, v, w, radius, mass, inertia, flags, wstart, widx, wrow,
                    whist, whrol, point, normal, axis_u, axis_v, half_u, half_v, one_sided, depth, wall_mu, wall_mu_r,
                    wall_body, body_pos, body_vel, f, tq, body_fbuf, body_tbuf, wcount, blk, blk_idx, lawv, dt, g0, g1,
                    g2, True)
    return nsteps, 0.0, 0.0, -np.inf


@numba.njit(**JIT)
def run_steps_bodies(nsteps, skin, n, x, v, w, f, tq, radius, mass, inertia, flags, x_build, move_reduced, pack, start,
                     nbr, hist, hrol, bounds, halo_hi, ft, hbuf, ncontact, blk, blk_idx, row_bounds, wstart, widx, wrow,
                     whist, whrol, point, normal, axis_u, axis_v, half_u, half_v, one_sided, depth, wall_mu, wall_mu_r,
                     wall_body, local_point, body_pos, body_vel, body_mass, body_build, body_v_prev, contact_force,
                     contact_torque, reaction, body_fbuf, body_tbuf, wcount, lawv, mu, mu_r, dt, g0, g1, g2, reach,
                     half_skin, drv_body, drv_vel, step0, sleep_every, quiet, sleep_elapsed, v_sleep, a_sleep, t_sleep,
                     v_wake, body_speed, reaction_sum, contact_sum):
    """:func:`run_steps` for scenes with kinematic bodies and sleeping: up to ``nsteps`` whole
    steps in one call, each the step :class:`~granrom.core.dem.simulation.Simulation` drives from
    Python, in the same order and arithmetic:

    kick-drift; bodies moved by ``body_vel * dt`` and their walls placed (``point`` of walls with
    ``wall_body >= 0`` at ``body_pos + local_point``); the checks (a displacement above ``skin``,
    the rebuild test with the largest body displacement since the build, from ``body_build``
    (nb, 3)); pair forces and the finish pass with the second half kick; the bodies' contact
    force and torque (the threads' buffers summed in order) and ``reaction = m (dv/dt - g) -
    contact_force`` (``body_v_prev`` (nb, 3) the previous step's velocity, updated); the sleep
    update (:func:`~granrom.core.dem.kernels.sleeping.update_sleep`) after step number
    ``step0 + s + 1`` when it is a multiple of ``sleep_every`` (0: no sleeping; ``quiet`` (n,)
    the policy's timers, ``body_speed`` (nb,) scratch); then the prescribed bodies' velocities
    for the next step: ``body_vel[drv_body[j]] = drv_vel[s, j]`` (``drv_vel`` (nsteps, nd, 3),
    the drivers' velocities at the time reached by each step). ``reaction_sum`` and
    ``contact_sum`` (nb, 3) get each step's reaction and contact force added.

    Returns (steps completed, m_step, m_build, m_over, n_sleeping): as :func:`run_steps` (a step
    that stopped early has been kicked and drifted, and its bodies moved); ``n_sleeping`` of the
    last sleep update, -1 without one.
    """
    nb = body_pos.shape[0]
    nw = wall_body.shape[0]
    th = body_fbuf.shape[0]
    n_sleep = -1
    for s in range(nsteps):
        m_step, m_build, m_over = kick_drift(n, x, v, w, f, tq, radius, mass, inertia, flags, dt, g0, g1, g2,
                                             x_build, half_skin, move_reduced, pack)
        for b in range(nb):
            for d in range(3):
                body_pos[b, d] += body_vel[b, d] * dt
        for k in range(nw):
            bk = wall_body[k]
            if bk >= 0:
                for d in range(3):
                    point[k, d] = body_pos[bk, d] + local_point[k, d]
        if not (m_step <= skin * skin):
            return s, m_step, m_build, m_over, n_sleep
        m_body = 0.0
        for b in range(nb):
            e0 = body_pos[b, 0] - body_build[b, 0]
            e1 = body_pos[b, 1] - body_build[b, 1]
            e2 = body_pos[b, 2] - body_build[b, 2]
            q = e0 ** 2 + e1 ** 2 + e2 ** 2
            if b == 0 or q > m_body:
                m_body = q
        body_disp = np.sqrt(m_body) if nb > 0 else 0.0
        if lists_outrun(n, x, x_build, m_build, m_over, skin, half_skin, reach, body_disp):
            return s, m_step, m_build, m_over, n_sleep
        pair_forces(pack, start, nbr, hist, hrol, bounds, halo_hi, ft, hbuf, ncontact, blk, blk_idx, lawv, mu, mu_r,
                    dt)
        finish_step(row_bounds, bounds, halo_hi, ft, hbuf, x, v, w, radius, mass, inertia, flags, wstart, widx, wrow,
                    whist, whrol, point, normal, axis_u, axis_v, half_u, half_v, one_sided, depth, wall_mu, wall_mu_r,
                    wall_body, body_pos, body_vel, f, tq, body_fbuf, body_tbuf, wcount, blk, blk_idx, lawv, dt, g0, g1,
                    g2, True)
        for b in range(nb):
            for d in range(3):
                cf = body_fbuf[0, b, d]
                ct = body_tbuf[0, b, d]
                for t in range(1, th):
                    cf += body_fbuf[t, b, d]
                    ct += body_tbuf[t, b, d]
                contact_force[b, d] = cf
                contact_torque[b, d] = ct
            gb = (g0, g1, g2)
            for d in range(3):
                acc = (body_vel[b, d] - body_v_prev[b, d]) / dt
                reaction[b, d] = body_mass[b] * (acc - gb[d]) - contact_force[b, d]
                body_v_prev[b, d] = body_vel[b, d]
                reaction_sum[b, d] += reaction[b, d]
                contact_sum[b, d] += contact_force[b, d]
        if sleep_every > 0 and (step0 + s + 1) % sleep_every == 0:
            for b in range(nb):
                body_speed[b] = np.sqrt(body_vel[b, 0] ** 2 + body_vel[b, 1] ** 2 + body_vel[b, 2] ** 2)
            n_sleep = update_sleep(n, x, v, w, f, mass, radius, flags, quiet, start, nbr, wstart, widx, wall_body,
                                   body_speed, g0, g1, g2, sleep_elapsed, v_sleep, a_sleep, t_sleep, v_wake, skin)
        for j in range(drv_body.shape[0]):
            for d in range(3):
                body_vel[drv_body[j], d] = drv_vel[s, j, d]
    return nsteps, 0.0, 0.0, -np.inf, n_sleep
