"""The reduced scene (core.rom.scene.ReducedScene): one object for the service and the experiments."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from fakes import FieldPredictor, uniform  # noqa: E402

from granrom.core.rom.adaptive import AdaptivePolicy  # noqa: E402
from granrom.core.rom.scene import ReducedScene  # noqa: E402
from granrom.core.rom.scene_setup import InitialState, blade_edge, empty_state, initial_state  # noqa: E402
from granrom.core.scene.spec import load_scene_spec  # noqa: E402

PILE = load_scene_spec("pile", scale=0.25)


def _down(grid, names=("outlet_velocity",)):
    return FieldPredictor(grid, [uniform(grid, (0.0, 0.0, -1.0))], control_names=names)


@pytest.fixture(scope="module")
def packed():
    return initial_state(PILE, n=200, seed=0)


def test_controls_ranges_and_reset(packed):
    red = ReducedScene(PILE, _down(PILE.grid()), initial=packed)
    assert red.control_names == ("outlet_velocity", "emitter_rate", "emitter_x")
    assert set(red.control_ranges) == set(PILE.all_controls)
    assert red.sim.engine is None and red.outlet is not None and red.emitter is not None
    x0 = red.particles.x[: red.particles.n].copy()
    for _ in range(60):
        red.step(1 / 60, {"outlet_velocity": 0.5})
    assert red.particles.n < 200 and red.status()["exited_count"] == 200 - red.particles.n
    assert set(red.exit_times) and all(t > 0 for t in red.exit_times.values())
    assert packed.particles.n == 200  # the initial state is never stepped
    red.reset()
    assert red.particles.n == 200 and np.array_equal(red.particles.x[:200], x0) and red.sim.t == 0.0


def test_emitter_in_reduced_mode_settles_the_new_particles(packed):
    red = ReducedScene(PILE, _down(PILE.grid()), initial=packed)
    for _ in range(20):
        red.step(1 / 60, {"outlet_velocity": 0.0, "emitter_rate": 150.0, "emitter_x": 0.2})
    st = red.status()
    assert st["emitted_count"] > 0 and red.particles.n == 200 + st["emitted_count"]
    assert red.particles.x[: red.particles.n, 2].max() < PILE.emitter_bottom


def test_adaptive_mode_builds_the_engine_and_counts(packed):
    red = ReducedScene(PILE, _down(PILE.grid()), "adaptive", initial=packed, policy=AdaptivePolicy(surface_depth=0.25))
    assert red.scene is not None and red.sim.split is not None and red.sim.split.adaptive
    f = red.step(1 / 60, {"outlet_velocity": 0.3, "emitter_rate": 0.0, "emitter_x": 0.0})
    st = red.status()
    assert st["engine_dt"] > 0 and f.n_resolved + st["reduced"] + st["in_outlet"] == red.particles.n
    assert red.sim.split.release_stats().keys() == {"moved", "kept_reduced", "max_move"}


def test_mode_switch_continues_the_material(packed):
    red = ReducedScene(PILE, _down(PILE.grid()), initial=packed)
    for _ in range(30):
        red.step(1 / 60, {"outlet_velocity": 0.5})
    ada = ReducedScene(PILE, _down(PILE.grid()), "adaptive", initial=packed)
    ada.continue_from(red)
    assert ada.particles.n == red.particles.n and ada.sim.t == red.sim.t == ada.scene.sim.t
    assert ada.outlet.count_out == red.outlet.count_out
    other = ReducedScene(load_scene_spec("pile", scale=0.5), _down(load_scene_spec("pile", scale=0.5).grid()),
                         initial=empty_state())
    with pytest.raises(ValueError, match="same scene and grid"):
        ada.continue_from(other)


def test_blade_moves_by_the_controls_and_stays_over_the_bed():
    spec = load_scene_spec("blade", scale=0.5)
    init = initial_state(spec, blade_depth=0.1, seed=0)
    assert init.edge is not None and init.edge[2] == pytest.approx(spec.bed_thickness - 0.1)
    pred = FieldPredictor(spec.grid(), [uniform(spec.grid(), (1.0, 0.0, 0.0))], control_names=("blade_velocity",))
    red = ReducedScene(spec, pred, initial=init)
    assert red.control_names == ("blade_velocity", "blade_vertical_velocity")
    x0 = float(red.bodies.position[0, 0])
    for _ in range(30):
        red.step(1 / 60, {"blade_velocity": 1.2, "blade_vertical_velocity": 0.0})
    assert red.status()["blade_position"][0] == pytest.approx(x0 + 0.6)
    red.bodies.position[0, 0] = 0.0
    red.apply_controls({"blade_velocity": -1.0, "blade_vertical_velocity": 0.0})
    assert red.bodies.velocity[0, 0] == 0.0  # not off the bed's start


def test_construction_is_checked(packed):
    g = PILE.grid()
    with pytest.raises(ValueError, match="mode"):
        ReducedScene(PILE, _down(g), "warp", initial=packed)
    with pytest.raises(ValueError, match="engine"):
        ReducedScene(PILE, _down(g), "adaptive", initial=packed, engine=False)
    with pytest.raises(ValueError, match="trajectory"):
        ReducedScene(PILE, _down(g), initial=packed, trajectory="standard")
    assert blade_edge(load_scene_spec("blade"), 0.5, 0.2)[2] == pytest.approx(0.3)
    given = InitialState(packed.particles, "given")
    assert ReducedScene(PILE, _down(g), initial=given).status()["initial"] == "given"


def test_shipped_pile_model_runs_adaptive_at_the_engines_own_step():
    """pile-1 records its campaign's step (1.5e-4 s, an older engine's); the runtime's engine must
    take today's automatic step instead of refusing to start (the adaptive service did)."""
    from pathlib import Path

    from granrom.core.rom.modelfile import load_model
    from granrom.core.rom.predictor import Predictor
    from granrom.core.rom.scene import ReducedScene
    from granrom.core.rom.scene_setup import resolve_scene_spec, settled_state

    models = Path(__file__).resolve().parents[3] / "models"
    m = load_model(models / "pile-1.h5")
    spec, _ = resolve_scene_spec(m)
    assert spec.dt is None and spec.scale == 0.25
    red = ReducedScene(spec, Predictor(m), "adaptive", initial=settled_state(spec, state=models / "states" / "pile-1.h5"))
    red.step(0.05, {"outlet_velocity": 0.2, "emitter_rate": 0.0, "emitter_x": 0.0})
    assert red.scene.sim.dt < 1.5e-4 and red.scene.sim.particles.n > 1000


def test_outlet_boundary_default_on_for_the_pile_grid_and_off_for_another(packed):
    from granrom.core.grid import GridSpec

    assert ReducedScene(PILE, _down(PILE.grid()), initial=packed).outlet_boundary
    assert not ReducedScene(PILE, _down(PILE.grid()), initial=packed, outlet_boundary=False).outlet_boundary
    g = PILE.grid()
    lifted = GridSpec(origin=(g.origin[0], g.origin[1], 0.1), extent=g.extent, shape=g.shape)
    red = ReducedScene(PILE, _down(lifted), initial=packed, grid=lifted)  # the default: off, no error
    assert not red.outlet_boundary
    red.step(1 / 60, {"outlet_velocity": 0.5})
    with pytest.raises(ValueError, match="bottom face"):
        ReducedScene(PILE, _down(lifted), initial=packed, grid=lifted, outlet_boundary=True)
