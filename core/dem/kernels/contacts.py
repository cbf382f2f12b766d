"""Fused Hertz-Mindlin + rolling (spring-dashpot-slider) contact kernels.

:func:`contact_law` is the law for one contact, written plainly (the reference the tests hold the
fast kernels to). The engine runs its branch-free form :func:`_law` on blocks of contacts:
:func:`_pair_block` inside :func:`pair_forces` (half list, chunks of rows with per-chunk halo
buffers, race-free ``prange``) and :func:`_wall_block` inside
:func:`granrom.core.dem.kernels.fused.finish_step`. The law is described in
:mod:`granrom.core.dem.contact_law`.
Sign conventions: for a pair (i, j) the normal ``n`` points from j to i; the tangential and
rolling histories are the accumulated displacements of i relative to j in the current tangent
plane (m); rows are "dynamic" when ``flags & NONDYN == 0``.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granrom.core.jitflags import JIT, JIT_HOT, JIT_PARALLEL_HOT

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
def contact_law(delta, n0, n1, n2, vr0, vr1, vr2, wr0, wr1, wr2, r_eff, m_eff, hist, hrol, k, law, mu, mu_r, dt):
    """Force on the first body (3 values) and the tangential/rolling forces (for torques).

    Args: overlap delta (m); unit normal n toward the first body; contact-point relative velocity
    vr (m/s); relative angular velocity wr (rad/s); effective radius (m) and mass (kg); history
    arrays (K, 3) with row k updated in place; ``law``: the
    :attr:`~granrom.core.dem.contact_law.ContactParameters.law` array (12,).
    Returns (fx, fy, fz, ftx, fty, ftz, frx, fry, frz, fn) with F = fn n + ft.
    """
    e_star = law[0]
    g_star = law[1]
    damp = law[2]
    tdamp = law[3]
    a = math.sqrt(r_eff * delta) if delta > 0.0 else 0.0
    if a == 0.0:
        # zero overlap (a distance that rounds to the sum of the radii, or a round-off below it):
        # no force, the springs restart (the sliders below would divide by kt = 0)
        hist[k, 0] = 0.0
        hist[k, 1] = 0.0
        hist[k, 2] = 0.0
        if mu_r > 0.0:
            hrol[k, 0] = 0.0
            hrol[k, 1] = 0.0
            hrol[k, 2] = 0.0
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    vn = vr0 * n0 + vr1 * n1 + vr2 * n2
    gam = damp * math.sqrt(m_eff * a)
    fn = 4.0 / 3.0 * e_star * a * delta - gam * vn
    if fn < 0.0 and law[10] != 0.0:
        fn = 0.0
    fcrit = abs(fn)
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
    fmax = mu * fcrit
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
        kr = law[4] * kt + law[6]
        gr = law[8] * gam + law[9]
        fr0 = -kr * g0 - gr * vl0
        fr1 = -kr * g1 - gr * vl1
        fr2 = -kr * g2 - gr * vl2
        frmax = mu_r * fcrit
        frm2 = fr0 * fr0 + fr1 * fr1 + fr2 * fr2
        if frm2 > frmax * frmax:
            if frm2 > 0.0:
                s = frmax / math.sqrt(frm2)
                fr0 *= s
                fr1 *= s
                fr2 *= s
            g0 = -(fr0 + gr * vl0) / kr
            g1 = -(fr1 + gr * vl1) / kr
            g2 = -(fr2 + gr * vl2) / kr
        hrol[k, 0] = g0
        hrol[k, 1] = g1
        hrol[k, 2] = g2
    return (fn * n0 + ft0, fn * n1 + ft1, fn * n2 + ft2, ft0, ft1, ft2, fr0, fr1, fr2, fn)


@numba.njit(inline="always", **JIT)
def law_tuple(lawv):
    """The law array (12,) as a tuple of scalars (what :func:`_law` takes)."""
    return (lawv[0], lawv[1], lawv[2], lawv[3], lawv[4], lawv[5], lawv[6], lawv[7], lawv[8], lawv[9], lawv[10],
            lawv[11])


PAIR_BLOCK = 64
"""Touching pairs handled per block by :func:`pair_forces` (the law runs on a block at a time)."""

BLOCK_FIELDS = 40
"""Float slots per pair in a block buffer: 25 gathered inputs, 15 results (see :func:`_pair_block`)."""

_B = PAIR_BLOCK
_TINY = 1e-140  # squared lengths below this count as zero in the shared reciprocals


@numba.njit(inline="always", **JIT_HOT)
def _law(delta, n0, n1, n2, vr0, vr1, vr2, wr0, wr1, wr2, r_eff, m_eff, hi0, hi1, hi2, gi0, gi1, gi2, law, mu, mu_r,
         dt):
    """Branch-free form of :func:`contact_law` (selects only, so a loop over contacts vectorises).

    Same law to round-off, with 3 divisions instead of up to 13: one reciprocal serves both
    history rescalings and 1/k_t, one both Coulomb sliders (squared lengths below 1e-140 count
    as zero there, i.e. a history shorter than 1e-70 m restarts from zero). Args as
    :func:`contact_law` with the tangential history hi, the rolling history gi (m) and ``law``
    the tuple of the 12 scalars of :data:`~granrom.core.dem.contact_law.LAW_FIELDS`
    (:func:`law_tuple`, built once per kernel call). Returns (fn, ft (3), fr (3), h' (3), g' (3))
    flat; with ``mu_r == 0`` fr = 0 and g' = gi (the rolling history is left as it is).
    """
    e_star, g_star, damp, tdamp, kr_rel, ikr_rel, kr_abs, ikr_abs, gr_rel, gr_abs, clip, _kin_cap = law
    # a pair listed as touching by its squared distance may come out a round-off beyond contact
    # here (the touch test and the distance are computed apart, and FMA contraction may round
    # them differently): it counts as zero overlap (below), not as the root of a negative (NaN)
    delta = delta if delta > 0.0 else 0.0
    # normal: Hertz + damping, no attraction (limit_damping; else the sliders use |fn|)
    a = math.sqrt(r_eff * delta)
    vn = vr0 * n0 + vr1 * n1 + vr2 * n2
    gam = damp * math.sqrt(m_eff * a)
    fn = 4.0 / 3.0 * e_star * a * delta - gam * vn
    fn = 0.0 if (fn < 0.0) & (clip != 0.0) else fn
    fcrit = abs(fn)
    vt0 = vr0 - vn * n0
    vt1 = vr1 - vn * n1
    vt2 = vr2 - vn * n2
    vl0 = r_eff * (n1 * wr2 - n2 * wr1)
    vl1 = r_eff * (n2 * wr0 - n0 * wr2)
    vl2 = r_eff * (n0 * wr1 - n1 * wr0)
    # both histories projected into the tangent plane, lengths kept
    h0 = hi0
    h1 = hi1
    h2 = hi2
    mag2 = h0 * h0 + h1 * h1 + h2 * h2
    p = h0 * n0 + h1 * n1 + h2 * n2
    h0 -= p * n0
    h1 -= p * n1
    h2 -= p * n2
    m2 = h0 * h0 + h1 * h1 + h2 * h2
    g0 = gi0
    g1 = gi1
    g2 = gi2
    gmag2 = g0 * g0 + g1 * g1 + g2 * g2
    gp = g0 * n0 + g1 * n1 + g2 * n2
    g0 -= gp * n0
    g1 -= gp * n1
    g2 -= gp * n2
    gm2 = g0 * g0 + g1 * g1 + g2 * g2
    kt = 8.0 * g_star * a
    gt = tdamp * gam
    # a contact at zero overlap (a distance that rounds to the sum of the radii) has kt = 0: it
    # carries no force and its springs restart; the reciprocals take 1 instead (0 * inf was NaN)
    live = kt > 0.0
    kts = kt if live else 1.0
    ok = (mag2 != 0.0) & (m2 > _TINY)
    gok = (gmag2 != 0.0) & (gm2 > _TINY)
    m2s = m2 if ok else 1.0
    gm2s = gm2 if gok else 1.0
    r2 = 1.0 / (m2s * gm2s * kts)
    ikt = m2s * gm2s * r2
    sc = math.sqrt(mag2 * (gm2s * kts * r2))
    gsc = math.sqrt(gmag2 * (m2s * kts * r2))
    h0 = h0 * sc if ok else 0.0
    h1 = h1 * sc if ok else 0.0
    h2 = h2 * sc if ok else 0.0
    g0 = g0 * gsc if gok else 0.0
    g1 = g1 * gsc if gok else 0.0
    g2 = g2 * gsc if gok else 0.0
    # tangential spring + dashpot and rolling spring + dashpot
    h0 += vt0 * dt
    h1 += vt1 * dt
    h2 += vt2 * dt
    ft0 = -kt * h0 - gt * vt0
    ft1 = -kt * h1 - gt * vt1
    ft2 = -kt * h2 - gt * vt2
    g0 += vl0 * dt
    g1 += vl1 * dt
    g2 += vl2 * dt
    kr = kr_rel * kt + kr_abs
    gr = gr_rel * gam + gr_abs
    fr0 = -kr * g0 - gr * vl0
    fr1 = -kr * g1 - gr * vl1
    fr2 = -kr * g2 - gr * vl2
    # Coulomb sliders (one reciprocal for both)
    fmax = mu * fcrit
    frmax = mu_r * fcrit
    ftm2 = ft0 * ft0 + ft1 * ft1 + ft2 * ft2
    frm2 = fr0 * fr0 + fr1 * fr1 + fr2 * fr2
    sl = ftm2 > fmax * fmax
    rsl = frm2 > frmax * frmax
    ftm = math.sqrt(ftm2 if ftm2 > _TINY else 1.0)
    frm = math.sqrt(frm2 if frm2 > _TINY else 1.0)
    r3 = 1.0 / (ftm * frm)
    st = fmax * frm * r3
    sr = frmax * ftm * r3
    ft0 = ft0 * st if sl else ft0
    ft1 = ft1 * st if sl else ft1
    ft2 = ft2 * st if sl else ft2
    h0 = -(ft0 + gt * vt0) * ikt if sl else h0
    h1 = -(ft1 + gt * vt1) * ikt if sl else h1
    h2 = -(ft2 + gt * vt2) * ikt if sl else h2
    fr0 = fr0 * sr if rsl else fr0
    fr1 = fr1 * sr if rsl else fr1
    fr2 = fr2 * sr if rsl else fr2
    ikr = ikt * ikr_rel + ikr_abs
    g0 = -(fr0 + gr * vl0) * ikr if rsl else g0
    g1 = -(fr1 + gr * vl1) * ikr if rsl else g1
    g2 = -(fr2 + gr * vl2) * ikr if rsl else g2
    h0 = h0 if live else 0.0
    h1 = h1 if live else 0.0
    h2 = h2 if live else 0.0
    g0 = g0 if live else 0.0
    g1 = g1 if live else 0.0
    g2 = g2 if live else 0.0
    roll = mu_r > 0.0
    fr0 = fr0 if roll else 0.0
    fr1 = fr1 if roll else 0.0
    fr2 = fr2 if roll else 0.0
    g0 = g0 if roll else gi0
    g1 = g1 if roll else gi1
    g2 = g2 if roll else gi2
    return fn, ft0, ft1, ft2, fr0, fr1, fr2, h0, h1, h2, g0, g1, g2


@numba.njit(inline="always", **JIT_HOT)
def _pair_block(m, bb, law, mu, mu_r, dt):
    """The pair law on the first m pairs of a block buffer ``bb`` (BLOCK_FIELDS * PAIR_BLOCK,).

    Unit-stride fields at constant offsets, no branches: LLVM vectorises the loop (4 pairs per
    instruction on AVX2). Slots ``f * PAIR_BLOCK + q`` of pair q, inputs: 0-2 d = x_i - x_j (m),
    3 |d|^2 (m^2), 4-5 r_i, r_j (m), 6-7 inverse masses (1/kg, 0 for rows that are not dynamic),
    10-12 v_i - v_j (m/s), 13-15 w_i, 16-18 w_j (rad/s), 19-21 tangential and 22-24 rolling
    history (m). Results: 25-27 force on i (N), 28-30 torque to subtract from i, 31-33 torque to
    add to j (N m), 34-36 and 37-39 the updated histories (m).
    """
    for q in range(m):
        d0 = bb[0 * _B + q]
        d1 = bb[1 * _B + q]
        d2 = bb[2 * _B + q]
        ri = bb[4 * _B + q]
        rj = bb[5 * _B + q]
        rs = ri + rj
        dist = math.sqrt(bb[3 * _B + q])
        isum = bb[6 * _B + q] + bb[7 * _B + q]
        r1 = 1.0 / (dist * rs * isum)  # 1/dist, 1/rs and 1/isum from one division
        inv = rs * isum * r1
        n0 = d0 * inv
        n1 = d1 * inv
        n2 = d2 * inv
        r_eff = ri * rj * (dist * isum * r1)
        m_eff = dist * rs * r1
        wi0 = bb[13 * _B + q]
        wi1 = bb[14 * _B + q]
        wi2 = bb[15 * _B + q]
        wj0 = bb[16 * _B + q]
        wj1 = bb[17 * _B + q]
        wj2 = bb[18 * _B + q]
        # contact-point relative velocity: vi - vj - (ri wi + rj wj) x n
        s0 = ri * wi0 + rj * wj0
        s1 = ri * wi1 + rj * wj1
        s2 = ri * wi2 + rj * wj2
        vr0 = bb[10 * _B + q] - (s1 * n2 - s2 * n1)
        vr1 = bb[11 * _B + q] - (s2 * n0 - s0 * n2)
        vr2 = bb[12 * _B + q] - (s0 * n1 - s1 * n0)
        # a pair with a kinematic row (inverse mass 0) counts at most kin_cap R* of overlap: a
        # kinematic sphere driven into a resolved one cannot store unbounded elastic energy
        ovl = rs - dist
        kcap = law[11] * r_eff
        ovl = kcap if ((bb[6 * _B + q] == 0.0) | (bb[7 * _B + q] == 0.0)) & (ovl > kcap) else ovl
        fn, ft0, ft1, ft2, fr0, fr1, fr2, h0, h1, h2, g0, g1, g2 = _law(
            ovl, n0, n1, n2, vr0, vr1, vr2, wi0 - wj0, wi1 - wj1, wi2 - wj2, r_eff, m_eff, bb[19 * _B + q],
            bb[20 * _B + q], bb[21 * _B + q], bb[22 * _B + q], bb[23 * _B + q], bb[24 * _B + q], law, mu, mu_r, dt)
        # torques: tangential -r n x ft on both; rolling -/+ r_eff n x fr
        c0 = n1 * ft2 - n2 * ft1
        c1 = n2 * ft0 - n0 * ft2
        c2 = n0 * ft1 - n1 * ft0
        q0 = r_eff * (n1 * fr2 - n2 * fr1)
        q1 = r_eff * (n2 * fr0 - n0 * fr2)
        q2 = r_eff * (n0 * fr1 - n1 * fr0)
        bb[25 * _B + q] = fn * n0 + ft0
        bb[26 * _B + q] = fn * n1 + ft1
        bb[27 * _B + q] = fn * n2 + ft2
        bb[28 * _B + q] = ri * c0 + q0
        bb[29 * _B + q] = ri * c1 + q1
        bb[30 * _B + q] = ri * c2 + q2
        bb[31 * _B + q] = q0 - rj * c0
        bb[32 * _B + q] = q1 - rj * c1
        bb[33 * _B + q] = q2 - rj * c2
        bb[34 * _B + q] = h0
        bb[35 * _B + q] = h1
        bb[36 * _B + q] = h2
        bb[37 * _B + q] = g0
        bb[38 * _B + q] = g1
        bb[39 * _B + q] = g2


@numba.njit(inline="always", **JIT_HOT)
def _wall_block(m, bb, law, dt):
    """The wall law on the first m wall contacts of a block buffer (vectorised like
    :func:`_pair_block`). Inputs: 0-2 unit normal toward the sphere, 3 overlap (m), 4 radius (m),
    5 mass (kg), 6-8 contact-point velocity relative to the wall (m/s), 9-11 w (rad/s), 12-14
    tangential and 15-17 rolling history (m), 18-19 the wall's mu and mu_r. Results: 20-22 force
    on the sphere (N), 23-25 torque to subtract from it (N m), 26-28 and 29-31 the histories (m).
    The wall counts as the particle's material with R* = r, m* = m.
    """
    for q in range(m):
        n0 = bb[0 * _B + q]
        n1 = bb[1 * _B + q]
        n2 = bb[2 * _B + q]
        ri = bb[4 * _B + q]
        fn, ft0, ft1, ft2, fr0, fr1, fr2, h0, h1, h2, g0, g1, g2 = _law(
            bb[3 * _B + q], n0, n1, n2, bb[6 * _B + q], bb[7 * _B + q], bb[8 * _B + q], bb[9 * _B + q],
            bb[10 * _B + q], bb[11 * _B + q], ri, bb[5 * _B + q], bb[12 * _B + q], bb[13 * _B + q], bb[14 * _B + q],
            bb[15 * _B + q], bb[16 * _B + q], bb[17 * _B + q], law, bb[18 * _B + q], bb[19 * _B + q], dt)
        c0 = n1 * ft2 - n2 * ft1
        c1 = n2 * ft0 - n0 * ft2
        c2 = n0 * ft1 - n1 * ft0
        bb[20 * _B + q] = fn * n0 + ft0
        bb[21 * _B + q] = fn * n1 + ft1
        bb[22 * _B + q] = fn * n2 + ft2
        bb[23 * _B + q] = ri * (c0 + (n1 * fr2 - n2 * fr1))
        bb[24 * _B + q] = ri * (c1 + (n2 * fr0 - n0 * fr2))
        bb[25 * _B + q] = ri * (c2 + (n0 * fr1 - n1 * fr0))
        bb[26 * _B + q] = h0
        bb[27 * _B + q] = h1
        bb[28 * _B + q] = h2
        bb[29 * _B + q] = g0
        bb[30 * _B + q] = g1
        bb[31 * _B + q] = g2


@numba.njit(**JIT_PARALLEL_HOT)
def pair_forces(pack, start, nbr, hist, hrol, bounds, halo_hi, ft, hbuf, ncontact, blk, blk_idx, lawv, mu, mu_r, dt):
    """Pair contact forces/torques: rows of chunk c go to ft, its halo rows to hbuf[c].

    Chunk c (one per thread) owns rows ``bounds[c]:bounds[c+1]``; its half-list partners j > i
    that lie beyond its own rows (``bounds[c+1] <= j < halo_hi[c]``) are written to the chunk's
    halo buffer instead of ``ft``, so no two chunks write the same element (race-free). Only the
    owned rows of ft and the halo range of each buffer are zeroed here;
    :func:`granrom.core.dem.kernels.fused.finish_step` adds them up into f/tq.

    Each chunk walks its list in blocks of up to PAIR_BLOCK touching pairs: (1) the indices of
    the touching entries are compacted without a branch, (2) their rows and histories gathered
    into the block buffer, (3) the law runs on the block (:func:`_pair_block`, vectorised), (4)
    forces, torques and histories are scattered back. The histories of the block's entries that
    do not touch restart from zero. (:func:`_pair_block` runs the law of :func:`_law`.)

    Args:
        pack: (cap, 12) rows as written by :func:`granrom.core.dem.kernels.integrate.pack_row`:
            position m, radius m, velocity m/s, inverse mass 1/kg (0 if not dynamic), angular
            velocity rad/s, dynamic 1/0.
        start, nbr: half pair list (CSR). hist, hrol: (npairs, 3) tangential / rolling history, m.
        bounds: (nchunks+1,) row ranges of the chunks. halo_hi: (nchunks,) end of each halo.
        ft: (cap, 6) contact force N (0:3) and torque N m (3:6) (owned rows overwritten).
        hbuf: (nchunks, cap, 6) halo buffers (only rows ``bounds[c+1]:halo_hi[c]`` used).
        ncontact: (nchunks,) int64, number of touching pairs found by each chunk.
        blk: (nchunks, BLOCK_FIELDS * PAIR_BLOCK) float64 and blk_idx: (nchunks, 3, PAIR_BLOCK)
            int64 scratch block buffers (contents irrelevant).
        lawv: (12,) the law array (:attr:`~granrom.core.dem.contact_law.ContactParameters.law`).
        mu, mu_r: friction and rolling friction coefficients. dt: s (0 re-evaluates the springs
            without advancing them).
    """
    nchunks = bounds.shape[0] - 1
    if blk.shape[0] < nchunks or blk.shape[1] < BLOCK_FIELDS * _B or blk_idx.shape[2] < _B:
        raise ValueError("pair_forces: block buffers smaller than (nchunks, BLOCK_FIELDS * PAIR_BLOCK)")
    law = law_tuple(lawv)
    for c in numba.prange(nchunks):
        bb = blk[c]
        ib = blk_idx[c]
        lo = bounds[c]
        hi = bounds[c + 1]
        for i in range(lo, hi):
            for d in range(6):
                ft[i, d] = 0.0
        for i in range(hi, halo_hi[c]):
            for d in range(6):
                hbuf[c, i, d] = 0.0
        cnt = 0
        i = lo
        k = start[lo] if hi > lo else 0
        while i < hi:
            # (1) entries k0..k-1 scanned, the touching ones' (entry, row) compacted into ib
            m = 0
            k0 = k
            while i < hi and m < _B:
                kend = start[i + 1]
                kstop = min(kend, k + (_B - m))
                xi0 = pack[i, 0]
                xi1 = pack[i, 1]
                xi2 = pack[i, 2]
                ri = pack[i, 3]
                dyn_i = pack[i, 11] != 0.0
                for kk in range(k, kstop):
                    j = nbr[kk]
                    d0 = xi0 - pack[j, 0]
                    d1 = xi1 - pack[j, 1]
                    d2 = xi2 - pack[j, 2]
                    rs = ri + pack[j, 3]
                    touch = (d0 * d0 + d1 * d1 + d2 * d2 < rs * rs) & (dyn_i | (pack[j, 11] != 0.0))
                    ib[0, m] = kk
                    ib[1, m] = i
                    m += touch
                k = kstop
                if k >= kend:
                    i += 1
            # (2) gather
            for q in range(m):
                kk = ib[0, q]
                a = ib[1, q]
                j = nbr[kk]
                ib[2, q] = j
                d0 = pack[a, 0] - pack[j, 0]
                d1 = pack[a, 1] - pack[j, 1]
                d2 = pack[a, 2] - pack[j, 2]
                bb[0 * _B + q] = d0
                bb[1 * _B + q] = d1
                bb[2 * _B + q] = d2
                bb[3 * _B + q] = d0 * d0 + d1 * d1 + d2 * d2
                bb[4 * _B + q] = pack[a, 3]
                bb[5 * _B + q] = pack[j, 3]
                bb[6 * _B + q] = pack[a, 7]
                bb[7 * _B + q] = pack[j, 7]
                bb[10 * _B + q] = pack[a, 4] - pack[j, 4]
                bb[11 * _B + q] = pack[a, 5] - pack[j, 5]
                bb[12 * _B + q] = pack[a, 6] - pack[j, 6]
                bb[13 * _B + q] = pack[a, 8]
                bb[14 * _B + q] = pack[a, 9]
                bb[15 * _B + q] = pack[a, 10]
                bb[16 * _B + q] = pack[j, 8]
                bb[17 * _B + q] = pack[j, 9]
                bb[18 * _B + q] = pack[j, 10]
                bb[19 * _B + q] = hist[kk, 0]
                bb[20 * _B + q] = hist[kk, 1]
                bb[21 * _B + q] = hist[kk, 2]
                bb[22 * _B + q] = hrol[kk, 0]
                bb[23 * _B + q] = hrol[kk, 1]
                bb[24 * _B + q] = hrol[kk, 2]
            for kk in range(k0, k):
                for d in range(3):
                    hist[kk, d] = 0.0
                    hrol[kk, d] = 0.0
            if m == 0:
                continue
            cnt += m
            # (3) the law
            _pair_block(m, bb, law, mu, mu_r, dt)
            # (4) scatter
            for q in range(m):
                kk = ib[0, q]
                a = ib[1, q]
                j = ib[2, q]
                f0 = bb[25 * _B + q]
                f1 = bb[26 * _B + q]
                f2 = bb[27 * _B + q]
                ft[a, 0] += f0
                ft[a, 1] += f1
                ft[a, 2] += f2
                ft[a, 3] -= bb[28 * _B + q]
                ft[a, 4] -= bb[29 * _B + q]
                ft[a, 5] -= bb[30 * _B + q]
                if j < hi:
                    ft[j, 0] -= f0
                    ft[j, 1] -= f1
                    ft[j, 2] -= f2
                    ft[j, 3] += bb[31 * _B + q]
                    ft[j, 4] += bb[32 * _B + q]
                    ft[j, 5] += bb[33 * _B + q]
                else:
                    hbuf[c, j, 0] -= f0
                    hbuf[c, j, 1] -= f1
                    hbuf[c, j, 2] -= f2
                    hbuf[c, j, 3] += bb[31 * _B + q]
                    hbuf[c, j, 4] += bb[32 * _B + q]
                    hbuf[c, j, 5] += bb[33 * _B + q]
                hist[kk, 0] = bb[34 * _B + q]
                hist[kk, 1] = bb[35 * _B + q]
                hist[kk, 2] = bb[36 * _B + q]
                hrol[kk, 0] = bb[37 * _B + q]
                hrol[kk, 1] = bb[38 * _B + q]
                hrol[kk, 2] = bb[39 * _B + q]
        ncontact[c] = cnt
