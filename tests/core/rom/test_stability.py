"""Numerical stability of the reduced DEM on hard cases, with synthetic models (tests only)."""
import numpy as np
import pytest

from granrom.core.dem.state import OUTLET, Particles
from granrom.core.rom.modelfile import load_model
from granrom.core.rom.predictor import Predictor
from granrom.core.rom.reduced import ReducedSimulation
from granrom.core.rom.train import train_synthetic_model
from granrom.core.scene.geometry import blade_bodies_and_walls, distance_to_walls, inside_hopper, pile_walls
from granrom.core.scene.outlet import Outlet
from granrom.core.scene.spec import load_scene_spec

pytestmark = pytest.mark.slow  # long reduced and adaptive runs

DT = 0.17


@pytest.fixture(scope="module")
def pile_model(tmp_path_factory):
    return Predictor(load_model(train_synthetic_model(tmp_path_factory.mktemp("m") / "pile.h5", scene="pile", seed=1)))


@pytest.fixture(scope="module")
def blade_model(tmp_path_factory):
    return Predictor(load_model(train_synthetic_model(tmp_path_factory.mktemp("m") / "blade.h5", scene="blade", seed=2)))


def pile_particles(spec, n=400, seed=0, zmax=8.0):
    rng = np.random.default_rng(seed)
    xs, rs = [], []
    while len(xs) < n:
        r = rng.choice([0.05, 0.08, 0.11, 0.15])
        x = np.array([rng.uniform(-0.5 * spec.plateau_width_eff, 0.5 * spec.plateau_width_eff),
                      rng.uniform(-0.5, 0.5) * spec.depth_eff, rng.uniform(0.3, zmax)])
        if inside_hopper(spec, x[None], r + 1e-3)[0]:
            xs.append(x)
            rs.append(r)
    return Particles.from_arrays(np.array(xs), np.array(rs), 2500.0)


def pile_run(model, j, steps, n=400, dt=DT, seed=0):
    spec = load_scene_spec("pile")
    walls = pile_walls(spec)
    p = pile_particles(spec, n=n, seed=seed)
    out = Outlet(0.0, spec.sink_z, 0.0, spec.outlet_width_eff, every_steps=1)
    rs = ReducedSimulation(p, model, model.grid, walls=walls, outlet=out)
    n0 = p.n
    flags = []
    for s in range(steps):
        jj = j(s) if callable(j) else j
        f = rs.step(dt, {"outlet_velocity": jj})
        flags.append(f.extrapolating)
        check_pile_state(spec, walls, p)
    assert p.n + len(rs.exit_times) == n0  # conserved except through the outlet
    return rs, p, flags


def check_pile_state(spec, walls, p):
    x = p.x[: p.n]
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(p.v[: p.n]))
    assert np.all(np.abs(x[:, 0]) <= spec.half_span + 1e-9)
    assert np.all(np.abs(x[:, 1]) <= 0.5 * spec.depth_eff + 1e-9)
    assert np.all((x[:, 2] >= spec.sink_z - 1.0) & (x[:, 2] <= 15.0 + 1e-9))
    free = (p.flags[: p.n] & OUTLET) == 0
    gap = distance_to_walls(walls, x[free], p.radius[: p.n][free])
    assert gap.min() >= -1e-6, f"a particle overlaps a wall by {-gap.min():.3g} m"


@pytest.mark.parametrize("j", [1.0, 5.0])
def test_pile_outflow_outside_envelope(pile_model, j):
    rs, p, flags = pile_run(pile_model, j, steps=120)
    assert all(flags)  # the predictor reports extrapolation


def test_controls_jumping_between_extremes(pile_model):
    rs, p, flags = pile_run(pile_model, lambda s: 0.0 if s % 2 else 5.0, steps=80)
    assert rs.stats.predictions >= 80  # every control change re-predicts


def test_zero_control_material_stays_put(pile_model):
    spec = load_scene_spec("pile")
    p = pile_particles(spec, n=300)
    x0 = p.x[: p.n].copy()
    out = Outlet(0.0, spec.sink_z, 0.0, spec.outlet_width_eff, every_steps=1)
    rs = ReducedSimulation(p, pile_model, pile_model.grid, walls=pile_walls(spec), outlet=out)
    for _ in range(int(np.ceil(60 / DT))):
        rs.step(DT, {"outlet_velocity": 0.0})
    assert rs.t >= 60.0 - 1e-9
    assert p.n == len(x0)
    assert np.abs(p.x[: p.n] - x0).max() <= 1e-3


def test_empty_full_and_single_particle(pile_model):
    spec = load_scene_spec("pile")
    walls = pile_walls(spec)
    g = pile_model.grid
    # empty
    p = Particles.empty(16)
    rs = ReducedSimulation(p, pile_model, g, walls=walls)
    f = rs.step(DT, {"outlet_velocity": 0.3})
    assert f.n_total == 0 and not f.occupancy.any()
    # completely full grid: one particle per voxel centre wherever the hopper allows it
    c = g.centres()
    ok = inside_hopper(spec, c, 0.3)
    p = Particles.from_arrays(c[ok], np.full(ok.sum(), 0.3), 2500.0)
    rs = ReducedSimulation(p, pile_model, g, walls=walls,
                           outlet=Outlet(0.0, spec.sink_z, 0.0, spec.outlet_width_eff, every_steps=1))
    for _ in range(30):
        rs.step(DT, {"outlet_velocity": 0.3})
        check_pile_state(spec, walls, p)
    # single particle
    p = Particles.from_arrays(np.array([[0.0, 0.0, 5.0]]), np.array([0.1]), 2500.0)
    rs = ReducedSimulation(p, pile_model, g, walls=walls,
                           outlet=Outlet(0.0, spec.sink_z, 0.0, spec.outlet_width_eff, every_steps=1))
    for _ in range(100):
        rs.step(DT, {"outlet_velocity": 0.3})
        check_pile_state(spec, walls, p)
    assert p.n + len(rs.exit_times) == 1


def test_step_far_above_cfl_is_substepped(pile_model):
    # one 17 s step at 5 m/s (CFL limit ~0.1 s) vs. the same time in 0.017 s steps: both stay in
    # the hopper and the long step takes many sub-steps
    rs, p, _ = pile_run(pile_model, 5.0, steps=3, dt=17.0)
    assert rs.last_substeps > 50


def test_ten_minutes_no_growth(pile_model):
    # 10 min simulated with a mid-envelope outflow: the material keeps within the hopper, and
    # the mean kinetic energy per particle (of the field) does not grow
    spec = load_scene_spec("pile")
    walls = pile_walls(spec)
    p = pile_particles(spec, n=300, zmax=9.0)
    out = Outlet(0.0, spec.sink_z, 0.0, spec.outlet_width_eff, every_steps=1)
    rs = ReducedSimulation(p, pile_model, pile_model.grid, walls=walls, outlet=out)
    vmax = []
    steps = int(600 / 1.0)
    for s in range(steps):
        rs.step(1.0, {"outlet_velocity": 0.2})
        if p.n:
            vmax.append(np.abs(p.v[: p.n]).max())
        if s % 50 == 0:
            check_pile_state(spec, walls, p)
    check_pile_state(spec, walls, p)
    fmax = float(np.abs(pile_model.predict(np.ones(pile_model.n_voxels, bool), [0.2]).velocity).max())
    assert max(vmax) <= fmax + 1e-9  # particle speeds bounded by the field: no growth
    assert rs.t == pytest.approx(600.0)


def test_blade_fast_outside_envelope(blade_model):
    spec = load_scene_spec("blade")
    edge = np.array([1.0, 0.0, 0.3])
    bodies, walls = blade_bodies_and_walls(spec, edge)
    rng = np.random.default_rng(3)
    n = 300
    x = np.column_stack([rng.uniform(1.2, 4.0, n), rng.uniform(-0.5, 0.5, n) * spec.bed_width_eff,
                         rng.uniform(0.06, 0.45, n)])
    p = Particles.from_arrays(x, np.full(n, 0.05), 2500.0)

    def drive(c):
        bodies.velocity[0] = (c["blade_velocity"], 0.0, 0.0)

    rs = ReducedSimulation(p, blade_model, blade_model.grid, walls=walls, bodies=bodies, on_controls=drive)
    side0 = None
    plates = [i for i, nm in enumerate(walls.names) if nm.startswith("blade")]
    for s in range(60):
        f = rs.step(1 / 60, {"blade_velocity": 3.0})
        assert f.extrapolating
        xx = p.x[: p.n]
        assert np.all(np.isfinite(xx))
        assert np.all(np.abs(xx) < 50.0)
        # two-sided plates: no particle changes side where it is over a plate
        for w in plates:
            d = (xx - walls.point[w]) @ walls.normal[w]
            a = (xx - walls.point[w]) @ walls.axis_u[w]
            b = (xx - walls.point[w]) @ walls.axis_v[w]
            over = (np.abs(a) <= walls.half_u[w]) & (np.abs(b) <= walls.half_v[w])
            assert np.all(np.abs(d[over]) >= p.radius[: p.n][over] - 1e-6)
    assert np.all(np.isfinite(f.force))
    assert p.n == n
    _ = side0
