"""The second half of a DEM step in one parallel pass over the rows.

After :func:`granrom.core.dem.kernels.contacts.pair_forces` (one parallel region), one more
region per step finishes the forces and integrates: for every row it adds the pair-force halos
of the other chunks, its wall contacts, and applies the second half kick. Rows are split into
``row_bounds`` chunks (one per thread, balanced by work); each chunk sums its body reactions and
contact count into its own slot, so the pass is race-free and its result does not depend on
the scheduling.
"""
from __future__ import annotations

import numba

from granrom.core.jitflags import JIT_PARALLEL
from granrom.core.dem.kernels.contacts import NONDYN, row_wall_forces
from granrom.core.dem.kernels.integrate import half_kick


@numba.njit(**JIT_PARALLEL)
def finish_step(row_bounds, bounds, halo_hi, ft, hbuf, x, v, w, radius, mass, inertia, flags, wstart, widx,
                whist, whrol, point, normal, axis_u, axis_v, half_u, half_v, one_sided, depth, wall_mu, wall_mu_r,
                wall_body, body_pos, body_vel, f, tq, body_fbuf, body_tbuf, wcount, e_star, g_star, damp, tdamp,
                kroll, dt, g0, g1, g2, kick):
    """Halos + walls (+ second half kick of dynamic rows when ``kick``) for rows 0..n-1.

    Args:
        row_bounds: (nrc+1,) row chunks of this pass (n = row_bounds[-1]).
        bounds, halo_hi: the pair pass's chunks. ft: (cap, 6) its force/torque of the owned rows,
            hbuf: (nchunks, cap, 6) its halo buffers.
        x, v, w: (cap, 3) m, m/s, rad/s. radius, mass, inertia: (cap,) m, kg, kg m^2. flags: (cap,).
        wstart, widx, whist, whrol: wall candidates (CSR) and their history (K, 3), m.
        point ... wall_body: wall geometry arrays of :class:`~granrom.core.dem.state.Walls`;
        depth: how far behind a bounded one-sided wall a centre still counts, m.
        body_pos, body_vel: (B, 3) body positions m, velocities m/s.
        f, tq: (cap, 3) contact force N / torque N m (rows 0..n-1 overwritten with pairs + walls).
        body_fbuf, body_tbuf: (nrc, B, 3) per-chunk wall reactions on the bodies (overwritten).
        wcount: (nrc,) int64 per-chunk number of wall contacts (overwritten).
        dt: s. g0, g1, g2: gravity, m/s^2. kick: apply the half kick ``v += (f/m + g) dt/2``,
            ``w += tq/I dt/2``.
    """
    nrc = row_bounds.shape[0] - 1
    nchunks = bounds.shape[0] - 1
    nb = body_fbuf.shape[1]
    h = 0.5 * dt
    geom = (point, normal, axis_u, axis_v, half_u, half_v, one_sided)
    law = (e_star, g_star, damp, tdamp, kroll)
    for c in numba.prange(nrc):
        bf = body_fbuf[c]
        bt = body_tbuf[c]
        for b in range(nb):
            for d in range(3):
                bf[b, d] = 0.0
                bt[b, d] = 0.0
        cnt = 0
        for i in range(row_bounds[c], row_bounds[c + 1]):
            for d in range(3):
                f[i, d] = ft[i, d]
                tq[i, d] = ft[i, d + 3]
            for q in range(nchunks):
                if bounds[q + 1] <= i < halo_hi[q]:
                    for d in range(3):
                        f[i, d] += hbuf[q, i, d]
                        tq[i, d] += hbuf[q, i, d + 3]
            cnt += row_wall_forces(i, x, v, w, radius, mass, flags, wstart, widx, whist, whrol, geom, depth, wall_mu,
                                   wall_mu_r, wall_body, body_pos, body_vel, f, tq, bf, bt, law, dt)
            if kick and (flags[i] & NONDYN) == 0:
                half_kick(i, v, w, f, tq, mass, inertia, h, g0, g1, g2)
        wcount[c] = cnt
