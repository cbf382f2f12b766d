"""Exact restarts: N steps, save_state, load_state into a new Simulation, restore, M steps
follows the uninterrupted N + M step run to round-off (here: bit for bit)."""
import h5py
import numpy as np
import pytest

from granrom.core.dem.restart import restore
from granrom.core.dem.simulation import Simulation
from granrom.core.dem.sleeping import SleepPolicy
from granrom.core.dem.snapshot import load_state, save_state
from granrom.core.dem.state import KinematicBodies, Material, Particles, Walls

N_STEPS, M_STEPS = 300, 300
PLATE = np.array([-0.25, 0.0, 0.12])


def _walls(with_body: bool) -> Walls:
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0), friction=0.5, rolling_friction=0.1)
    w.add("x0", (-0.3, 0, 0), (0, 1, 0), (0, 0, 1))
    w.add("x1", (0.3, 0, 0), (0, 0, 1), (0, 1, 0))
    w.add("y0", (0, -0.15, 0), (0, 0, 1), (1, 0, 0), friction=0.0)
    w.add("y1", (0, 0.15, 0), (1, 0, 0), (0, 0, 1), friction=0.0)
    if with_body:
        w.add("plate", PLATE, (0, 0, 1), (0, 1, 0), 0.1, 0.14, one_sided=False, body=0, body_position=PLATE)
    return w


def _scene(with_body: bool):
    """144 polydisperse spheres (r 25-32 mm) on a jittered lattice in a box, random velocities
    0.3 m/s: contacts everywhere within a few steps; optionally a plate pushed at 0.4 m/s."""
    rng = np.random.default_rng(1)
    g = np.stack(np.meshgrid(np.linspace(-0.25, 0.25, 9), np.linspace(-0.1, 0.1, 4), np.arange(4) * 0.062 + 0.032,
                             indexing="ij"), -1).reshape(-1, 3)
    p = Particles.from_arrays(g + rng.normal(0, 0.004, g.shape), rng.choice([0.025, 0.03, 0.032], len(g)), 2500.0)
    p.v[: p.n] = rng.normal(0, 0.3, (p.n, 3))
    b = None
    if with_body:
        b = KinematicBodies()
        b.add("blade", PLATE, 50.0, velocity=(0.4, 0, 0))
    return p, b


def _sim(p, b, with_body: bool, threads: int) -> Simulation:
    # the body case runs step by step from Python with sleeping; the other one through the fused kernel
    sleep = SleepPolicy(v_sleep=0.3, a_sleep=1e3, t_sleep=0.004, v_wake=0.6, every=5) if with_body else None
    return Simulation(p, Material(), _walls(with_body), b, threads=threads, sort_every=3, sleeping=sleep)


def _by_id(sim: Simulation, name: str) -> np.ndarray:
    p = sim.particles
    return getattr(p, name)[: p.n][np.argsort(p.ids[: p.n])]


@pytest.mark.parametrize("with_body,threads,add_before_save", [(False, 2, False), (True, 1, True)])
def test_restart_follows_the_uninterrupted_run(tmp_path, with_body, threads, add_before_save):
    extra = np.array([[0.2, 0.1, 0.4]])
    ref = _sim(*_scene(with_body), with_body, threads)
    ref.step(N_STEPS)
    if add_before_save:  # lists stale at the save: the restart rebuilds them as the original does
        ref.particles.add(extra, 0.03, 2500.0)
    ref.step(M_STEPS)

    run = _sim(*_scene(with_body), with_body, threads)
    run.step(N_STEPS)
    if add_before_save:
        run.particles.add(extra, 0.03, 2500.0)
    save_state(run, tmp_path / "state.h5")
    p, bodies, info = load_state(tmp_path / "state.h5")
    assert info["restart"] is not None and info["restart"].nlist is not None
    new = _sim(p, bodies if with_body else None, with_body, threads)
    restore(new, info)
    assert new.step_count == N_STEPS and new.t == run.t
    new.step(M_STEPS)

    assert ref.n_contacts[0] > 5 and ref.nlist.builds > 5
    if with_body:
        assert new.sleeping.n_sleeping == ref.sleeping.n_sleeping
        np.testing.assert_array_equal(new.bodies.position, ref.bodies.position)
        np.testing.assert_array_equal(new.bodies.reaction, ref.bodies.reaction)
    assert new.t == ref.t and new.step_count == ref.step_count
    scale = np.abs(_by_id(ref, "x")).max()
    dev = {k: np.abs(_by_id(new, k) - _by_id(ref, k)).max() for k in ("x", "v", "w")}
    print(f"restart deviation after {N_STEPS}+{M_STEPS} steps: {dev} (positions up to {scale:.2f} m)")
    assert dev["x"] <= 1e-12 * scale
    assert dev["v"] <= 1e-12 and dev["w"] <= 1e-10

    # the same restart without the history drifts visibly: the check above has teeth
    p, bodies, info = load_state(tmp_path / "state.h5")
    bare = _sim(p, bodies if with_body else None, with_body, threads)
    restore(bare, info, history=False)
    bare.step(M_STEPS)
    assert np.abs(_by_id(bare, "x") - _by_id(ref, "x")).max() > 1e-9


def test_state_files_without_restart_data_still_load(tmp_path):
    sim = _sim(*_scene(False), False, 1)
    sim.step(20)
    save_state(sim, tmp_path / "old.h5", scene="test")
    with h5py.File(tmp_path / "old.h5", "a") as f:  # the layout before exact restarts
        del f["restart"]
    p, _, info = load_state(tmp_path / "old.h5")
    assert info["restart"] is None and info["scene"] == "test"
    np.testing.assert_allclose(p.inertia[: p.n], 0.4 * p.mass[: p.n] * p.radius[: p.n] ** 2)
    new = _sim(p, None, False, 1)
    restore(new, info)  # clock only: the springs start from zero
    assert new.step_count == 20 and new.t == sim.t
    new.step(5)
    assert new.step_count == 25


def test_restore_refuses_a_history_for_other_walls(tmp_path):
    sim = _sim(*_scene(False), False, 1)
    sim.step(20)
    save_state(sim, tmp_path / "s.h5")
    p, _, info = load_state(tmp_path / "s.h5")
    other = Simulation(p, Material(), Walls(), threads=1)
    with pytest.raises(ValueError, match="refers to walls"):
        restore(other, info)
    restore(other, info, history=False)
    assert other.step_count == 20
