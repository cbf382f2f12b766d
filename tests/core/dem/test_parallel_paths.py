"""The fast paths of the engine compute the same physics as the plain ones.

- 1 and 2 threads give the same trajectories and body reaction to round-off (the only difference
  is the order in which a row's pair contributions from two chunks are added), on a small bed
  with walls, a moving two-sided plate body and a kinematic particle.
- The pair kernel gives the same forces for any number of row chunks (halo buffers summed by the
  finish pass), and the fused finish pass matches a direct per-row evaluation.
"""
import numpy as np
import pytest

from granrom.core.dem.kernels import contacts as C
from granrom.core.dem.kernels import fused as F
from granrom.core.dem.kernels import integrate as I
from granrom.core.dem.kernels import neighbours as K
from granrom.core.dem.simulation import Simulation
from granrom.core.dem.state import KINEMATIC, KinematicBodies, Material, Particles, Walls

MAT = Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.5,
               rolling_friction=0.2)


def _scene(threads: int, seed: int = 3) -> Simulation:
    rng = np.random.default_rng(seed)
    k, layers, side = 6, 5, 6 * 0.17
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k), np.arange(layers), indexing="ij"), -1).reshape(-1, 3)
    x = (g + 0.5) * 0.17 + rng.uniform(-0.01, 0.01, g.shape)
    r = rng.uniform(0.07, 0.085, len(x))
    v = rng.normal(0.0, 1.0, x.shape)
    p = Particles.from_arrays(x, r, MAT.density, v=v)
    p.flags[7] = KINEMATIC
    p.v[7] = (0.2, 0.0, 0.0)
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    w.add("x0", (0, 0, 0), (0, 1, 0), (0, 0, 1))
    w.add("x1", (side, 0, 0), (0, 0, 1), (0, 1, 0))
    w.add("y0", (0, 0, 0), (0, 0, 1), (1, 0, 0), friction=0.0)
    w.add("y1", (0, side, 0), (1, 0, 0), (0, 0, 1))
    b = KinematicBodies()
    b.add("plate", (0.3, 0.5, 0.45), 50.0, velocity=(0.5, 0.0, -0.5))
    w.add("plate", (0.3, 0.5, 0.45), (0, 1, 0), (0, 0, 1), half_u=0.4, half_v=0.3, one_sided=False, body=0,
          body_position=b.position[0])
    return Simulation(p, MAT, w, b, dt=1e-4, threads=threads, sort_every=3)


def _state(sim):
    p = sim.particles
    o = np.argsort(p.ids[: p.n])
    return np.concatenate([p.x[: p.n], p.v[: p.n], p.w[: p.n], p.f[: p.n], p.tq[: p.n]], 1)[o]


def test_one_and_two_threads_agree():
    a, b = _scene(1), _scene(2)
    reac_a, reac_b = [], []
    for _ in range(20):
        a.step(25)
        b.step(25)
        reac_a.append(a.bodies.reaction[0].copy())
        reac_b.append(b.bodies.reaction[0].copy())
    assert a.nlist.builds > 3  # rebuilds (and reorders) happened on the way
    assert a.n_contacts == b.n_contacts and a.n_contacts[0] > 20 and a.n_contacts[1] > 5
    sa, sb = _state(a), _state(b)
    scale = np.abs(sa).max(axis=0)
    # the two thread counts sum forces in another order (halo buffers): round-off (1e-14 after
    # 100 steps) that the contact dynamics amplify to ~1e-11 by step 500; a race would be O(1)
    assert np.all(np.abs(sa - sb) <= 1e-8 * scale + 1e-12)
    assert np.abs(np.array(reac_a)).max() > 1.0  # the plate touched the bed
    assert np.allclose(reac_a, reac_b, rtol=1e-8, atol=1e-6)


@pytest.mark.parametrize("nchunks", [2, 3, 7])
def test_pair_forces_independent_of_chunking(nchunks):
    sim = _scene(1)
    sim.step(60)
    p, nl, prm = sim.particles, sim.nlist, sim.params
    n = p.n

    def forces(m):
        bounds = K.balance_chunks(nl.start, n, m)
        halo = K.chunk_halos(nl.start, nl.nbr, bounds)
        assert np.all(halo >= bounds[1:]) and halo.max() <= n
        pack = np.zeros((p.capacity, 12))
        I.pack_state(n, p.x, p.v, p.w, p.radius, p.mass, p.flags, pack)
        hbuf = np.zeros((m, p.capacity, 6))
        ft = np.full((p.capacity, 6), np.nan)
        f = np.full_like(p.f, np.nan)
        tq = np.full_like(p.tq, np.nan)
        hist, hrol = nl.hist_t.copy(), nl.hist_r.copy()
        cnt = np.zeros(m, dtype=np.int64)
        blk = np.full((m, C.BLOCK_FIELDS * C.PAIR_BLOCK), np.nan)
        blk_idx = np.full((m, 3, C.PAIR_BLOCK), -1, dtype=np.int64)
        C.pair_forces(pack, nl.start, nl.nbr, hist, hrol, bounds, halo, ft, hbuf, cnt, blk, blk_idx, prm.law, prm.friction,
                      prm.rolling_friction, sim.dt)
        # the finish pass without walls and kick only adds the halos
        w = Walls()
        z = np.zeros((1, 0, 3))
        F.finish_step(np.array([0, n]), bounds, halo, ft, hbuf, p.x, p.v, p.w, p.radius, p.mass, p.inertia, p.flags,
                      np.zeros(n + 1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                      np.zeros((0, 3)), np.zeros((0, 3)), w.point, w.normal, w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided, 1.0,
                      w.friction, w.rolling_friction, w.body, np.zeros((0, 3)), np.zeros((0, 3)), f, tq, z, z.copy(),
                      np.zeros(1, dtype=np.int64), blk, blk_idx, prm.law, sim.dt, 0.0, 0.0, 0.0, False)
        return f[:n], tq[:n], hist, hrol, cnt.sum()

    f1, t1, h1, r1, c1 = forces(1)
    fm, tm, hm, rm, cm = forces(nchunks)
    assert c1 == cm > 50
    assert np.array_equal(h1, hm) and np.array_equal(r1, rm)
    scale = np.abs(f1).max()
    assert np.allclose(fm, f1, rtol=1e-12, atol=1e-12 * scale)
    assert np.allclose(tm, t1, rtol=1e-12, atol=1e-12 * np.abs(t1).max())
    # Newton's third law over the pair part: contact forces sum to zero
    assert np.abs(f1.sum(0)).max() < 1e-9 * scale


def test_packed_rows_follow_flag_and_state_changes():
    """The pair kernel's row copy is refreshed every step: a particle made kinematic between steps
    is treated as such (its own velocity kept) and contacts between two non-dynamic rows vanish."""
    sim = _scene(1)
    sim.step(40)
    p = sim.particles
    p.flags[: p.n] = KINEMATIC
    v0 = p.v[: p.n].copy()
    sim.step(1)
    assert sim.n_contacts[0] == 0
    assert np.array_equal(p.v[: p.n], v0)


@pytest.mark.parametrize("threads", [1, 2])
def test_fused_steps_match_python_driven_steps(threads):
    """Whole steps inside one kernel call (no bodies, operations, sleeping) follow exactly the
    trajectory of steps driven one by one from Python, across neighbour rebuilds."""
    def bed(fused: bool) -> Simulation:
        sim = _scene(threads)
        sim.bodies = KinematicBodies()
        sim.walls = Walls()
        sim.walls.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
        sim.invalidate()
        sim.fused_steps = fused
        return sim

    a, b = bed(True), bed(False)
    a.step(1)
    b.step(1)
    a.step(400)
    for _ in range(400):
        b.step(1)
    assert a.timers["fused_steps"] > 0 and b.timers["fused_steps"] == 0
    assert a.nlist.builds == b.nlist.builds > 2
    assert a.step_count == b.step_count == 401 and a.t == b.t
    assert np.array_equal(_state(a), _state(b))
    assert a.n_contacts == b.n_contacts and a.n_contacts[0] > 20 and a.n_contacts[1] > 5
