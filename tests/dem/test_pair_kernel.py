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
                                ri * rj / (ri + rj), m_eff, hist, hrol, k, prm.e_star, prm.g_star, prm.damp,
                                prm.tangential_damping, prm.rolling_stiffness, mu, mu_r, dt)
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
    C.pair_forces(pack, nl.start, nl.nbr, h, r, bounds, halo, ft, hbuf, cnt, blk, blk_idx, prm.e_star, prm.g_star,
                  prm.damp, prm.tangential_damping, prm.rolling_stiffness, prm.friction, mu_r, sim.dt)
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
