"""Sleeping: still particles fall asleep, a moving particle wakes them."""
import numpy as np

from granrom.core.dem.simulation import Simulation
from granrom.core.dem.sleeping import SleepPolicy
from granrom.core.dem.state import SLEEPING, Material, Particles, Walls


def test_sleep_and_wake():
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    p = Particles.from_arrays(np.array([[0.0, 0, 0.0505], [1.0, 0, 0.0505]]), np.array([0.05, 0.05]), 2500.0)
    pol = SleepPolicy()
    sim = Simulation(p, Material(), w, dt=5e-5, threads=1, sleeping=pol)
    sim.run(0.6)
    assert pol.n_sleeping == 2 and np.all(p.flags[:2] & SLEEPING)
    z = p.x[:2, 2].copy()
    sim.run(0.1)
    assert np.array_equal(p.x[:2, 2], z)  # sleepers do not move
    p.add(np.array([[0.0, 0, 0.2]]), 0.05, 2500.0)  # dropped on the first sleeper
    sim.run(0.3)
    ids = p.ids[: p.n]
    first = int(np.flatnonzero(ids == 0)[0])
    assert p.x[first, 2] < z[0] - 1e-5 or not (p.flags[first] & SLEEPING)
    assert p.flags[np.flatnonzero(ids == 1)[0]] & SLEEPING  # the far one sleeps on
