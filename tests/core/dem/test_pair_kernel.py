"""The blocked, vectorised pair kernel computes the scalar contact law of every touching pair.

Reference: :func:`granrom.core.dem.kernels.contacts.contact_law` (the per-contact law the wall
routine uses) evaluated pair by pair in plain Python on the same rows and histories. Covered:
several blocks per call (rows split across block boundaries), a kinematic row (m* = m of the
dynamic partner), pairs of two non-dynamic rows (ignored, history cleared), sliding and rolling
sliders active, fresh contacts (zero history), separated entries (history cleared), and mu_r = 0
(rolling history left as it is).
"""
import math

import numpy as np
import pytest

from granrom.core.dem.kernels import contacts as C
from granrom.core.dem.kernels import integrate as I
from granrom.core.dem.kernels import neighbours as K
from granrom.core.dem.simulation import Simulation
from granrom.core.dem.state import KINEMATIC, Material, Particles, Walls

MAT = Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.3,
               rolling_friction=0.1)


def _bed(seed: int = 5) -> Simulation:
    rng = np.random.default_rng(seed)
    k, layers = 7, 4
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k), np.arange(layers), indexing="ij"), -1).reshape(-1, 3)
    x = (g + 0.5) * 0.15 + rng.uniform(-0.01, 0.01, g.shape)
    r = rng.uniform(0.07, 0.085, len(x))  # overlapping neighbours from the start
    p = Particles.from_arrays(x, r, MAT.density, v=rng.normal(0.0, 0.5, x.shape))
    p.w[: p.n] = rng.normal(0.0, 5.0, x.shape)
    p.flags[3] = KINEMATIC
    p.flags[4] = KINEMATIC
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    return Simulation(p, MAT, w, dt=5e-5, threads=1)


def _reference(pack, start, nbr, hist, hrol, n, prm, dt, mu, mu_r):
    """Per-row force/torque (n, 6) and updated histories from the scalar law, pair by pair."""
    ft = np.zeros((n, 6))
    hist, hrol = hist.copy(), hrol.copy()
    touching = sliding = rolling = 0
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            d = pack[i, :3] - pack[j, :3]
            ri, rj = pack[i, 3], pack[j, 3]
            dist = math.sqrt(d @ d)
            dyn_i, dyn_j = pack[i, 11] != 0, pack[j, 11] != 0
            if dist >= ri + rj or not (dyn_i or dyn_j):
                hist[k] = 0.0
                hrol[k] = 0.0
                continue
            touching += 1
            nrm = d / dist
            m_eff = 1.0 / (pack[i, 7] + pack[j, 7])
            wi, wj = pack[i, 8:11], pack[j, 8:11]
            vr = pack[i, 4:7] - pack[j, 4:7] - np.cross(ri * wi + rj * wj, nrm)
            wr = wi - wj
            out = C.contact_law(ri + rj - dist, nrm[0], nrm[1], nrm[2], vr[0], vr[1], vr[2], wr[0], wr[1], wr[2],
                                ri * rj / (ri + rj), m_eff, hist, hrol, k, prm.law, mu, mu_r, dt)
            f, ftan, froll = np.array(out[0:3]), np.array(out[3:6]), np.array(out[6:9])
            fn = out[9]
            sliding += fn > 0 and np.linalg.norm(ftan) >= mu * fn * (1 - 1e-9)
            rolling += fn > 0 and mu_r > 0 and np.linalg.norm(froll) >= mu_r * fn * (1 - 1e-9)
            c = np.cross(nrm, ftan)
            q = ri * rj / (ri + rj) * np.cross(nrm, froll)
            ft[i, :3] += f
            ft[j, :3] -= f
            ft[i, 3:] -= ri * c + q
            ft[j, 3:] += q - rj * c
    return ft, hist, hrol, touching, sliding, rolling


@pytest.mark.parametrize("mu_r", [0.1, 0.0])
def test_pair_kernel_matches_scalar_law(mu_r):
    sim = _bed()
    sim.step(30)  # histories built up, some contacts sliding
    p, nl, prm = sim.particles, sim.nlist, sim.params
    n = p.n
    pack = np.zeros((p.capacity, 12))
    I.pack_state(n, p.x, p.v, p.w, p.radius, p.mass, p.flags, pack)
    hist, hrol = nl.hist_t.copy(), nl.hist_r.copy()
    hist[::7] = 0.0  # some fresh contacts
    hrol[::5] = 0.0
    ref_ft, ref_h, ref_r, touching, sliding, rolling = _reference(pack, nl.start, nl.nbr, hist, hrol, n, prm, sim.dt,
                                                prm.friction, mu_r)
    assert touching > 3 * C.PAIR_BLOCK  # several blocks
    assert (nl.npairs - touching) > 20  # separated entries in the list
    bounds = np.array([0, n])
    halo = K.chunk_halos(nl.start, nl.nbr, bounds)
    ft = np.full((p.capacity, 6), np.nan)
    hbuf = np.zeros((1, 0, 6))
    cnt = np.zeros(1, dtype=np.int64)
    blk = np.full((1, C.BLOCK_FIELDS * C.PAIR_BLOCK), np.nan)
    blk_idx = np.full((1, 3, C.PAIR_BLOCK), -1, dtype=np.int64)
    h, r = hist.copy(), hrol.copy()
    C.pair_forces(pack, nl.start, nl.nbr, h, r, bounds, halo, ft, hbuf, cnt, blk, blk_idx, prm.law, prm.friction, mu_r, sim.dt)
    assert cnt[0] == touching
    scale = np.abs(ref_ft).max(axis=0)
    assert np.all(np.abs(ft[:n] - ref_ft) <= 1e-11 * scale)
    hs = np.abs(ref_h).max()
    assert hs > 0 and np.all(np.abs(h - ref_h) <= 1e-11 * hs)
    if mu_r > 0:
        rs = np.abs(ref_r).max()
        assert rs > 0 and np.all(np.abs(r - ref_r) <= 1e-11 * rs)
    else:
        assert np.array_equal(r, ref_r)  # untouched where touching, cleared where separated
    # the sliders were exercised: some tangential / rolling forces sit on their Coulomb limit
    assert sliding > 5 and (rolling > 5 or mu_r == 0)


def test_pairs_of_non_dynamic_rows_are_ignored():
    sim = _bed()
    sim.step(10)
    p = sim.particles
    p.flags[: p.n] = KINEMATIC
    p.flags[0] = 0
    sim.step(1)
    nl = sim.nlist
    # only pairs with row 0 can touch; every other entry's history was cleared
    i = np.repeat(np.arange(p.n), np.diff(nl.start))
    other = (i != 0) & (nl.nbr != 0)
    assert np.all(nl.hist_t[other] == 0.0) and np.all(nl.hist_r[other] == 0.0)


def test_wall_block_matches_scalar_law():
    """Wall contacts in the finish pass (blocks through the vectorised law) against the scalar
    law per candidate: a frictionless wall (mu = mu_r = 0), a moving two-sided plate body and
    frictional walls, more contacts than one block."""
    from granrom.core.dem.kernels import fused as F
    from granrom.core.dem.kernels.neighbours import wall_gap
    from granrom.core.dem.state import KinematicBodies

    rng = np.random.default_rng(11)
    k, side = 12, 12 * 0.15
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k), [0], indexing="ij"), -1).reshape(-1, 3)
    x = (g + 0.5) * 0.15 + rng.uniform(-0.01, 0.01, g.shape)
    x[:, 2] = rng.uniform(0.06, 0.08, len(x))  # sunk into the floor by up to ~2 cm
    r = rng.uniform(0.07, 0.085, len(x))
    p = Particles.from_arrays(x, r, MAT.density, v=rng.normal(0.0, 0.3, x.shape))
    p.w[: p.n] = rng.normal(0.0, 3.0, x.shape)
    p.flags[5] = KINEMATIC
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0), friction=0.4, rolling_friction=0.1)
    w.add("x0", (0.05, 0, 0), (0, 1, 0), (0, 0, 1), friction=0.0, rolling_friction=0.0)
    bodies = KinematicBodies()
    bodies.add("plate", (0.9, 0.9, 0.1), 20.0, velocity=(0.3, 0.0, -0.2))
    w.add("plate", (0.9, 0.9, 0.1), (1, 0, 0), (0, 1, 0), half_u=0.4, half_v=0.4, one_sided=False, body=0,
          body_position=bodies.position[0])
    sim = Simulation(p, MAT, w, bodies, dt=5e-5, threads=1)
    sim.step(5)  # histories built up
    nl, prm, n = sim.nlist, sim.params, p.n
    wh, wr = nl.whist_t.copy(), nl.whist_r.copy()
    wh[::4] = 0.0  # fresh contacts too
    # reference
    ref_f = np.zeros((n, 3))
    ref_t = np.zeros((n, 3))
    ref_h, ref_r = wh.copy(), wr.copy()
    ref_bf = np.zeros(3)
    touching = 0
    per_wall = np.zeros(w.count, dtype=int)
    for i in range(n):
        dyn = p.flags[i] == 0
        for kk in range(nl.wstart[i], nl.wstart[i + 1]):
            wl = nl.widx[kk]
            gap, n0, n1, n2, hit = wall_gap(p.x[i, 0], p.x[i, 1], p.x[i, 2], p.radius[i], wl, w.point, w.normal,
                                            w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided, sim._depth_now)
            if not dyn or not hit or gap >= 0.0:
                ref_h[kk] = 0.0
                ref_r[kk] = 0.0
                continue
            touching += 1
            per_wall[wl] += 1
            nrm = np.array([n0, n1, n2])
            wv = bodies.velocity[w.body[wl]] if w.body[wl] >= 0 else np.zeros(3)
            ri = p.radius[i]
            vr = p.v[i] - wv - np.cross(ri * p.w[i], nrm)
            out = C.contact_law(-gap, n0, n1, n2, vr[0], vr[1], vr[2], p.w[i, 0], p.w[i, 1], p.w[i, 2], ri, p.mass[i],
                                ref_h, ref_r, kk, prm.law, w.friction[wl], w.rolling_friction[wl], sim.dt)
            f, ftan, froll = np.array(out[0:3]), np.array(out[3:6]), np.array(out[6:9])
            ref_f[i] += f
            ref_t[i] -= ri * np.cross(nrm, ftan) + ri * np.cross(nrm, froll)
            if w.body[wl] >= 0:
                ref_bf -= f
    assert touching > C.PAIR_BLOCK and np.all(per_wall > 0)
    wcount = np.zeros(1, dtype=np.int64)
    bf = np.zeros((1, 1, 3))
    bt = np.zeros((1, 1, 3))
    f = np.full_like(p.f, np.nan)
    tq = np.full_like(p.tq, np.nan)
    blk = np.full((1, C.BLOCK_FIELDS * C.PAIR_BLOCK), np.nan)
    blk_idx = np.full((1, 3, C.PAIR_BLOCK), -1, dtype=np.int64)
    zero = np.zeros((p.capacity, 6))
    F.finish_step(np.array([0, n]), np.array([0, n]), np.array([n]), zero, np.zeros((1, 0, 6)), p.x, p.v, p.w,
                  p.radius, p.mass, p.inertia, p.flags, nl.wstart, nl.widx, K.csr_rows(nl.wstart, n), wh, wr, w.point,
                  w.normal, w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided, sim._depth_now, w.friction,
                  w.rolling_friction, w.body, bodies.position, bodies.velocity, f, tq, bf, bt, wcount, blk, blk_idx,
                  prm.law, sim.dt, 0.0, 0.0,
                  0.0, False)
    assert wcount[0] == touching
    assert np.all(np.abs(f[:n] - ref_f) <= 1e-11 * np.abs(ref_f).max())
    assert np.all(np.abs(tq[:n] - ref_t) <= 1e-11 * np.abs(ref_t).max())
    assert np.all(np.abs(wh - ref_h) <= 1e-11 * np.abs(ref_h).max())
    assert np.all(np.abs(wr - ref_r) <= 1e-11 * np.abs(ref_r).max())
    assert np.abs(ref_bf).max() > 0 and np.allclose(bf[0, 0], ref_bf, rtol=1e-11, atol=0)


@pytest.mark.parametrize("mu_r", [0.1, 0.0])
def test_a_contact_at_zero_overlap_carries_no_force_and_restarts_its_springs(mu_r):
    """A pair whose distance rounds to the sum of the radii (overlap exactly 0: Hertz gives
    k_t = 0) with springs stretched and the rows rotating: the blocked law gives no force and zero
    histories, like the scalar law, instead of NaN (0 * inf in its sliders; an adaptive run's
    reduced row set down on a resolved one to exact contact went non-finite this way)."""
    prm = _bed().params
    law = C.law_tuple(prm.law)
    B = C.PAIR_BLOCK
    bb = np.zeros(C.BLOCK_FIELDS * B)
    vals = {0: 0.0, 1: 0.0, 2: 0.5, 3: 0.25, 4: 0.25, 5: 0.25, 6: 1 / 50.0, 7: 0.0, 10: 0.3, 11: -0.2, 12: 0.1,
            13: 4.0, 14: -3.0, 15: 1.0, 16: 2.0, 17: 0.0, 18: -1.0, 19: 1e-4, 20: -2e-4, 21: 0.0, 22: 3e-5,
            23: 1e-5, 24: 0.0}
    for f, v in vals.items():
        bb[f * B] = v
    C._pair_block(1, bb, law, prm.friction, mu_r, 5e-5)
    out = bb[25 * B:40 * B:B]
    assert np.all(np.isfinite(out))
    assert np.all(out[:9] == 0.0)                       # force, both torques
    assert np.all(out[9:12] == 0.0)                     # tangential history restarts
    if mu_r > 0:
        assert np.all(out[12:15] == 0.0)                # rolling history restarts
    else:
        np.testing.assert_array_equal(out[12:15], [3e-5, 1e-5, 0.0])  # left as it is
    hist = np.array([[1e-4, -2e-4, 0.0]])
    hrol = np.array([[3e-5, 1e-5, 0.0]])
    res = C.contact_law(0.0, 0.0, 0.0, 1.0, 0.3, -0.2, 0.1, 2.0, -5.0, 1.0, 0.125, 50.0, hist, hrol, 0, prm.law,
                        prm.friction, mu_r, 5e-5)
    assert res == (0.0,) * 10 and np.all(hist == 0.0)
    assert np.all(hrol == 0.0) if mu_r > 0 else np.array_equal(hrol, [[3e-5, 1e-5, 0.0]])


@pytest.mark.parametrize("mu_r", [0.1, 0.0])
def test_a_pair_a_round_off_beyond_contact_carries_no_force(mu_r):
    """The pair kernel lists a pair as touching by its squared distance and computes the overlap
    from the distance, in two places that FMA contraction may round differently, so the law can
    see a pair a round-off beyond contact (here one ulp: overlap -2.8e-17 m, a resolved row at
    rest on a reduced one, as settle sets them down). It carries no force and its springs restart,
    as at exact contact, instead of taking the square root of a negative overlap (NaN)."""
    prm = _bed().params
    law = C.law_tuple(prm.law)
    B = C.PAIR_BLOCK
    bb = np.zeros(C.BLOCK_FIELDS * B)
    rs = 0.16
    dist = np.nextafter(rs, 1.0)  # one ulp beyond contact
    vals = {0: 0.0, 1: 0.0, 2: dist, 3: dist * dist, 4: 0.11, 5: 0.05, 6: 1 / 14.5, 7: 0.0, 10: 1e-12, 11: -3e-13,
            12: -1.6e-12, 13: 1e-13, 14: -6e-12, 15: -1e-12, 19: -1e-16, 20: -2e-17, 21: -1e-16, 22: -9e-18,
            23: 1e-18, 24: -8e-18}
    for f, v in vals.items():
        bb[f * B] = v
    C._pair_block(1, bb, law, prm.friction, mu_r, 5e-5)
    out = bb[25 * B:40 * B:B]
    assert np.all(np.isfinite(out))
    assert np.all(out[:12] == 0.0)                      # force, both torques, tangential history
    if mu_r > 0:
        assert np.all(out[12:15] == 0.0)
    hist = np.array([[1e-4, -2e-4, 0.0]])
    hrol = np.array([[3e-5, 1e-5, 0.0]])
    res = C.contact_law(-2.8e-17, 0.0, 0.0, 1.0, 0.3, -0.2, 0.1, 2.0, -5.0, 1.0, 0.034, 14.5, hist, hrol, 0, prm.law,
                        prm.friction, mu_r, 5e-5)
    assert res == (0.0,) * 10 and np.all(hist == 0.0)
