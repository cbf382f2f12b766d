"""Emitter, outlet, geometry and trajectory logic on plain Particles (no engine needed)."""
from types import SimpleNamespace

import numpy as np
import pytest

from granrom.core.dem.state import KINEMATIC, OUTLET, Particles
from granrom.core.scene.emitter import Emitter
from granrom.core.scene.geometry import blade_bodies_and_walls, blade_profile, distance_to_walls, inside_hopper, pile_walls
from granrom.core.scene.outlet import Outlet
from granrom.core.scene.sizes import SizeDistribution, mass_fractions_of
from granrom.core.scene.spec import load_scene_spec
from granrom.core.scene.trajectory import PiecewiseVelocity


def _fake_sim(dt=1e-3):
    return SimpleNamespace(particles=Particles.empty(64), t=0.0, step_count=0, dt=dt)


def _free_fall(sim, steps):
    p = sim.particles
    for _ in range(steps):
        p.v[: p.n, 2] -= 9.81 * sim.dt
        p.x[: p.n] += p.v[: p.n] * sim.dt
        sim.t += sim.dt
        sim.step_count += 1
        yield


def _min_gap_new(p, n0):
    """Smallest gap (m) between rows added after n0 and every other particle."""
    if p.n <= n0 or p.n < 2:
        return np.inf
    x, r = p.x[: p.n], p.radius[: p.n]
    gap = np.sqrt(((x[n0:, None] - x[None]) ** 2).sum(-1)) - (r[n0:, None] + r[None])
    gap[np.arange(p.n - n0), np.arange(n0, p.n)] = np.inf
    return gap.min()


def test_emitter_mass_rate_and_no_overlap():
    sizes = SizeDistribution((0.1, 0.16, 0.22, 0.3), (0.3, 0.5, 0.15, 0.05))
    sim = _fake_sim()
    em = Emitter(sizes, 2500.0, (1.2, 0.9, 0.6), (0.0, 0.0, 10.0), rate=200.0, every=0.02, speed=1.0, seed=3)
    worst = np.inf
    for _ in _free_fall(sim, 3000):
        if em.trigger(sim):
            n0 = sim.particles.n
            em.act(sim)
            worst = min(worst, _min_gap_new(sim.particles, n0))
    assert worst > 0.0  # never inserted overlapping another particle
    rate = em.mass_inserted / sim.t
    assert rate == pytest.approx(200.0, rel=0.05)
    # inside the box when inserted
    assert len(em.entry_times) == em.count_inserted == sim.particles.n
    f = mass_fractions_of(2 * sim.particles.radius[: sim.particles.n], sizes.diameters)
    assert np.abs(f - sizes.mass_fractions).max() < 0.12  # a few hundred particles only


def test_emitter_respects_existing_particles_and_box():
    sizes = SizeDistribution((0.1,), (1.0,))
    sim = _fake_sim()
    p = sim.particles
    rng = np.random.default_rng(0)
    p.add(rng.uniform([-0.5, -0.4, 0], [0.5, 0.4, 0.5], size=(20, 3)), 0.05, 2500.0)  # static obstacles (may overlap each other)
    n0 = p.n
    em = Emitter(sizes, 2500.0, (1.0, 0.8, 0.5), (0.0, 0.0, 0.25), rate=1e4, every=0.01, seed=1)
    em.act(sim)  # starts the clock
    sim.t = 0.05
    em.act(sim)
    new = slice(n0, p.n)
    assert p.n > n0
    x, r = p.x[: p.n], p.radius[: p.n]
    d = np.sqrt(((x[new, None] - x[None]) ** 2).sum(-1)) - (r[new, None] + r[None])
    d[np.arange(p.n - n0), np.arange(n0, p.n)] = np.inf
    assert d.min() > 0
    assert np.all(np.abs(x[new]) <= np.array([0.5, 0.4, 0.5]) - 0.05 + [0, 0, 0.25] + 1e-12)


def test_emitter_moves_and_bad_rate():
    em = Emitter(SizeDistribution((0.1,), (1.0,)), 2500.0, (0.5, 0.5, 0.5), (0, 0, 1))
    em.set_x(2.0)
    assert em.centre[0] == 2.0
    with pytest.raises(ValueError):
        em.set_rate(-1.0)


def test_outlet_captures_moves_and_removes():
    sim = _fake_sim()
    p = sim.particles
    p.add([[0.0, 0, 0.5], [0.2, 0, -0.01], [3.0, 0, -0.5], [-0.1, 0, 0.2]], 0.05, 2500.0)
    out = Outlet(0.0, -0.5, 0.0, 1.0, velocity=0.5, every_steps=1)
    out.act(sim)
    fl = p.flags[: p.n]
    assert fl[1] & OUTLET and fl[1] & KINEMATIC
    assert not fl[0] & OUTLET and not fl[2] & OUTLET  # outside the opening in x
    assert np.allclose(p.v[1], (0, 0, -0.5))
    n0 = p.n
    # move everything down 0.6 m
    p.x[: p.n, 2] -= 0.6
    sim.t = 1.0
    out.act(sim)  # captures 0 and 3, and removes the old outlet particle 1 (now at -0.61)
    assert p.n == n0 - 1 and out.count_out == 1
    assert set(out.exit_times) == {1} and out.exit_times[1] == 1.0
    assert out.mass_out == pytest.approx(2500 * 4 / 3 * np.pi * 0.05**3)
    out.set_velocity(0.0)
    out.act(sim)
    rows = np.flatnonzero(p.flags[: p.n] & OUTLET)
    assert np.allclose(p.v[rows], 0.0)


def test_pile_geometry_consistent():
    spec = load_scene_spec("pile", scale=0.3)
    w = pile_walls(spec)
    rng = np.random.default_rng(0)
    g = spec.grid()
    x = rng.uniform(np.array(g.origin) - [0, 0, 0.5], np.array(g.origin) + g.extent, size=(20000, 3))
    r = np.full(len(x), 0.05)
    ins = inside_hopper(spec, x, r)
    gap = distance_to_walls(w, x, r)
    assert ins.sum() > 1000
    assert np.all(gap[ins] >= -1e-9)  # every point declared inside is clear of every wall
    # the sidewalls meet the outlet edges and the plateau
    assert np.isclose(w.point[2][2] * 2, spec.hopper_height)


def test_blade_geometry():
    spec = load_scene_spec("blade")
    edge, joint, top = blade_profile(spec)
    t1, t2 = joint - edge, top - joint
    ang = np.degrees(np.arccos(t1 @ t2 / np.linalg.norm(t1) / np.linalg.norm(t2)))
    assert ang == pytest.approx(35.0)
    bodies, walls = blade_bodies_and_walls(spec, np.array([1.0, 0.0, 0.6]))
    assert bodies.names == ["blade"] and bodies.mass[0] == spec.blade_mass
    plates = [i for i in range(walls.count) if walls.body[i] == 0]
    assert len(plates) == 2 and np.allclose(walls.half_v[plates], 0.8)
    assert not walls.one_sided[plates].any()


def test_piecewise_velocity():
    pv = PiecewiseVelocity([(1.0, 1.0, -0.25), (2.0, 1.0, 0.0), (1.0, 0.0, 0.5)])
    assert pv.velocity(0.5) == (1.0, -0.25) and pv.velocity(2.0) == (1.0, 0.0) and pv.velocity(5.0) == (0.0, 0.0)
    assert pv.displacement(4.0) == pytest.approx((3.0, 0.25))
    assert pv.duration == 4.0


def test_profile_velocity_follows_a_blade_profile():
    from granrom.core.profiles import Profile, phases_profile
    from granrom.core.scene.spec import load_scene_spec
    from granrom.core.scene.trajectory import ProfileVelocity, trajectory_velocity

    spec = load_scene_spec("blade", scale=0.25)
    std = trajectory_velocity("standard", spec)
    prof = trajectory_velocity(phases_profile(spec.trajectory_phases(), "p"), spec)
    assert isinstance(prof, ProfileVelocity)
    for t in (0.0, 0.5, 1.0, 1.5, 2.3, 3.3, 3.8, -1.0):
        assert prof.velocity(t) == pytest.approx(std.velocity(t))
    lin = ProfileVelocity(Profile("l", [0.0, 1.0], {"blade_velocity": [0.0, 1.0]}), t0=2.0)
    assert lin.velocity(2.5) == pytest.approx((0.5, 0.0)) and lin.velocity(1.0) == (0.0, 0.0)
    with pytest.raises(ValueError, match="blade_velocity"):
        ProfileVelocity(Profile("x", [0.0], {"outlet_velocity": [1.0]}))
