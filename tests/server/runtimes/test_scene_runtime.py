"""The scene runtime: the real pile and blade geometry in reduced and adaptive mode."""
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest

from granrom.core.dem.state import OUTLET

from granrom.core.scene.geometry import distance_to_walls, inside_hopper, pile_walls
from granrom.core.scene.spec import load_scene_spec
from granrom.server.runtimes.scene import SceneRuntime, spec_for


@dataclass
class DownModel:
    """A model stand-in on the scale-0.25 pile grid whose field is (0, 0, -j) everywhere."""

    grid: object
    control_names: tuple = ("outlet_velocity",)
    force_names: tuple = ()
    provenance: dict = field(default_factory=dict)


class DownPredictor:
    def __init__(self, model):
        self.model = model
        self.control_names = list(model.control_names)

    def predict(self, occ, J):
        v = np.zeros((self.model.grid.n_voxels, 3))
        v[:, 2] = -float(J[0])
        return SimpleNamespace(velocity=v, force=None, extrapolating=False)


@pytest.fixture
def pile_rt():
    spec = load_scene_spec("pile", scale=0.25)
    m = DownModel(grid=spec.grid())
    return SceneRuntime(m, DownPredictor(m), SimpleNamespace(scene="pile", scene_scale=0.25), n_particles=300)


def test_pile_zero_outlet_nothing_moves(pile_rt):
    x0 = pile_rt.particles.x[: pile_rt.particles.n].copy()
    for _ in range(30):
        out = pile_rt.step(1 / 60, {"outlet_velocity": 0.0}, None)
    assert pile_rt.particles.n == 300
    assert np.array_equal(pile_rt.particles.x[:300], x0)
    assert out.n_reduced == 300 and pile_rt.status()["exited_mass"] == 0.0


def test_surface_refresh_never_shares_a_tick_with_coarse_graining(pile_rt):
    """Both are passes over all particles: a refresh due on a coarse-graining tick waits one tick,
    never more, and the surface still follows the particles."""
    rt = pile_rt
    refreshed, cg_ticks = [], []
    cg0 = rt.sim.stats.coarse_grains
    for k in range(120):
        before = rt._surface_step
        rt.step(1 / 60, {"outlet_velocity": 0.5}, None)
        if rt.sim.stats.coarse_grains != cg0:
            cg_ticks.append(k)
            cg0 = rt.sim.stats.coarse_grains
        if rt._surface_step != before or k == 0:
            refreshed.append(k)
    assert len(cg_ticks) >= 10 and len(refreshed) >= 15
    assert not (set(refreshed[1:]) & set(cg_ticks))
    gaps = np.diff(refreshed)
    assert gaps.min() >= rt.SURFACE_EVERY and gaps.max() <= rt.SURFACE_EVERY + 1
    assert np.array_equal(rt.step(1 / 60, {"outlet_velocity": 0.5}, None).surface, rt._surface)


def test_pile_leaves_only_through_the_outlet_and_reset(pile_rt):
    rt, spec = pile_rt, pile_rt.spec
    walls = pile_walls(spec)
    ids0 = set(rt.particles.ids[:300].tolist())
    x0 = rt.particles.x[:300].copy()
    for _ in range(240):
        out = rt.step(1 / 60, {"outlet_velocity": 0.5}, None)
        p = rt.particles
        q = (p.flags[: p.n] & OUTLET) != 0
        x = p.x[: p.n]
        assert distance_to_walls(walls, x[~q], p.radius[: p.n][~q]).min() >= -1e-6  # no wall passed
        assert ((x[~q, 2] >= 0) | (np.abs(x[~q, 0]) <= 0.5 * spec.outlet_width_eff)).all()  # below: only the slot
        assert (np.abs(x[q, 0]) <= 0.5 * spec.outlet_width_eff).all() and (x[q, 2] <= 0.05).all()
    p = rt.particles
    st = rt.status()
    assert st["exited_count"] > 0 and st["exited_count"] == 300 - p.n
    assert st["exited_mass"] > 0
    gone = ids0 - set(p.ids[: p.n].tolist())
    assert gone == set(rt.exit_times)
    assert all(t > 0 for t in rt.exit_times.values())
    assert np.isfinite(out.velocity).all() and out.density.shape == (spec.grid().n_voxels,)
    rt.reset()
    assert rt.particles.n == 300 and np.array_equal(rt.particles.x[:300], x0)
    assert rt.status()["exited_count"] == 0


def test_pile_emitter_in_reduced_mode_places_particles_on_the_surface(pile_rt):
    rt = pile_rt
    for _ in range(30):
        rt.step(1 / 60, {"outlet_velocity": 0.0, "emitter_rate": 200.0, "emitter_x": 0.0}, None)
    st = rt.status()
    assert st["emitted_count"] > 0 and rt.particles.n == 300 + st["emitted_count"]
    p = rt.particles
    assert inside_hopper(rt.spec, p.x[: p.n], p.radius[: p.n] * 0.999).all()
    assert p.x[: p.n, 2].max() < rt.spec.emitter_bottom  # not left hovering in the box


def test_adaptive_mode_steps_and_reports_counts():
    spec = load_scene_spec("pile", scale=0.25)
    m = DownModel(grid=spec.grid())
    rt = SceneRuntime(m, DownPredictor(m), SimpleNamespace(scene="pile", scene_scale=0.25), mode="adaptive",
                      n_particles=150)
    for _ in range(2):
        out = rt.step(1 / 60, {"outlet_velocity": 0.3}, None)
    st = rt.status()
    assert st["mode"] == "adaptive" and st["engine_dt"] > 0
    assert out.n_resolved + out.n_reduced + st["in_outlet"] == rt.particles.n
    assert out.n_resolved > 0  # the loose packed heap near the surface is resolved
    assert np.isfinite(rt.particles.x[: rt.particles.n]).all()


def test_blade_grid_follows_the_blade(tmp_path):
    from granrom.server.service import load_predictor
    from granrom.server.testing import make_test_model

    model, pred = load_predictor(make_test_model(tmp_path / "blade.h5", "blade"))
    spec, src = spec_for(model, SimpleNamespace(scene="blade", scene_scale=None))
    assert spec.scene == "blade" and "matched" in src
    rt = SceneRuntime(model, pred, SimpleNamespace(scene="blade", scene_scale=None, blade_depth=0.1))
    assert "blade_vertical_velocity" in rt.control_names
    o0 = rt.step(1 / 60, {"blade_velocity": 0.0}, None).grid_origin.copy()
    for _ in range(30):
        out = rt.step(1 / 60, {"blade_velocity": 1.2, "blade_vertical_velocity": 0.3}, None)
    assert out.grid_origin[0] - o0[0] == pytest.approx(1.2 * 30 / 60, abs=1e-6)
    assert out.grid_origin[2] - o0[2] == pytest.approx(0.3 * 30 / 60, abs=1e-6)
    assert out.blade_force is not None and out.blade_force.shape == (3,)
    pos = rt.status()["blade_position"]
    assert pos[0] == pytest.approx(spec.start_x + 0.6, abs=1e-6)
    rt.reset()
    assert rt.status()["blade_position"][0] == pytest.approx(spec.start_x)


def test_service_lockstep_publishes_scene_outputs(tmp_path, model_files):
    from granrom.server.testing import ServiceHarness

    with ServiceHarness(tmp_path, lockstep=True, scene="blade", model=model_files["blade"], mode="reduced") as h:
        h.zc.send_control({"blade_velocity": 0.5}, seq=1)
        h.drain()
        h.step(3)
        for key in ("out/velocity", "out/density", "out/surface", "out/blade_force"):
            f = h.zc.wait_for(key.removeprefix("out/"), lambda f: f.tick == 3, history=True)
            assert np.isfinite(f.data).all()
        st = h.client.get("/status").json()
        assert st["mode"] == "reduced" and st["particles"]["reduced"] > 1000
