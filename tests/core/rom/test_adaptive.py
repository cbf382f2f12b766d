"""Adaptive reduced DEM (paper 3.5) with the resolved engine: the A/B split and its coupling."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from fakes import FieldPredictor, uniform  # noqa: E402

from granrom.core.dem.simulation import Simulation  # noqa: E402
from granrom.core.dem.state import KINEMATIC, REDUCED, Material, Particles, Walls  # noqa: E402
from granrom.core.grid import GridSpec  # noqa: E402
from granrom.core.rom.adaptive import AdaptivePolicy  # noqa: E402
from granrom.core.rom.reduced import ReducedSimulation  # noqa: E402

R = 0.05
G = GridSpec((0.0, 0.0, 0.0), (0.8, 0.3, 0.8), (4, 2, 4))
MAT = Material(youngs_modulus=1e6, restitution=0.1)
J0 = {"outlet_velocity": 0.0}


def box_walls():
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    w.add("left", (0, 0, 0), (0, 1, 0), (0, 0, 1))
    w.add("right", (0.8, 0, 0), (0, 0, 1), (0, 1, 0))
    w.add("front", (0, 0, 0), (0, 0, 1), (1, 0, 0))
    w.add("back", (0, 0.3, 0), (1, 0, 0), (0, 0, 1))
    return w


def stacked_bed(layers=3, extra=()):
    """A simple cubic stack of touching spheres at rest on the floor (an equilibrium)."""
    xs = [[R + 2 * R * i, R + 2 * R * j, R + 2 * R * k] for k in range(layers) for i in range(8) for j in range(3)]
    xs += list(extra)
    return Particles.from_arrays(np.array(xs, dtype=float), np.full(len(xs), R), 2500.0)


def make(p, field=(0.0, 0.0, 0.0), policy=None, grid=G):
    sim = Simulation(p, MAT, box_walls())
    pred = FieldPredictor(grid, [uniform(grid, field)])
    rs = ReducedSimulation(p, pred, grid, mode="adaptive", engine=sim, policy=policy or AdaptivePolicy(surface_depth=0.12))
    return sim, rs


def test_bed_at_rest_turns_reduced_below_the_surface_layer():
    p = stacked_bed(layers=3)
    sim, rs = make(p)
    x0 = dict(zip(p.ids[: p.n].tolist(), p.x[: p.n].copy()))
    rs.step(0.01, J0)
    fl = p.flags[: p.n]
    red = (fl & REDUCED) != 0
    assert np.all(((fl & KINEMATIC) != 0) == red)
    # surface at z = 6R = 0.3; depth d_s = 0.12: the two lower layers are reduced
    z = p.x[: p.n, 2]
    assert red[z < 0.2].all()
    assert not red[z > 0.2].any()
    assert rs.n_reduced + rs.n_resolved == p.n
    # zero field: the reduced particles do not move at all
    z0 = np.array([x0[i] for i in p.ids[: p.n].tolist()])  # rows may be reordered: match by id
    np.testing.assert_allclose(p.x[: p.n][red], z0[red], atol=1e-12)
    assert sim.t == pytest.approx(rs.t)


def test_falling_particle_stays_resolved_and_bed_holds():
    p = stacked_bed(layers=3, extra=[[0.4, 0.15, 0.7]])
    sim, rs = make(p, policy=AdaptivePolicy(surface_depth=0.0))
    drop_id = p.ids[p.n - 1]
    for _ in range(8):
        rs.step(0.02, J0)
        row = int(np.flatnonzero(p.ids[: p.n] == drop_id)[0])
        if p.x[row, 2] > 0.45:
            assert (p.flags[row] & REDUCED) == 0  # falling: resolved
    row = int(np.flatnonzero(p.ids[: p.n] == drop_id)[0])
    assert p.x[row, 2] > 0.3  # landed on the reduced bed, did not pass through it
    z = p.x[: p.n, 2]
    assert np.all(z >= R - 1e-3)
    assert rs.reduction_factor() < 0.5


def test_reduced_set_moves_with_the_field_and_outside_is_resolved():
    # a world grid covering only the left half: particles to the right are outside -> resolved
    g = GridSpec((0.0, 0.0, 0.0), (0.4, 0.3, 0.8), (2, 2, 4))
    p = stacked_bed(layers=1)
    sim, rs = make(p, field=(0.0, 0.0, 0.0), grid=g, policy=AdaptivePolicy(surface_depth=0.0))
    rs.step(0.01, J0)
    fl = p.flags[: p.n]
    x = p.x[: p.n]
    inside = x[:, 0] <= 0.4
    assert ((fl[inside] & REDUCED) != 0).all()
    assert ((fl[~inside] & REDUCED) == 0).all()
    # now a field lifting the reduced particles: they follow it exactly (no contacts among them)
    rs.set_predictor(FieldPredictor(g, [uniform(g, (0.0, 0.0, 0.1))]))
    ids_in = p.ids[: p.n][inside].copy()
    z_before = {int(i): float(z) for i, z in zip(p.ids[: p.n], p.x[: p.n, 2])}
    rs.step(0.05, {"outlet_velocity": 1.0})  # the fake field scales with the control
    dt = rs.engine.dt * np.ceil(0.05 / rs.engine.dt - 1e-9)
    for row in range(p.n):
        i = int(p.ids[row])
        if i in set(ids_in.tolist()) and (p.flags[row] & REDUCED):
            assert p.x[row, 2] - z_before[i] == pytest.approx(0.1 * dt, rel=1e-6)


def test_policy_validation():
    with pytest.raises(ValueError):
        AdaptivePolicy(eps=0.0)
    with pytest.raises(ValueError):
        AdaptivePolicy(outside="sometimes")
    assert AdaptivePolicy().threshold == pytest.approx(0.01)
    assert AdaptivePolicy().surface_depth == 0.5


def _b_column(xs, field_z=-1.0):
    """Particles preset reduced (REDUCED | KINEMATIC) at ``xs`` plus one resolved particle far
    away, in a zero-gravity engine with an outlet opening under x in [0.3, 0.5] at z = 0."""
    from granrom.core.scene.outlet import Outlet

    xs = list(xs) + [[0.7, 0.15, 0.6]]
    p = Particles.from_arrays(np.array(xs, dtype=float), np.full(len(xs), R), 2500.0)
    p.flags[: p.n - 1] = REDUCED | KINEMATIC
    sim = Simulation(p, MAT, Walls(), gravity=(0.0, 0.0, 0.0))
    out = Outlet(0.0, -0.2, 0.4, 0.2, velocity=0.5, every_steps=1)
    sim.add_operation(out)
    pred = FieldPredictor(G, [uniform(G, (0.0, 0.0, field_z))])
    rs = ReducedSimulation(p, pred, G, mode="adaptive", engine=sim,
                           policy=AdaptivePolicy(surface_depth=0.0, impulse_speed=0.0))
    return p, sim, out, rs


def test_reduced_particles_captured_by_the_outlet_sink_and_leave():
    # regression (40 s pile-fill abort): reduced particles captured by the outlet during the
    # engine steps were put back above the outlet plane at every reduced step, so they never
    # reached the sink and piled up in the opening as overlapping kinematic spheres
    xs = [[0.4, 0.15, 0.06 + 0.1 * k] for k in range(4)]
    p, sim, out, rs = _b_column(xs)
    ids_b = set(p.ids[: p.n - 1].tolist())
    for _ in range(30):  # 1.5 s: the column (top at 0.36 m) sinks at 0.5 m/s, then to the sink
        rs.step(0.05, {"outlet_velocity": 0.5})
    assert ids_b <= set(out.exit_times)  # all of them left through the sink
    assert p.n == 1 and rs.n_reduced == 0
    flags = p.flags[: p.n]
    assert not np.any((flags & REDUCED) & ((flags >> 3) & 1))  # no row both reduced and outlet


def test_turning_resolved_inside_an_overlap_gives_no_kick():
    # regression: two reduced spheres overlapping by 80 % of their radius (reduced advection
    # keeps no distance) turn resolved (surface layer); Hertz at that overlap would launch them
    # (several m/s here, far beyond the 1 m/s impact the engine's dt is sized for)
    mat = Material(youngs_modulus=1e7, restitution=0.1)
    xs = np.array([[0.4, 0.15, 0.3], [0.4, 0.15, 0.3 + 0.2 * R]])
    p = Particles.from_arrays(xs, np.full(2, R), 2500.0)
    p.flags[:2] = REDUCED | KINEMATIC
    sim = Simulation(p, mat, Walls(), gravity=(0.0, 0.0, 0.0))
    pred = FieldPredictor(G, [uniform(G, (0.0, 0.0, 0.0))])
    rs = ReducedSimulation(p, pred, G, mode="adaptive", engine=sim, policy=AdaptivePolicy(surface_depth=0.5))
    rs.step(0.02, J0)
    assert rs.n_resolved == 2
    speed = np.linalg.norm(p.v[:2], axis=1)
    assert np.all(np.isfinite(p.x[:2])) and speed.max() <= 1.0 + 1e-6

    assert rs.split.release_stats()["moved"] >= 1
    gap = np.linalg.norm(p.x[0] - p.x[1]) - 2 * R
    assert gap > -0.2 * R  # the 80 % overlap was released


@pytest.mark.parametrize("field", [(0.0, 0.0, 0.0), (0.0, 0.0, 0.02)])
def test_parking_far_reduced_rows_changes_nothing_for_the_resolved_ones(field):
    # a particle falls onto a reduced bed: with the far reduced rows parked out of the engine
    # (the default) its trajectory is that of the run with every row in the engine
    runs = []
    for park in (True, False):
        p = stacked_bed(layers=3, extra=[[0.4, 0.15, 0.7]])
        drop = int(p.ids[p.n - 1])
        sim, rs = make(p, field=field, policy=AdaptivePolicy(surface_depth=0.0, park_far_reduced=park))
        zs = []
        for _ in range(25):
            rs.step(0.02, {"outlet_velocity": 1.0})
            row = int(np.flatnonzero(p.ids[: p.n] == drop)[0])
            zs.append(p.x[row].copy())
        xb = {int(i): p.x[k].copy() for k, i in enumerate(p.ids[: p.n]) if p.flags[k] & REDUCED}
        runs.append((np.array(zs), xb, rs.split.parking_stats()))
    (z_on, xb_on, st_on), (z_off, xb_off, st_off) = runs
    assert st_on["parked_steps"] > 0 and st_off["parked_steps"] == 0
    assert np.ptp(z_on[:, 2]) > 0.25 and z_on[-1, 2] > 0.3  # fell and landed on the bed
    # not bit-identical: after the particle set changes the engine re-evaluates the forces once
    # (advancing the tangential springs by one step) where the unparked run reuses the last
    # step's, and a particle held by friction between bed spheres settles a little differently
    # (a lost contact would differ by a radius: the particle would sink into the bed)
    np.testing.assert_allclose(z_on, z_off, atol=0.01 * R)
    assert xb_on.keys() == xb_off.keys()
    for i in xb_on:
        np.testing.assert_allclose(xb_on[i], xb_off[i], atol=0.01 * R)


@pytest.mark.parametrize("wall_support", [True, False])
def test_particle_at_rest_on_a_ledge_turns_reduced_when_the_wall_carries_it(wall_support):
    # a lone particle on a ledge high in the grid (the voxel below its lowest point is empty):
    # the contact force that carries its weight counts as support, so at rest it turns reduced
    # (without that rule it stayed resolved for ever: the plateau of the pile hopper)
    w = box_walls()
    w.add("ledge", (0.4, 0.15, 0.45), (1, 0, 0), (0, 1, 0), half_u=0.2, half_v=0.15)
    p = Particles.from_arrays(np.array([[0.4, 0.15, 0.45 + R]]), np.array([R]), 2500.0)
    sim = Simulation(p, MAT, w)
    pred = FieldPredictor(G, [uniform(G, (0.0, 0.0, 0.0))])
    rs = ReducedSimulation(p, pred, G, mode="adaptive", engine=sim,
                           policy=AdaptivePolicy(surface_depth=0.0, wall_support=wall_support))
    for _ in range(15):
        rs.step(0.02, J0)
    assert p.x[0, 2] == pytest.approx(0.45 + R, abs=0.1 * R)  # it rests on the ledge
    assert (rs.n_reduced == 1) == wall_support


@pytest.mark.slow
def test_pile_fill_samples_both_runs_at_the_same_instants(tmp_path):
    # the resolved run steps in the adaptive run's chunks and both are sampled at the same
    # instants: while everything falls (all resolved) the two runs are the same simulation, so
    # their surfaces agree exactly (sampled 0.17 s apart they did not: the stream moves)
    from granrom.core import experiments as X
    from granrom.core.scene.spec import load_scene_spec

    grid = load_scene_spec("pile", scale=0.25).grid()
    model = X.synthetic_model_for("pile", grid, tmp_path / "pile.h5", seed=0)
    r = X.pile_fill(model, scale=0.25, duration=0.8, sample_dt=0.4)
    assert r.series["t"] == pytest.approx([0.4, 0.8])
    assert r.series["E_h"][0] == 0.0 and r.series["E_h"][1] == 0.0
    assert r.series["N"][-1] > 0 and len(r.series["N_A"]) == len(r.series["N"])
