"""The overlap cap of pairs with a kinematic row (issue 15: reduced spheres that follow a converging
field crushed resolved ones between them and launched them)."""
import numpy as np
import pytest

from granrom.core.dem.simulation import Simulation
from granrom.core.dem.state import KINEMATIC, Material, Particles, Walls
from granrom.core.dem.timestep import hertz_overlap


def _press(cap_speed, steps=4000):
    """A resting sphere on the floor with a kinematic sphere above it sinking at 0.5 m/s: the
    largest floor force and the pair's largest overlap."""
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    r = 0.05
    p = Particles.from_arrays(np.array([[0.0, 0.0, r], [0.0, 0.0, 3 * r - 1e-4]]), np.array([r, r]), 2500.0)
    p.flags[1] = KINEMATIC
    p.v[1] = (0.0, 0.0, -0.5)
    sim = Simulation(p, Material(), w, dt=1e-5, threads=1)
    cap = sim.set_kinematic_overlap_cap(cap_speed)
    worst = 0.0
    for _ in range(steps // 20):
        sim.step(20)
        worst = max(worst, 2 * r - float(np.linalg.norm(p.x[1] - p.x[0])))
    return sim, cap, worst


def test_cap_bounds_the_overlap_force_and_leaves_small_overlaps_alone():
    r = 0.05
    sim, cap, worst = _press(1.0)
    m = 2500.0 * 4 / 3 * np.pi * r**3
    # the cap is the overlap of a 1 m/s impact on an equal kinematic sphere (R* = r/2, m* = m)
    assert cap * r / 2 == pytest.approx(hertz_overlap(m, r / 2, sim.params.e_star, 1.0), rel=1e-9)
    # the kinematic sphere sinks 0.02 m into the resolved one: the pair force stays at the cap's
    # Hertz force, so the resolved sphere is not crushed into the floor
    f_cap = 4 / 3 * sim.params.e_star * np.sqrt(r / 2) * (cap * r / 2) ** 1.5
    floor_overlap = r - sim.particles.x[0, 2]
    f_floor = 4 / 3 * sim.params.e_star * np.sqrt(r) * max(floor_overlap, 0.0) ** 1.5
    assert worst > 0.3 * r            # the spheres do interpenetrate (0.02 m of travel) ...
    # ... and the force passed on stays bounded: the capped spring plus the dashpot at the
    # capped contact radius and the 0.5 m/s approach
    gam = sim.params.damp * np.sqrt(m * np.sqrt(r / 2 * cap * r / 2))
    assert f_floor < 1.2 * (f_cap + gam * 0.5)

    sim0, nocap, worst0 = _press(None)
    assert nocap == np.inf and worst0 < worst
    # without the cap the same press has driven the resolved sphere into the floor
    f_floor0 = 4 / 3 * sim0.params.e_star * np.sqrt(r) * max(r - sim0.particles.x[0, 2], 0.0) ** 1.5
    assert f_floor0 > 5 * f_floor


def test_resting_contacts_below_the_cap_are_unchanged():
    """A sphere resting on a kinematic one: the same trajectory with and without a 3 m/s cap."""
    out = []
    for cap in (None, 3.0):
        p = Particles.from_arrays(np.array([[0.0, 0.0, 0.05], [0.01, 0.0, 0.1505]]), np.array([0.05, 0.05]), 2500.0)
        p.flags[0] = KINEMATIC
        sim = Simulation(p, Material(), Walls(), dt=1e-5, threads=1)
        sim.set_kinematic_overlap_cap(cap)
        sim.step(3000)
        out.append(p.x[1].copy())
    assert np.array_equal(out[0], out[1])


def test_cap_rejects_negative_speed():
    p = Particles.from_arrays(np.array([[0.0, 0.0, 0.2]]), np.array([0.05]), 2500.0)
    sim = Simulation(p, Material(), Walls(), dt=1e-5, threads=1)
    with pytest.raises(ValueError):
        sim.set_kinematic_overlap_cap(-1.0)
    assert sim.set_kinematic_overlap_cap(0) == np.inf


def test_default_cap_carries_a_column_of_resolved_spheres():
    """The adaptive split's default cap (0.25 m/s) lies above the static load of a resolved layer
    on the reduced bulk: a column of six resting spheres on a kinematic one settles to the same
    positions as without a cap, with the bottom pair's overlap below the cap."""
    from granrom.core.rom.adaptive import AdaptivePolicy

    r, k = 0.05, 6
    z = np.array([r] + [r + 2 * r * i + 1e-4 * i for i in range(1, k + 1)])
    out = []
    for cap in (None, AdaptivePolicy().kinematic_overlap_speed):
        p = Particles.from_arrays(np.column_stack([np.zeros(k + 1), np.zeros(k + 1), z]), np.full(k + 1, r), 2500.0)
        p.flags[0] = KINEMATIC
        sim = Simulation(p, Material(), Walls(), dt=1e-5, threads=1)
        c = sim.set_kinematic_overlap_cap(cap)
        sim.step(40000)
        order = np.argsort(p.x[:, 2])
        out.append((p.x[order].copy(), c, float(np.abs(p.v[order][1:]).max())))
    (x0, _, _), (x1, c, vmax) = out
    overlap = 2 * r - (x1[1, 2] - x1[0, 2])
    assert 0 < overlap < c * r / 2          # resting below the cap (R* = r / 2)
    assert vmax < 1e-3                      # at rest
    assert np.allclose(x0, x1, rtol=0, atol=1e-9)
