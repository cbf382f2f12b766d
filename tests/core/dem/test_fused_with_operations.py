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
