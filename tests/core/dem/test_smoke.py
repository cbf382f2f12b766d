"""Smoke tests of the Simulation API (contract of docs/contracts.md)."""
import numpy as np
import pytest

from granrom.core.dem.operations import Callback, EveryTime, Periodic
from granrom.core.dem.simulation import Simulation, UnstableTimeStepError
from granrom.core.dem.state import KINEMATIC, Material, Particles, Walls


def _floor():
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    return w


def test_sphere_settles_on_floor_and_operations_fire():
    p = Particles.from_arrays(np.array([[0.0, 0.0, 0.2]]), np.array([0.05]), 2500.0)
    sim = Simulation(p, Material(), _floor(), dt=5e-5, threads=1)
    seen = []
    sim.add_operation(Callback(lambda s: seen.append(s.step_count), Periodic(100)))
    times = []
    sim.add_operation(Callback(lambda s: times.append(s.t), EveryTime(0.05)))
    sim.run(0.5)
    assert sim.step_count == 10000
    assert seen[:3] == [100, 200, 300]
    assert len(times) in (10, 11) and abs(times[1] - 0.05) < 1.5e-4 and abs(times[2] - 0.1) < 1.5e-4
    # resting at the Hertz overlap under its weight, not moving
    assert abs(p.x[0, 2] - 0.05) < 1e-3
    assert np.linalg.norm(p.v[0]) < 1e-3
    assert sim.contacts_per_particle() == pytest.approx(1.0)


def test_user_dt_above_limit_raises():
    p = Particles.from_arrays(np.array([[0.0, 0.0, 0.2]]), np.array([0.05]), 2500.0)
    with pytest.raises(UnstableTimeStepError):
        Simulation(p, Material(), _floor(), dt=1e-2)


def test_auto_dt_and_empty_start():
    with pytest.raises(ValueError):
        Simulation(Particles.empty(), Material(), _floor())
    sim = Simulation(Particles.empty(), Material(), _floor(), min_radius=0.05)
    assert 0 < sim.dt <= sim.stable_dt()
    sim.step(3)
    sim.particles.add(np.array([[0, 0, 0.3]]), 0.05, 2500.0)
    sim.step(3)
    assert sim.particles.n == 1 and sim.particles.v[0, 2] < 0


def test_kinematic_particle_is_not_accelerated():
    p = Particles.from_arrays(np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.05]]), np.array([0.05, 0.05]), 2500.0)
    p.flags[1] = KINEMATIC
    p.v[1] = (0.1, 0, 0)
    sim = Simulation(p, Material(), _floor(), dt=5e-5, threads=1)
    sim.run(0.2)
    assert np.allclose(p.v[1], (0.1, 0, 0))
    assert p.x[1, 0] == pytest.approx(0.02)
