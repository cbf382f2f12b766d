"""Fused runs of steps between operation triggers (the pile's emitter and outlet): the same
trajectory as every step driven from Python, and the operations act at the same steps."""
from pathlib import Path

import numpy as np
import pytest

from granrom.core.dem.operations import Always, Callback, EveryTime, Periodic, steps_until
from granrom.core.scene.scene import build_scene
from granrom.core.scene.spec import load_scene_spec

STATE = Path(__file__).resolve().parents[3] / "models" / "states" / "pile-1.h5"


class _Sim:
    def __init__(self, step_count=0, t=0.0, dt=0.1):
        self.step_count, self.t, self.dt = step_count, t, dt


def test_steps_until_is_a_lower_bound_on_the_next_firing():
    for n, phase in ((1, 0), (5, 0), (5, 3), (7, 6)):
        trig = Periodic(n, phase)
        for s in range(20):
            first = next(j for j in range(1, 3 * n) if trig(_Sim(step_count=s + j)))
            assert trig.steps_until(_Sim(step_count=s)) == first
    et = EveryTime(0.35)
    sim = _Sim(t=0.0, dt=0.1)
    et(sim)  # fires at t = 0, next at 0.35 (reached after 4 steps)
    assert 1 <= et.steps_until(sim) <= 3
    assert steps_until([Callback(lambda s: None, Always())], sim) == 1
    assert steps_until([Callback(lambda s: None, lambda s: False)], sim) == 1   # a plain callable
    assert steps_until([Callback(lambda s: None, 5), Callback(lambda s: None, 3)], _Sim()) == 3


@pytest.mark.skipif(not STATE.exists(), reason="needs the shipped pile state")
def test_pile_with_emitter_and_outlet_fused_equals_python_driven():
    runs = []
    for fused in (True, False):
        sc = build_scene(load_scene_spec("pile", scale=0.25), state=str(STATE), seed=1)
        sc.set_controls({"outlet_velocity": 0.4, "emitter_rate": 0.5 * sc.spec.emitter_rate_max_eff, "emitter_x": 0.0})
        sim = sc.sim
        sim.fused_steps = fused
        acted = []
        sim.add_operation(Callback(lambda s: acted.append(s.step_count), 7))
        sim.step(1200)
        p = sim.particles
        order = np.argsort(p.ids[:p.n])
        runs.append((sim, acted, p.ids[:p.n][order].copy(), p.x[:p.n][order].copy(), p.v[:p.n][order].copy()))
    (a, acted_a, ids_a, xa, va), (b, acted_b, ids_b, xb, vb) = runs
    assert a.timers["fused_steps"] > 0 and b.timers["fused_steps"] == 0
    assert acted_a == acted_b == list(range(7, 1201, 7))
    assert a.step_count == b.step_count and a.t == b.t
    assert np.array_equal(ids_a, ids_b) and np.array_equal(xa, xb) and np.array_equal(va, vb)


def _blade_run(fused: bool, trajectory, steps: int, chunk: int, extra_every: int | None = None):
    from granrom.core.dem.operations import Callback

    sc = build_scene(load_scene_spec("blade", scale=0.25), seed=0, trajectory=trajectory)
    sim = sc.sim
    sim.fused_steps = fused
    acted = []
    if extra_every:
        sim.add_operation(Callback(lambda s: acted.append(s.step_count), extra_every))
    forces = []
    for _ in range(steps // chunk):
        sim.step(chunk)
        forces.append((sim.bodies.reaction.copy(), sim.bodies.contact_force.copy(), sim.bodies.velocity.copy()))
    p = sim.particles
    order = np.argsort(p.ids[:p.n])
    return dict(sim=sim, acted=acted, forces=forces, x=p.x[:p.n][order].copy(), v=p.v[:p.n][order].copy(),
                flags=p.flags[:p.n][order].copy(), body=sim.bodies.position.copy(),
                walls=sim.walls.point.copy(), sleeping=sim.sleeping.n_sleeping)


@pytest.mark.skipif(__import__("numba").config.DISABLE_JIT, reason="thousands of DEM steps: JIT only")
@pytest.mark.parametrize("trajectory", ["standard", "heldout"])
def test_blade_with_body_driver_and_sleeping_fused_equals_python_driven(trajectory):
    """The blade scene (a kinematic body driven every step, body walls, sleeping) in fused runs
    (:func:`granrom.core.dem.kernels.fused.run_steps_bodies`) is bit for bit the Python-driven
    run: particles, flags (sleep), the body, its walls, reaction and contact force after every
    call, the sleep count, and an extra operation acts at the same steps."""
    from granrom.core.profiles.heldout import heldout_profiles

    traj = "standard" if trajectory == "standard" else heldout_profiles("blade", 1, seed=0, scale=0.25)[0]
    a = _blade_run(True, traj, 1500, 150, extra_every=40)
    b = _blade_run(False, traj, 1500, 150, extra_every=40)
    assert a["sim"].timers["fused_steps"] > 0 and b["sim"].timers["fused_steps"] == 0
    assert a["acted"] == b["acted"] == list(range(40, 1501, 40))
    assert a["sim"].step_count == b["sim"].step_count == 1500 and a["sim"].t == b["sim"].t
    for k in ("x", "v", "flags", "body", "walls"):
        assert np.array_equal(a[k], b[k]), k
    assert a["sleeping"] == b["sleeping"]
    for fa, fb in zip(a["forces"], b["forces"]):
        for u, w in zip(fa, fb):
            assert np.array_equal(u, w)
    sa, sb = a["sim"].body_force_sums(), b["sim"].body_force_sums()
    assert sa[2] == sb[2] == 1500 and np.array_equal(sa[0], sb[0]) and np.array_equal(sa[1], sb[1])
    a["sim"].reset_body_force_sums()
    a["sim"].step(3)
    r, c, k = a["sim"].body_force_sums()
    assert k == 3 and np.all(np.isfinite(r)) and np.any(r != 0.0)


def test_velocity_tables_are_the_drivers_own_values():
    """The fused path sets the body velocities from a table; it holds exactly what the driver's
    per-step evaluation gives (phases and a sampled profile, inside, at and beyond the ends)."""
    from granrom.core.profiles.heldout import heldout_profiles
    from granrom.core.scene.trajectory import PiecewiseVelocity, ProfileVelocity, VelocityDriver

    prof = heldout_profiles("blade", 1, seed=3, scale=0.25)[0]
    for pv in (PiecewiseVelocity([(0.5, 1.0, -0.2), (0.0, 3.0, 3.0), (1.0, 0.5, 0.0)], t0=0.25),
               ProfileVelocity(prof, t0=0.1)):
        times = np.concatenate([np.linspace(-0.1, 2.0 + pv.duration, 997), [0.25, 0.75, 1.75, 0.1]])
        tab = VelocityDriver(pv).velocity_table(times)
        want = np.array([[pv.velocity(float(t))[0], 0.0, pv.velocity(float(t))[1]] for t in times])
        assert np.array_equal(tab, want)
    assert VelocityDriver(PiecewiseVelocity([(1.0, 1.0, 0.0)]), every_steps=2).velocity_table(np.zeros(3)) is None
