"""The scenes running on the DEM engine (small scale): geometry sanity, emitter and outlet,
particle bookkeeping, the Beverloo check of `granrom simulate pile`, and blade forces."""
import argparse
import json

import numpy as np
import pytest

from granrom.core.dem.state import OUTLET
from granrom.core.scene.geometry import distance_to_walls
from granrom.core.scene.blade_bed import blade_bed
from granrom.core.scene.statefile import load_state
from granrom.core.scene.pile_state import pile_state
from granrom.core.scene.scene import build_blade, build_pile, build_scene
from granrom.core.scene.spec import load_scene_spec, spec_to_json

pytestmark = pytest.mark.slow  # resolved DEM of the filled pile and the settled bed

PILE = dict(scale=0.2, emitter_z=9.5)  # 1.2 m outlet, 0.9 m deep, 4 m plateau; ~500 particles
PILE_FILL = dict(fill_mass=1500.0, rate=250.0, settle_time=1.0)
BLADE = dict(scale=0.25, bed_thickness=0.3, bed_front_margin=0.6)  # 0.4 m blade, ~680 particles


@pytest.fixture(scope="module")
def pile_spec():
    return load_scene_spec("pile", **PILE)


@pytest.fixture(scope="module")
def pile_path(pile_spec):
    return pile_state(pile_spec, seed=0, **PILE_FILL)


@pytest.fixture(scope="module")
def blade_spec():
    return load_scene_spec("blade", **BLADE)


@pytest.fixture(scope="module")
def bed(blade_spec):
    return blade_bed(blade_spec, seed=0)


def _static_walls(walls):
    from granrom.core.dem.state import Walls

    keep = [i for i in range(walls.count) if walls.body[i] < 0]
    w = Walls()
    for i in keep:
        w.add(walls.names[i], walls.point[i], walls.axis_u[i], walls.axis_v[i], walls.half_u[i], walls.half_v[i],
              one_sided=bool(walls.one_sided[i]))
    return w


def test_filled_pile_inside_walls_and_conserved(pile_spec, pile_path):
    p, _, extra = load_state(pile_path)
    scene = build_scene(pile_spec, state=pile_path)
    gap = distance_to_walls(scene.sim.walls, p.x[: p.n], p.radius[: p.n])
    assert gap.min() > -0.1 * p.radius[: p.n].min()  # at most a contact overlap, never inside
    # nothing lost while filling with the outlet closed
    assert p.n == extra["count_inserted"] and extra["count_out"] == 0
    assert extra["mass_inserted"] == pytest.approx(PILE_FILL["fill_mass"], rel=0.02)
    assert np.median(np.linalg.norm(p.v[: p.n], axis=1)) < 0.05  # settled (a few surface particles may still roll)


def test_emitter_rate_in_dem_and_count_conserved(pile_spec):
    scene = build_pile(pile_spec, seed=1)
    scene.set_controls({"emitter_rate": 200.0, "emitter_x": 0.3, "outlet_velocity": 0.2})
    sim = scene.sim
    for _ in range(5):
        sim.run(0.2)
        assert sim.particles.n + scene.outlet.count_out == scene.emitter.count_inserted
    assert scene.emitter.mass_inserted / sim.t == pytest.approx(200.0, rel=0.05)
    x = sim.particles.x[: sim.particles.n]
    assert np.all(np.isfinite(x))
    with pytest.raises(ValueError, match="unknown control"):
        scene.set_controls({"outlet_speed": 1.0})
    with pytest.raises(ValueError, match="emitter_x"):
        scene.set_controls({"emitter_x": 100.0})


def test_simulate_pile_discharge_constant_rate_and_exit_times(pile_spec, pile_path, tmp_path):
    from granrom.core.dem.snapshot import count_snapshots
    from granrom.core.scene.commands import run_simulate

    spec_file = tmp_path / "pile.json"
    spec_file.write_text(spec_to_json(pile_spec))
    args = argparse.Namespace(scene="pile", spec=str(spec_file), scale=None, duration=6.0, out=str(tmp_path / "run.h5"),
                              snapshot_every=0.5, seed=0, control=["outlet_velocity=0.15"], initial=str(pile_path),
                              depth=None, json=str(tmp_path / "s.json"), no_progress=True)
    s = run_simulate(args)
    assert json.loads((tmp_path / "s.json").read_text())["exited"] == s["exited"]
    assert count_snapshots(tmp_path / "run.h5") in (12, 13)  # t = 0, 0.5, ... 6 s
    d = s["discharge"]
    assert d is not None and d["constant"], d
    assert d["cv"] < 0.2
    # rate set by the outlet (a piston at j), well below free gravity flow
    assert 0.5 * d["piston_kg_s"] < d["mean_kg_s"] < 1.2 * d["piston_kg_s"]
    assert s["particles_end"] + s["exited"] == s["particles_start"]


def test_outlet_exit_times(pile_spec, pile_path):
    scene = build_scene(pile_spec, state=pile_path)
    p = scene.sim.particles
    ids0 = set(p.ids[: p.n].tolist())
    scene.set_controls({"outlet_velocity": 0.5})
    scene.sim.run(1.5)
    et = scene.exit_times
    assert len(et) == scene.outlet.count_out > 20
    assert set(et) <= ids0 and not set(et) & set(p.ids[: p.n].tolist())
    t = np.array(list(et.values()))
    assert t.min() > 0 and t.max() <= scene.sim.t + 1e-9
    fl = p.flags[: p.n]
    kin = (fl & OUTLET) != 0
    assert np.allclose(p.v[: p.n][kin], (0, 0, -0.5))
    assert np.all(p.x[: p.n][~kin, 2] > -0.05)  # only outlet particles below the outlet plane


def test_blade_bed_inside_box(blade_spec, bed):
    p, surface = bed
    assert 0.25 < surface <= blade_spec.bed_thickness + 1e-9
    scene = build_blade(blade_spec, particles=p, bed_surface=surface, trajectory=None)
    gap = distance_to_walls(_static_walls(scene.sim.walls), p.x[: p.n], p.radius[: p.n])
    assert gap.min() > -0.1 * p.radius[: p.n].min()


def _mean_reaction(blade_spec, bed, depth, duration, avg):
    from granrom.core.dem.state import Particles

    src, surface = bed
    p = Particles.empty(src.n)
    p.copy_from(src)  # the scene moves its particles: every case starts from the settled bed
    scene = build_blade(blade_spec, particles=p, bed_surface=surface, trajectory=None)
    scene.place_blade(0.8, depth)
    scene.set_controls({"blade_velocity": 1.0})
    sim = scene.sim
    sim.run(duration - avg)
    f = []
    while sim.t < duration - 1e-9:
        sim.step(20)
        f.append(scene.forces())
    return np.mean(f, axis=0), scene


def test_blade_reaction_above_bed_is_its_weight(blade_spec, bed):
    f, scene = _mean_reaction(blade_spec, bed, depth=-0.3, duration=0.15, avg=0.1)
    w = blade_spec.blade_mass * 9.81
    assert f[2] == pytest.approx(w, rel=1e-6)
    assert abs(f[0]) < 1e-6 * w and abs(f[1]) < 1e-6 * w
    assert scene.body_position()[0] == pytest.approx(0.8 + scene.sim.t, abs=1e-9)  # moved at 1 m/s


def test_blade_push_resistance_grows_with_depth(blade_spec, bed):
    fx = {}
    for depth in (0.05, 0.15):
        f, _ = _mean_reaction(blade_spec, bed, depth=depth, duration=0.6, avg=0.3)
        fx[depth] = f[0]
    assert fx[0.05] > 0
    assert fx[0.15] > 1.5 * fx[0.05], fx


def test_simulate_blade_standard_trajectory(blade_spec, bed, tmp_path):
    from granrom.core.dem.snapshot import read_snapshots
    from granrom.core.scene.commands import run_simulate

    spec_file = tmp_path / "blade.json"
    spec_file.write_text(spec_to_json(blade_spec))
    args = argparse.Namespace(scene="blade", spec=str(spec_file), scale=None, duration=0.3, out=str(tmp_path / "b.h5"),
                              snapshot_every=0.1, seed=0, control=[], initial=None, depth=None, json=None,
                              no_progress=True)
    s = run_simulate(args)
    f = s["force"]
    # lowering at 0.25 m/s from 0.1 m above the surface: no contact in the first 0.3 s
    assert np.allclose(f["fz"], blade_spec.blade_mass * 9.81, rtol=1e-6)
    assert np.allclose(f["depth"][-1], -0.1 + 0.25 * 0.3, atol=2e-3)
    snaps = list(read_snapshots(tmp_path / "b.h5"))
    assert len(snaps) in (3, 4)
    assert snaps[-1].controls["blade_velocity"] == 1.0 and snaps[-1].controls["blade_vertical_velocity"] == -0.25


def test_scene_state_round_trip(blade_spec, bed, tmp_path):
    p, surface = bed
    scene = build_blade(blade_spec, particles=p, bed_surface=surface, trajectory=None)
    scene.sim.step(5)
    path = scene.save_state(tmp_path / "s.h5", note="x")
    again = build_scene(blade_spec, state=path, trajectory=None)
    q = again.sim.particles
    assert q.n == scene.sim.particles.n and again.bed_surface == pytest.approx(surface)
    assert np.array_equal(np.sort(q.ids[: q.n]), np.sort(scene.sim.particles.ids[: q.n]))
    assert again.sim.t == pytest.approx(scene.sim.t)
