"""Speed-scaled skins (``Simulation(skin_steps=k)``): a fast row gets a wider margin at each
neighbour build, so a falling stream forces fewer rebuilds; the lists still hold every contact
and the trajectories are those of one skin to round-off.

- :func:`reach_excess` with every half skin = skin / 2 is :func:`pair_reach` - skin, and it
  bounds what a missing pair or wall needs (checked against brute force on random motions).
- The kick-drift's per-row excess skips that pass exactly when no row outran its half skin.
- A built list holds every pair within ``r_i + r_j + h_i + h_j`` and every wall within ``2 h_i``.
- A polydisperse column thrown at up to 3 m/s and a stream falling onto it: same states as one
  skin to round-off, every touching pair listed at every step, fewer builds.
- The half skins survive a restart.
"""
import numpy as np
import pytest

from granrom.core.dem.bench import box_walls
from granrom.core.dem.kernels import neighbours as K
from granrom.core.dem.neighbour_list import NeighbourList
from granrom.core.dem.simulation import Simulation
from granrom.core.dem.state import Material, Particles

MAT = Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.5,
               rolling_friction=0.2)


def test_reach_excess_with_uniform_half_skins_is_pair_reach_minus_skin():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(2, 50))
        xb = rng.uniform(0, 1, (n, 3))
        x = xb + rng.normal(0, 0.01, (n, 3))
        skin = float(rng.uniform(0.005, 0.03))
        got = K.reach_excess(n, x, xb, np.full(n, 0.5 * skin))
        assert got == pytest.approx(K.pair_reach(n, x, xb) - skin, abs=1e-15)


def test_reach_excess_bounds_every_missing_contact():
    """Brute force: pairs apart by more than h_i + h_j at the build and walls farther than 2 h_i
    can touch after displacements d only if reach_excess(d) >= 0."""
    rng = np.random.default_rng(1)
    for _ in range(200):
        n = 6
        hs = rng.uniform(0.01, 0.05, n)
        d = rng.normal(0, 0.03, (n, 3))
        e = K.reach_excess(n, d, np.zeros((n, 3)), hs)
        dist = np.linalg.norm(d, axis=1)
        for i in range(n):
            for j in range(i + 1, n):
                if dist[i] + dist[j] >= hs[i] + hs[j]:  # the worst case of a pair just outside
                    assert e >= 0
            if dist[i] >= 2 * hs[i]:
                assert e >= 0



def test_kick_drift_excess_lets_the_rebuild_test_skip_exactly_when_no_row_outran_its_half_skin():
    """The kick-drift's third result m_over (largest |d_i|^2 - h_i^2, slightly conservative) is a
    prefilter of the per-row pass: the rebuild decision is that of reach_excess alone, whether
    no row, one row or several rows moved beyond their half skins (rows at rest, no forces)."""
    from granrom.core.dem.kernels.integrate import kick_drift

    rng = np.random.default_rng(7)
    skin = 0.02
    seen = {True: 0, False: 0}
    for trial in range(300):
        n = int(rng.integers(2, 40))
        hs = rng.uniform(0.5 * skin, 2 * skin, n)
        xb = rng.uniform(0, 1, (n, 3))
        d = rng.normal(size=(n, 3))
        d *= (hs * rng.uniform(0.2, 1.0 if trial % 3 else 1.6, n) / np.linalg.norm(d, axis=1))[:, None]
        x = xb + d
        z3, zn = np.zeros((n, 3)), np.zeros(n)
        _, m_build, m_over = kick_drift(n, x, z3.copy(), z3.copy(), z3, z3, zn + 0.1, zn + 1.0, zn + 1.0,
                                        np.zeros(n, np.uint8), 0.0, 0.0, 0.0, 0.0, xb, hs, True, np.zeros((n, 12)))
        want = 2.0 * np.sqrt(m_build) > skin and K.reach_excess(n, x, xb, hs) > 0.0
        assert K.lists_outrun(n, x, xb, m_build, m_over, skin, hs, True, 0.0) == want
        assert (m_over > 0) == bool(np.any(np.linalg.norm(d, axis=1) > hs * (1 - 1e-9) ** 0.5))
        seen[bool(want)] += 1
    assert seen[True] > 20 and seen[False] > 20
    # one skin: no per-row excess
    _, _, m_over = kick_drift(2, np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)),
                              np.zeros((2, 3)), np.full(2, 0.1), np.ones(2), np.ones(2), np.zeros(2, np.uint8), 0.0,
                              0.0, 0.0, 0.0, np.zeros((2, 3)), np.zeros(0), True, np.zeros((2, 12)))
    assert m_over == -np.inf

def _column(v_scale: float = 3.0, seed: int = 3, **kw) -> Simulation:
    """A polydisperse column (d 0.1-0.3 m) thrown at up to ``v_scale`` m/s in a box open at x1,
    and a few spheres falling onto it from 1.5 m above."""
    rng = np.random.default_rng(seed)
    k, layers, a = 4, 5, 0.3
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k), np.arange(layers), indexing="ij"), -1).reshape(-1, 3)
    x = (g + 0.5) * a + rng.uniform(-0.005, 0.005, g.shape)
    top = np.column_stack([rng.uniform(0.2, 1.0, 8), rng.uniform(0.2, 1.0, 8), np.full(8, layers * a + 1.5)])
    x = np.vstack([x, top])
    r = 0.5 * rng.uniform(0.1, 0.3, len(x))
    v = rng.normal(0.0, v_scale / 3, x.shape)
    v[-8:] = (0.0, 0.0, -4.0)
    p = Particles.from_arrays(x, r, MAT.density, v=v)
    # floor, x0, y0, y1: the bench's box without its x1 wall
    return Simulation(p, MAT, box_walls(k * a, "flowing"), skin=0.02, threads=1, sort_every=4, **kw)


def _state(sim):
    p = sim.particles
    o = np.argsort(p.ids[: p.n])
    return np.concatenate([p.x[: p.n], p.v[: p.n], p.w[: p.n]], 1)[o]


def test_built_list_holds_every_pair_and_wall_within_the_row_margins():
    sim = _column(skin_steps=40)
    sim.step(50)
    p, nl = sim.particles, sim.nlist
    n = p.n
    hs = np.clip(np.linalg.norm(p.v[:n], axis=1) * 40 * sim.dt, 0.01, 0.04)
    nl.build(p, sim.walls, sim.bodies.position, sim._depth(), hs)
    assert np.array_equal(nl.half_skin, hs) and hs.max() > 0.01  # some rows got a wider margin
    reach = p.radius[:n] + hs
    d = np.linalg.norm(p.x[:n, None] - p.x[None, :n], axis=2)
    want = {(i, j) for i, j in zip(*np.nonzero(np.triu(d < reach[:, None] + reach[None], 1)))}
    rows = K.csr_rows(nl.start, n)
    assert {(int(a), int(b)) for a, b in zip(rows, nl.nbr)} == want
    w = sim.walls
    gap = ((p.x[:n, None, :] - w.point[None]) * w.normal[None]).sum(-1) - p.radius[:n, None]
    for i, wl in zip(*np.nonzero(gap < 2 * hs[:, None])):
        assert wl in nl.widx[nl.wstart[i]:nl.wstart[i + 1]]
    with pytest.raises(ValueError, match="half_skin"):
        nl.build(p, sim.walls, sim.bodies.position, sim._depth(), np.full(n, 0.004))


@pytest.mark.parametrize("fused", [True, False])
def test_speed_scaled_skins_agree_with_one_skin_and_rebuild_less(fused):
    a, b = _column(skin_steps=None), _column(skin_steps=60)
    a.fused_steps = b.fused_steps = fused
    most = 0
    for _ in range(6):
        a.step(250)
        b.step(250)
        sa, sb = _state(a), _state(b)
        assert np.abs(sa - sb).max() <= 1e-9 * np.abs(sa).max(), np.abs(sa - sb).max()
        assert a.n_contacts == b.n_contacts
        most = max(most, a.n_contacts[0])
    assert most > 10 and a.n_contacts[1] > 5  # pair and wall contacts: forces were exercised
    assert b.nlist.half_skin.shape[0] == b.particles.n
    assert 2 < b.nlist.builds < a.nlist.builds


def test_every_touching_pair_stays_listed_with_speed_scaled_skins():
    sim = _column(skin_steps=60)
    sim.fused_steps = False
    for s in range(1200):
        sim.step(1)
        if s % 4:
            continue
        p = sim.particles
        n = p.n
        d = np.linalg.norm(p.x[:n, None] - p.x[None, :n], axis=2)
        touching = {(min(p.ids[i], p.ids[j]), max(p.ids[i], p.ids[j]))
                    for i, j in zip(*np.nonzero(np.triu(d < p.radius[:n, None] + p.radius[None, :n], 1)))}
        rows = K.csr_rows(sim.nlist.start, n)
        listed = {(min(p.ids[a], p.ids[b]), max(p.ids[a], p.ids[b])) for a, b in zip(rows, sim.nlist.nbr)}
        assert touching <= listed
    assert sim.nlist.builds > 3


def test_half_skins_survive_a_restart(tmp_path):
    from granrom.core.dem.restart import restore
    from granrom.core.dem.snapshot import load_state, save_state

    sim = _column(skin_steps=60)
    sim.step(200)
    save_state(sim, tmp_path / "s.h5")
    p2, _, info = load_state(tmp_path / "s.h5")
    sim2 = Simulation(p2, MAT, sim.walls, skin=0.02, threads=1, sort_every=4, skin_steps=60)
    restore(sim2, info)
    assert sim.nlist.half_skin.max() > 0.01
    assert np.array_equal(sim2.nlist.half_skin, sim.nlist.half_skin)
    sim.step(100)
    sim2.step(100)
    assert np.array_equal(_state(sim), _state(sim2))


def test_bad_skin_steps_are_refused():
    with pytest.raises(ValueError, match="skin_steps"):
        _column(skin_steps=0)
    with pytest.raises(ValueError, match="max_skin"):
        _column(skin_steps=10, max_skin=-1.0)
