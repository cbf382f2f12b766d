"""What the engine does again after a change of the particle set (issue 14's adaptive pile-fill
profile, session 12): the step limits are evaluated only when the smallest radius (or the
material, or the step settings) changed, and an emptied set is not prepared again at every step
(the emptied hopper at the end of pile-fill-paper spent 121,000 preparations, about 13 s, there)."""
import numpy as np

from granrom.core.dem import simulation as S
from granrom.core.dem.state import Material, Particles, Walls

MAT = Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.5,
               rolling_friction=0.2)


def _sim(n: int = 60, seed: int = 2) -> S.Simulation:
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(0, 2, n), rng.uniform(0, 2, n), rng.uniform(0.2, 3, n)])
    p = Particles.from_arrays(x, rng.uniform(0.05, 0.1, n), MAT.density)
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    return S.Simulation(p, MAT, w, threads=1)


def _count(monkeypatch, name):
    calls = {"n": 0}
    orig = getattr(S, name)

    def counted(*a, **k):
        calls["n"] += 1
        return orig(*a, **k)

    monkeypatch.setattr(S, name, counted)
    return calls


def test_step_limits_are_evaluated_only_when_the_smallest_radius_changes(monkeypatch):
    sim = _sim()
    sim.step(5)
    dt = sim.dt
    calls = _count(monkeypatch, "auto_dt")
    p = sim.particles
    for k in range(6):  # remove and add rows no smaller than the smallest: the step stays
        p.remove(np.arange(p.n) == 0)
        p.add(np.array([[1.0, 1.0, 3.5 + 0.3 * k]]), np.array([0.09]), MAT.density)
        sim.step(3)
    assert calls["n"] == 0 and sim.dt == dt
    p.add(np.array([[0.3, 0.3, 4.5]]), np.array([0.02]), MAT.density)  # a smaller sphere: a smaller step
    sim.step(1)
    assert calls["n"] == 1 and sim.dt < dt
    assert sim.dt == S.auto_dt(0.02, sim.material, sim.params, sim.impact_velocity, sim.dt_safety, sim.coordination)


def test_an_emptied_set_is_not_prepared_at_every_step(monkeypatch):
    sim = _sim()
    sim.step(5)
    sim.particles.remove(np.ones(sim.particles.n, bool))
    calls = {"n": 0}
    orig = S.Simulation._prepare

    def counted(self):
        calls["n"] += 1
        orig(self)

    monkeypatch.setattr(S.Simulation, "_prepare", counted)
    t0 = sim.t
    sim.step(200)
    assert calls["n"] == 0 and abs(sim.t - t0 - 200 * sim.dt) < 1e-12
    sim.particles.add(np.array([[1.0, 1.0, 1.0]]), np.array([0.08]), MAT.density)  # rows again: prepared
    sim.step(2)
    assert calls["n"] == 1 and sim.particles.x[0, 2] < 1.0
