"""Fused Hertz-Mindlin + rolling (spring-dashpot-slider) contact kernels.

One kernel for particle pairs (half list, chunks of rows with per-chunk halo buffers, race-free
``prange``) and one per-row routine for particle-wall contacts (inlined in
:func:`granrom.core.dem.kernels.fused.finish_step`). The law is described in
:mod:`granrom.core.dem.contact_law`.
Sign conventions: for a pair (i, j) the normal ``n`` points from j to i; the tangential and
rolling histories are the accumulated displacements of i relative to j in the current tangent
plane (m); rows are "dynamic" when ``flags & NONDYN == 0``.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granrom.core.jitflags import JIT, JIT_PARALLEL
from granrom.core.dem.kernels.neighbours import wall_gap

NONDYN = np.uint8(1 | 2 | 4 | 8)
"""KINEMATIC | SLEEPING | REDUCED | OUTLET: rows that are not accelerated by forces."""


@numba.njit(inline="always", **JIT)
def _rotate_history(h0, h1, h2, n0, n1, n2):
    """Project a history vector into the plane normal to n, keeping its length."""
    mag2 = h0 * h0 + h1 * h1 + h2 * h2
    if mag2 == 0.0:
        return 0.0, 0.0, 0.0
    p = h0 * n0 + h1 * n1 + h2 * n2
    h0 -= p * n0
    h1 -= p * n1
    h2 -= p * n2
    m2 = h0 * h0 + h1 * h1 + h2 * h2
    if m2 > 0.0:
        s = math.sqrt(mag2 / m2)
        return h0 * s, h1 * s, h2 * s
    return 0.0, 0.0, 0.0


@numba.njit(inline="always", **JIT)
def contact_law(delta, n0, n1, n2, vr0, vr1, vr2, wr0, wr1, wr2, r_eff, m_eff, hist, hrol, k,
                e_star, g_star, damp, tdamp, kroll, mu, mu_r, dt):
    """Force on the first body (3 values) and the tangential/rolling forces (for torques).

    Args: overlap delta (m); unit normal n toward the first body; contact-point relative velocity
    vr (m/s); relative angular velocity wr (rad/s); effective radius (m) and mass (kg); history
    arrays (K, 3) with row k updated in place.
    Returns (fx, fy, fz, ftx, fty, ftz, frx, fry, frz, fn) with F = fn n + ft.
    """
    a = math.sqrt(r_eff * delta)
    vn = vr0 * n0 + vr1 * n1 + vr2 * n2
    gam = damp * math.sqrt(m_eff * a)
    fn = 4.0 / 3.0 * e_star * a * delta - gam * vn
    if fn < 0.0:
        fn = 0.0
    # tangential (Mindlin spring + dashpot, Coulomb slider)
    vt0 = vr0 - vn * n0
    vt1 = vr1 - vn * n1
    vt2 = vr2 - vn * n2
    h0, h1, h2 = _rotate_history(hist[k, 0], hist[k, 1], hist[k, 2], n0, n1, n2)
    h0 += vt0 * dt
    h1 += vt1 * dt
    h2 += vt2 * dt
    kt = 8.0 * g_star * a
    gt = tdamp * gam
    ft0 = -kt * h0 - gt * vt0
    ft1 = -kt * h1 - gt * vt1
    ft2 = -kt * h2 - gt * vt2
    fmax = mu * fn
    ftm2 = ft0 * ft0 + ft1 * ft1 + ft2 * ft2
    if ftm2 > fmax * fmax:
        if ftm2 > 0.0:
            s = fmax / math.sqrt(ftm2)
            ft0 *= s
            ft1 *= s
            ft2 *= s
        h0 = -(ft0 + gt * vt0) / kt
        h1 = -(ft1 + gt * vt1) / kt
        h2 = -(ft2 + gt * vt2) / kt
    hist[k, 0] = h0
    hist[k, 1] = h1
    hist[k, 2] = h2
    # rolling (spring-dashpot-slider on the rolling displacement r_eff * (n x w_rel) dt)
    fr0 = 0.0
    fr1 = 0.0
    fr2 = 0.0
    if mu_r > 0.0:
        vl0 = r_eff * (n1 * wr2 - n2 * wr1)
        vl1 = r_eff * (n2 * wr0 - n0 * wr2)
        vl2 = r_eff * (n0 * wr1 - n1 * wr0)
        g0, g1, g2 = _rotate_history(hrol[k, 0], hrol[k, 1], hrol[k, 2], n0, n1, n2)
        g0 += vl0 * dt
        g1 += vl1 * dt
        g2 += vl2 * dt
        kr = kroll * kt
        fr0 = -kr * g0 - gt * vl0
        fr1 = -kr * g1 - gt * vl1
        fr2 = -kr * g2 - gt * vl2
        frmax = mu_r * fn
        frm2 = fr0 * fr0 + fr1 * fr1 + fr2 * fr2
        if frm2 > frmax * frmax:
            if frm2 > 0.0:
                s = frmax / math.sqrt(frm2)
                fr0 *= s
                fr1 *= s
                fr2 *= s
            g0 = -(fr0 + gt * vl0) / kr
            g1 = -(fr1 + gt * vl1) / kr
            g2 = -(fr2 + gt * vl2) / kr
        hrol[k, 0] = g0
        hrol[k, 1] = g1
        hrol[k, 2] = g2
    return (fn * n0 + ft0, fn * n1 + ft1, fn * n2 + ft2, ft0, ft1, ft2, fr0, fr1, fr2, fn)


@numba.njit(**JIT_PARALLEL)
def pair_forces(pack, start, nbr, hist, hrol, bounds, halo_hi, ft, hbuf, ncontact, e_star, g_star, damp, tdamp,
                kroll, mu, mu_r, dt):
    """Pair contact forces/torques: rows of chunk c go to ft, its halo rows to hbuf[c].

    Chunk c (one per thread) owns rows ``bounds[c]:bounds[c+1]``; its half-list partners j > i
    that lie beyond its own rows (``bounds[c+1] <= j < halo_hi[c]``) are written to the chunk's
    halo buffer instead of ``ft``, so no two chunks write the same element (race-free). Only the
    owned rows of ft and the halo range of each buffer are zeroed here;
    :func:`granrom.core.dem.kernels.fused.finish_step` adds them up into f/tq.

    Args:
        pack: (cap, 12) rows as written by :func:`granrom.core.dem.kernels.integrate.pack_row`:
            position m, radius m, velocity m/s, mass kg, angular velocity rad/s, dynamic 1/0.
        start, nbr: half pair list (CSR). hist, hrol: (npairs, 3) tangential / rolling history, m.
        bounds: (nchunks+1,) row ranges of the chunks. halo_hi: (nchunks,) end of each halo.
        ft: (cap, 6) contact force N (0:3) and torque N m (3:6) (owned rows overwritten).
        hbuf: (nchunks, cap, 6) halo buffers (only rows ``bounds[c+1]:halo_hi[c]`` used).
        ncontact: (nchunks,) int64, number of touching pairs found by each chunk.
    """
    nchunks = bounds.shape[0] - 1
    for c in numba.prange(nchunks):
        lo = bounds[c]
        hi = bounds[c + 1]
        for i in range(lo, hi):
            for d in range(6):
                ft[i, d] = 0.0
        for i in range(hi, halo_hi[c]):
            for d in range(6):
                hbuf[c, i, d] = 0.0
        cnt = 0
        for i in range(lo, hi):
            xi0 = pack[i, 0]
            xi1 = pack[i, 1]
            xi2 = pack[i, 2]
            ri = pack[i, 3]
            vi0 = pack[i, 4]
            vi1 = pack[i, 5]
            vi2 = pack[i, 6]
            mi = pack[i, 7]
            wi0 = pack[i, 8]
            wi1 = pack[i, 9]
            wi2 = pack[i, 10]
            dyn_i = pack[i, 11] != 0.0
            fi0 = 0.0
            fi1 = 0.0
            fi2 = 0.0
            ti0 = 0.0
            ti1 = 0.0
            ti2 = 0.0
            for k in range(start[i], start[i + 1]):
                j = nbr[k]
                d0 = xi0 - pack[j, 0]
                d1 = xi1 - pack[j, 1]
                d2 = xi2 - pack[j, 2]
                rj = pack[j, 3]
                rs = ri + rj
                dist2 = d0 * d0 + d1 * d1 + d2 * d2
                dyn_j = pack[j, 11] != 0.0
                if dist2 >= rs * rs or not (dyn_i or dyn_j):
                    hist[k, 0] = 0.0
                    hist[k, 1] = 0.0
                    hist[k, 2] = 0.0
                    hrol[k, 0] = 0.0
                    hrol[k, 1] = 0.0
                    hrol[k, 2] = 0.0
                    continue
                cnt += 1
                dist = math.sqrt(dist2)
                inv = 1.0 / dist
                n0 = d0 * inv
                n1 = d1 * inv
                n2 = d2 * inv
                delta = rs - dist
                r_eff = ri * rj / rs
                mj = pack[j, 7]
                if dyn_i and dyn_j:
                    m_eff = mi * mj / (mi + mj)
                elif dyn_i:
                    m_eff = mi
                else:
                    m_eff = mj
                # contact-point relative velocity: vi - vj - (ri wi + rj wj) x n
                wj0 = pack[j, 8]
                wj1 = pack[j, 9]
                wj2 = pack[j, 10]
                s0 = ri * wi0 + rj * wj0
                s1 = ri * wi1 + rj * wj1
                s2 = ri * wi2 + rj * wj2
                vr0 = vi0 - pack[j, 4] - (s1 * n2 - s2 * n1)
                vr1 = vi1 - pack[j, 5] - (s2 * n0 - s0 * n2)
                vr2 = vi2 - pack[j, 6] - (s0 * n1 - s1 * n0)
                wr0 = wi0 - wj0
                wr1 = wi1 - wj1
                wr2 = wi2 - wj2
                f0, f1, f2, ft0, ft1, ft2, fr0, fr1, fr2, _fn = contact_law(
                    delta, n0, n1, n2, vr0, vr1, vr2, wr0, wr1, wr2, r_eff, m_eff, hist, hrol, k,
                    e_star, g_star, damp, tdamp, kroll, mu, mu_r, dt)
                # torques: tangential -r n x ft on both; rolling -/+ r_eff n x fr
                c0 = n1 * ft2 - n2 * ft1
                c1 = n2 * ft0 - n0 * ft2
                c2 = n0 * ft1 - n1 * ft0
                q0 = r_eff * (n1 * fr2 - n2 * fr1)
                q1 = r_eff * (n2 * fr0 - n0 * fr2)
                q2 = r_eff * (n0 * fr1 - n1 * fr0)
                fi0 += f0
                fi1 += f1
                fi2 += f2
                ti0 -= ri * c0 + q0
                ti1 -= ri * c1 + q1
                ti2 -= ri * c2 + q2
                if j < hi:
                    ft[j, 0] -= f0
                    ft[j, 1] -= f1
                    ft[j, 2] -= f2
                    ft[j, 3] += q0 - rj * c0
                    ft[j, 4] += q1 - rj * c1
                    ft[j, 5] += q2 - rj * c2
                else:
                    hbuf[c, j, 0] -= f0
                    hbuf[c, j, 1] -= f1
                    hbuf[c, j, 2] -= f2
                    hbuf[c, j, 3] += q0 - rj * c0
                    hbuf[c, j, 4] += q1 - rj * c1
                    hbuf[c, j, 5] += q2 - rj * c2
            ft[i, 0] += fi0
            ft[i, 1] += fi1
            ft[i, 2] += fi2
            ft[i, 3] += ti0
            ft[i, 4] += ti1
            ft[i, 5] += ti2
        ncontact[c] = cnt


@numba.njit(inline="always", **JIT)
def row_wall_forces(i, x, v, w, radius, mass, flags, wstart, widx, hist, hrol, geom, depth, wall_mu, wall_mu_r,
                    wall_body, body_pos, body_vel, f, tq, body_force, body_torque, law, dt):
    """Add the wall contacts of row i to f[i], tq[i] (N, N m) and their reactions to body_force /
    body_torque (B, 3; torque about ``body_pos``). Returns the number of touching walls.

    ``geom`` = (point, normal, axis_u, axis_v, half_u, half_v, one_sided) wall arrays, ``law`` =
    (e_star, g_star, damp, tdamp, kroll) (tuples keep the call under CPython's 30-argument limit
    above which numba cannot inline it).

    Walls move with their body's velocity ``body_vel[wall_body[w]]`` (static when -1); the wall is
    treated as the particle's material with ``R* = r`` and ``m* = m``. Only the candidates
    ``widx[wstart[i]:wstart[i+1]]`` (found at the neighbour build) are tested.
    """
    point, normal, axis_u, axis_v, half_u, half_v, one_sided = geom
    e_star, g_star, damp, tdamp, kroll = law
    cnt = 0
    ri = radius[i]
    dyn = (flags[i] & NONDYN) == 0
    for k in range(wstart[i], wstart[i + 1]):
        wl = widx[k]
        gap, n0, n1, n2, hit = wall_gap(x[i, 0], x[i, 1], x[i, 2], ri, wl, point, normal, axis_u, axis_v,
                                        half_u, half_v, one_sided, depth)
        if not dyn or not hit or gap >= 0.0:
            for d in range(3):
                hist[k, d] = 0.0
                hrol[k, d] = 0.0
            continue
        cnt += 1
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
        vr0 = v[i, 0] - wv0 - (s1 * n2 - s2 * n1)
        vr1 = v[i, 1] - wv1 - (s2 * n0 - s0 * n2)
        vr2 = v[i, 2] - wv2 - (s0 * n1 - s1 * n0)
        f0, f1, f2, ft0, ft1, ft2, fr0, fr1, fr2, _fn = contact_law(
            -gap, n0, n1, n2, vr0, vr1, vr2, w[i, 0], w[i, 1], w[i, 2], ri, mass[i], hist, hrol, k,
            e_star, g_star, damp, tdamp, kroll, wall_mu[wl], wall_mu_r[wl], dt)
        c0 = n1 * ft2 - n2 * ft1
        c1 = n2 * ft0 - n0 * ft2
        c2 = n0 * ft1 - n1 * ft0
        q0 = ri * (n1 * fr2 - n2 * fr1)
        q1 = ri * (n2 * fr0 - n0 * fr2)
        q2 = ri * (n0 * fr1 - n1 * fr0)
        f[i, 0] += f0
        f[i, 1] += f1
        f[i, 2] += f2
        tq[i, 0] -= ri * c0 + q0
        tq[i, 1] -= ri * c1 + q1
        tq[i, 2] -= ri * c2 + q2
        if b >= 0:
            # contact point and the torque of -F about the body's reference point
            p0 = x[i, 0] - ri * n0 - body_pos[b, 0]
            p1 = x[i, 1] - ri * n1 - body_pos[b, 1]
            p2 = x[i, 2] - ri * n2 - body_pos[b, 2]
            body_force[b, 0] -= f0
            body_force[b, 1] -= f1
            body_force[b, 2] -= f2
            body_torque[b, 0] -= p1 * f2 - p2 * f1
            body_torque[b, 1] -= p2 * f0 - p0 * f2
            body_torque[b, 2] -= p0 * f1 - p1 * f0
    return cnt
