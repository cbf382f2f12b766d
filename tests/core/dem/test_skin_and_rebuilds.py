"""The Verlet skin and the rebuild rule only choose which pairs are listed, never the forces.

- Skin 0.02 m and 0.03 m give the same trajectories to round-off over a short flowing run (the
  only difference: a wider skin means another cell grid, so a row's partners are listed, and
  their forces summed, in another order), with different numbers of rebuilds.
- The rebuild rule (the two largest displacements since the build summing to more than the skin,
  :func:`pair_reach`) gives the same trajectories as the half-skin rule with no more rebuilds,
  and at every step the list holds every touching pair and every touching wall.
"""
import numpy as np
import pytest

from granrom.core.dem.kernels import neighbours as K
from granrom.core.dem.simulation import Simulation
from granrom.core.dem.state import Material, Particles, Walls

MAT = Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.5,
               rolling_friction=0.2)


def _scene(skin: float, threads: int = 1, seed: int = 5) -> Simulation:
    """A polydisperse column (d 0.1-0.3 m) falling and spreading over an open floor (x1 wall
    missing), spheres thrown at 1 m/s: contacts form, break and rows reorder."""
    rng = np.random.default_rng(seed)
    k, layers, a = 5, 6, 0.31
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k), np.arange(layers), indexing="ij"), -1).reshape(-1, 3)
    x = (g + 0.5) * a + rng.uniform(-0.005, 0.005, g.shape)
    r = 0.5 * rng.uniform(0.1, 0.3, len(x))
    v = rng.normal(0.0, 1.0, x.shape)
    p = Particles.from_arrays(x, r, MAT.density, v=v)
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    w.add("x0", (0, 0, 0), (0, 1, 0), (0, 0, 1))
    w.add("y0", (0, 0, 0), (0, 0, 1), (1, 0, 0))
    w.add("y1", (0, k * a, 0), (1, 0, 0), (0, 0, 1))
    return Simulation(p, MAT, w, skin=skin, threads=threads, sort_every=4, skin_steps=None)  # one skin: the rules below


def _state(sim):
    p = sim.particles
    o = np.argsort(p.ids[: p.n])
    return np.concatenate([p.x[: p.n], p.v[: p.n], p.w[: p.n]], 1)[o]


def _close(a, b, scale):
    return np.abs(a - b).max() <= 1e-9 * scale


@pytest.mark.parametrize("threads", [1, 2])
def test_skin_002_and_003_agree_to_round_off(threads):
    a, b = _scene(0.02, threads), _scene(0.03, threads)
    most = 0
    for _ in range(6):
        a.step(250)
        b.step(250)
        sa, sb = _state(a), _state(b)
        assert _close(sa, sb, np.abs(sa).max()), np.abs(sa - sb).max()
        assert a.n_contacts == b.n_contacts
        most = max(most, a.n_contacts[0])
    assert most > 10 and a.n_contacts[1] > 10  # pair and wall contacts: forces were exercised
    assert a.nlist.builds > b.nlist.builds > 2  # the skins listed differently and rebuilt on the way
    assert a.nlist.npairs < b.nlist.npairs


def test_reach_rule_matches_the_half_skin_rule_with_fewer_rebuilds():
    a, b = _scene(0.02), _scene(0.02)
    b.reach_criterion = False
    for _ in range(6):
        a.step(250)
        b.step(250)
        sa, sb = _state(a), _state(b)
        assert _close(sa, sb, np.abs(sa).max()), np.abs(sa - sb).max()
    assert 2 < a.nlist.builds <= b.nlist.builds


def _touching_pairs(p):
    n = p.n
    d = np.linalg.norm(p.x[:n, None] - p.x[None, :n], axis=2)
    i, j = np.nonzero(np.triu(d < p.radius[:n, None] + p.radius[None, :n], 1))
    return {(p.ids[a], p.ids[b]) if p.ids[a] < p.ids[b] else (p.ids[b], p.ids[a]) for a, b in zip(i, j)}


def _listed_pairs(sim):
    nl, ids = sim.nlist, sim.particles.ids
    rows = K.csr_rows(nl.start, sim.particles.n)
    return {(min(ids[a], ids[b]), max(ids[a], ids[b])) for a, b in zip(rows, nl.nbr)}


def test_reach_rule_keeps_every_touching_pair_listed():
    sim = _scene(0.02)
    sim.fused_steps = False  # step by step: the list of each step is the one its forces used
    w = sim.walls
    for s in range(1500):
        sim.step(1)
        if s % 5:
            continue
        p = sim.particles
        assert _touching_pairs(p) <= _listed_pairs(sim)
        # walls: every touching plane is a candidate of its row
        n = p.n
        gap = ((p.x[:n, None, :] - w.point[None]) * w.normal[None]).sum(-1) - p.radius[:n, None]
        for i, wl in zip(*np.nonzero(gap < 0)):
            assert wl in sim.nlist.widx[sim.nlist.wstart[i]:sim.nlist.wstart[i + 1]]
    assert sim.nlist.builds > 5
