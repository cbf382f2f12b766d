"""Fully reduced DEM: interpolation, CFL sub-stepping, walls, outlet, height-map input, swaps."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from fakes import FieldPredictor, uniform  # noqa: E402

from granrom.core.dem.state import OUTLET, REDUCED, KinematicBodies, Particles, Walls  # noqa: E402
from granrom.core.grid import GridSpec  # noqa: E402
from granrom.core.rom.kernels import interp as K  # noqa: E402
from granrom.core.rom.reduced import ReducedSimulation  # noqa: E402

G = GridSpec((0.0, 0.0, 0.0), (10.0, 1.0, 5.0), (10, 1, 5))
J1 = {"outlet_velocity": 1.0}


def particles(x, r=0.1):
    x = np.asarray(x, dtype=float).reshape(-1, 3)
    return Particles.from_arrays(x, np.full(len(x), r), 2500.0)


def test_trilinear_exact_for_linear_field_and_clamped_outside():
    g = GridSpec((0, 0, 0), (4.0, 1.5, 10.0), (4, 3, 5))
    A = np.array([[0.1, 0.2, 0.3], [0.0, -0.5, 0.1], [0.2, 0.1, -0.3]])
    c = g.centres()
    f = (c @ A.T).reshape(-1)
    rng = np.random.default_rng(0)
    x = rng.uniform(c.min(0), c.max(0), (200, 3))
    u = np.zeros((200, 3))
    ins = np.zeros(200, np.uint8)
    K.interpolate(x, 200, np.zeros(3), g.voxel_size, np.array(g.shape), f, False, u, ins, np.zeros(0))
    np.testing.assert_allclose(u, x @ A.T, atol=1e-12)
    assert ins.all()
    # beyond the outermost centre: the boundary centre's value (clamped); outside the box: zero
    xo = np.array([[-5.0, 0.75, 5.0], [0.1, 0.75, 5.0]])
    K.interpolate(xo, 2, np.zeros(3), g.voxel_size, np.array(g.shape), f, False, u, ins, np.zeros(0))
    np.testing.assert_allclose(u[0], u[1])
    assert ins[0] == 0 and ins[1] == 1
    K.interpolate(xo, 2, np.zeros(3), g.voxel_size, np.array(g.shape), f, True, u, ins, np.zeros(0))
    np.testing.assert_allclose(u[0], 0.0)


def test_uniform_advection_and_cfl_substeps():
    p = particles([[2.0, 0.5, 2.0], [5.0, 0.5, 3.0]])
    pred = FieldPredictor(G, [uniform(G, (0.1, 0.0, 0.05))])
    rs = ReducedSimulation(p, pred, G, cfl=0.3)
    rs.step(2.0, J1)
    np.testing.assert_allclose(p.x[:2], [[2.2, 0.5, 2.1], [5.2, 0.5, 3.1]], atol=1e-12)
    np.testing.assert_allclose(p.v[:2], [[0.1, 0, 0.05]] * 2, atol=1e-12)
    assert rs.last_substeps == 1  # |u| dt = 0.22 <= 0.3 m
    pred.fields[0] = uniform(G, (3.0, 0.0, 0.0))
    rs.set_predictor(pred)  # forces a re-prediction
    rs.step(1.0, J1)
    assert rs.last_substeps == 10  # 3 m/s * 1 s / (0.3 * 1 m)
    assert K.substeps(1.0, 0.0, 1.0, 0.3) == 1
    with pytest.raises(ValueError):
        rs.step(0.0, J1)


def test_shear_field_rigid_rotation_free():
    # u_x = 0.2 * z: a particle at fixed z moves by 0.2 z dt; trilinear is exact for linear fields
    c = G.centres()
    f = np.zeros((G.n_voxels, 3))
    f[:, 0] = 0.2 * c[:, 2]
    p = particles([[3.0, 0.5, 1.5], [3.0, 0.5, 3.5]])
    rs = ReducedSimulation(p, FieldPredictor(G, [f]), G)
    for _ in range(5):
        rs.step(0.5, J1)
    np.testing.assert_allclose(p.x[:2, 0], [3.0 + 0.2 * 1.5 * 2.5, 3.0 + 0.2 * 3.5 * 2.5], atol=1e-12)


def test_wall_projection_floor_and_inclined_wall():
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))  # normal +z
    # 45 degree wall through (8, *, 0) keeping particles on its left (normal (-1, 0, 1)/sqrt2)
    w.add("side", (8, 0.5, 0), (0, 1, 0), (1, 0, 1))
    p = particles([[2.0, 0.5, 1.0], [6.0, 0.5, 1.5]], r=0.1)
    rs = ReducedSimulation(p, FieldPredictor(G, [uniform(G, (1.0, 0.0, -2.0))]), G, walls=w)
    for _ in range(10):
        rs.step(1.0, J1)
    x = p.x[:2]
    assert np.all(x[:, 2] >= 0.1 - 1e-12)
    d_side = (x - [8, 0.5, 0]) @ w.normal[1]
    assert np.all(d_side >= 0.1 - 1e-9)
    assert np.all(np.isfinite(x))


def test_two_sided_plate_is_not_crossed():
    w = Walls()
    # vertical plate at x = 5, spanning y and z in the grid, two-sided
    w.add("plate", (5.0, 0.5, 2.5), (0, 1, 0), (0, 0, 1), half_u=1.0, half_v=2.5, one_sided=False)
    p = particles([[4.0, 0.5, 2.0], [6.0, 0.5, 2.0]], r=0.05)
    f = np.zeros((G.n_voxels, 3))
    f[:, 0] = np.where(G.centres()[:, 0] < 5, 2.0, -2.0)  # pushes both onto the plate
    rs = ReducedSimulation(p, FieldPredictor(G, [f]), G, walls=w, cfl=1.0)
    for _ in range(20):
        rs.step(1.0, J1)  # each step moves 2 m: far more than the plate gap
    assert p.x[0, 0] <= 5.0 - 0.05 + 1e-9
    assert p.x[1, 0] >= 5.0 + 0.05 - 1e-9


def test_outlet_removes_and_records_exit_times():
    from granrom.core.scene.outlet import Outlet

    out = Outlet(z_outlet=0.0, z_sink=-1.0, x_centre=5.0, width=2.0, every_steps=1)
    rng = np.random.default_rng(1)
    x = np.column_stack([rng.uniform(4.2, 5.8, 30), np.full(30, 0.5), rng.uniform(0.2, 4.0, 30)])
    p = particles(x)
    rs = ReducedSimulation(p, FieldPredictor(G, [uniform(G, (0.0, 0.0, -1.0))]), G, outlet=out)
    n0 = p.n
    for _ in range(80):
        rs.step(0.1, {"outlet_velocity": 1.0})
    assert p.n + len(rs.exit_times) == n0
    assert len(rs.exit_times) > 0
    assert np.all(p.x[: p.n, 2] >= -1.0)
    t = np.array(list(rs.exit_times.values()))
    assert t.min() > 0 and t.max() <= rs.t + 1e-9
    assert out.velocity == 1.0
    fl = p.flags[: p.n]
    assert np.all(((fl & OUTLET) != 0) | ((fl & REDUCED) != 0))


def test_exit_time_is_the_sink_crossing_within_the_step():
    """A reduced step is long (0.1 s here, 0.17 s by default) against the engine's outlet, which
    acts every few DEM steps: the exit time is when the piston carried the row through the sink
    plane, not the end of the step in which the outlet removed it."""
    from granrom.core.scene.outlet import Outlet

    out = Outlet(z_outlet=0.0, z_sink=-1.0, x_centre=5.0, width=2.0, every_steps=1)
    p = particles([[5.0, 0.5, 0.05]])
    rs = ReducedSimulation(p, FieldPredictor(G, [uniform(G, (0.0, 0.0, -1.0))]), G, outlet=out)
    for _ in range(12):
        rs.step(0.1, {"outlet_velocity": 1.0})
    # 0.1 s of field (z -> -0.05, captured), then the piston at 1 m/s: z = -1 at t = 1.05 s; the
    # outlet removes it at the end of the step to 1.1 s
    assert p.n == 0
    assert rs.exit_times == {0: pytest.approx(1.05, abs=1e-9)}


def test_height_map_input_sets_occupancy():
    p = particles([[1.0, 0.5, 0.5]])
    pred = FieldPredictor(G, [uniform(G, (0, 0, 0))])
    rs = ReducedSimulation(p, pred, G)
    hm = np.full((10, 1), 2.0)  # surface at z = 2 m: the two lowest voxel layers
    rs.step(0.1, J1, height_map=hm)
    occ = pred.last_occupancy.reshape(10, 1, 5)
    assert occ[:, :, :2].all() and not occ[:, :, 2:].any()
    fields = rs.fields()
    assert fields.occupancy.sum() == 20
    assert fields.density.sum() > 0  # density is still from the particles


def test_predict_period_and_control_change():
    p = particles([[1.0, 0.5, 0.5]])
    pred = FieldPredictor(G, [uniform(G, (0.01, 0, 0))])
    rs = ReducedSimulation(p, pred, G, predict_period=0.5)
    for _ in range(10):
        rs.step(0.1, J1)
    assert pred.calls == 2  # t = 0 and t = 0.5
    rs.step(0.1, {"outlet_velocity": 0.5})  # control changed: re-predict at once
    assert pred.calls == 3
    with pytest.raises(ValueError, match="missing controls"):
        rs.step(0.1, {})
    with pytest.raises(ValueError):
        rs.step(0.1, {"outlet_velocity": float("nan")})


def test_control_change_reuses_the_last_occupancy():
    """Between periods a control change re-runs only the predictor, at the occupancy of the
    last full prediction (no coarse-graining); the next period takes a fresh occupancy."""
    p = particles([[1.0, 0.5, 0.5]])
    pred = FieldPredictor(G, [uniform(G, (0.01, 0, 0))], occupied_only=True)
    rs = ReducedSimulation(p, pred, G, predict_period=0.5)
    rs.step(0.1, J1)
    occ0 = pred.last_occupancy.copy()
    p.x[0] = (3.5, 0.5, 0.5)  # a jump into another voxel, seen only at the next period
    t_cg = rs.stats.t_cg
    rs.step(0.1, {"outlet_velocity": 0.5})
    assert pred.calls == 2 and rs.stats.t_cg == t_cg
    np.testing.assert_array_equal(pred.last_occupancy, occ0)
    for _ in range(3):
        rs.step(0.1, {"outlet_velocity": 0.5})
    assert pred.calls == 2
    rs.step(0.1, {"outlet_velocity": 0.5})  # t = 0.5: period over, new occupancy
    assert pred.calls == 3 and rs.stats.t_cg > t_cg
    assert not np.array_equal(pred.last_occupancy, occ0)


def test_set_predictor_is_atomic_and_checked():
    p = particles([[1.0, 0.5, 0.5]])
    a = FieldPredictor(G, [uniform(G, (0.1, 0, 0))])
    b = FieldPredictor(G, [uniform(G, (-0.1, 0, 0))])
    rs = ReducedSimulation(p, a, G)
    rs.step(1.0, J1)
    rs.set_predictor(b)
    assert rs.predictor is a  # not before the next step
    rs.step(1.0, J1)
    assert rs.predictor is b
    np.testing.assert_allclose(p.x[0, 0], 1.0, atol=1e-12)
    with pytest.raises(ValueError):
        rs.set_predictor(FieldPredictor(G, [uniform(G, (0, 0, 0))], control_names=("blade_velocity",)))


def test_body_grid_moves_with_body_and_zero_outside():
    bodies = KinematicBodies()
    bodies.add("blade", (0.0, 0.0, 0.0), mass=100.0, velocity=(1.0, 0.0, 0.0))
    g = GridSpec((0.0, -1.0, 0.0), (1.0, 2.0, 1.0), (4, 2, 4), frame="body:blade")
    # field = blade velocity inside the grid
    pred = FieldPredictor(g, [uniform(g, (1.0, 0.0, 0.0))], control_names=("blade_velocity",))
    p = particles([[0.5, 0.0, 0.5], [3.0, 0.0, 0.5]], r=0.05)
    rs = ReducedSimulation(p, pred, g, bodies=bodies)
    assert rs.outside == "zero"
    for _ in range(10):
        rs.step(0.1, {"blade_velocity": 1.0})
    np.testing.assert_allclose(bodies.position[0], [1.0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p.x[0], [1.5, 0.0, 0.5], atol=1e-9)  # carried along
    np.testing.assert_allclose(p.x[1], [3.0, 0.0, 0.5], atol=1e-12)  # outside: at rest
    np.testing.assert_allclose(rs.grid_origin(), [1.0, -1.0, 0.0])
    assert rs.force is not None and rs.fields().force[1] == 1.0


def test_bad_arguments():
    p = particles([[1.0, 0.5, 0.5]])
    pred = FieldPredictor(G, [uniform(G, (0, 0, 0))])
    with pytest.raises(ValueError):
        ReducedSimulation(p, pred, G, mode="nonsense")
    with pytest.raises(ValueError):
        ReducedSimulation(p, pred, G, mode="adaptive")  # needs an engine
    with pytest.raises(ValueError):
        ReducedSimulation(p, pred, G, cfl=2.0)
    with pytest.raises(ValueError):
        ReducedSimulation(p, pred, GridSpec((0, 0, 0), (1, 1, 1), (1, 1, 1), frame="body:x"))


def test_divergence_free_field_correction_stops_a_compacting_column():
    """u_z = -(0.1 + 0.2 z) packs a column of particles (the top falls faster than the bottom):
    with field_correction="divergence-free" the occupied voxels move together and the spacing
    between the top and bottom particle stays."""
    from granrom.core.rom.projection import divergence

    c = G.centres()
    f = np.zeros((G.n_voxels, 3))
    f[:, 2] = -(0.1 + 0.2 * c[:, 2])
    xs = [[x + 0.5, 0.5, z] for z in (0.5, 1.5, 2.5) for x in range(10)]  # a 10 x 3 layer of voxels
    gaps = {}
    for corr in (None, "divergence-free"):
        p = particles(xs)
        rs = ReducedSimulation(p, FieldPredictor(G, [f]), G, field_correction=corr)
        rs.step(0.5, J1)
        gaps[corr] = p.x[25, 2] - p.x[5, 2]
        if corr:
            occ = rs.occupancy.reshape(G.shape)
            assert occ.sum() == 30
            assert np.abs(divergence(rs._field, occ, G.voxel_size)[occ]).max() < 1e-6
    assert gaps[None] < 2.0 - 0.15         # packed by 0.2 (1/s) * 2 m * 0.5 s
    assert gaps["divergence-free"] == pytest.approx(2.0, abs=1e-6)
    with pytest.raises(ValueError):
        ReducedSimulation(particles(xs), FieldPredictor(G, [f]), G, field_correction="smooth")


def test_packing_relax_keeps_a_compacting_column_apart_and_out_of_the_floor():
    """A field that drives a column of particles into the floor packs them into each other; with
    packing="relax" the overlaps stay at the allowed fraction (2 % of the sum of radii, up to the
    sweeps' residue) and nobody ends below the floor. (The correction moves a row at most
    ``packing_max_move`` radii per step: a field that compacts faster outruns it.)"""
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))  # normal +z
    f = np.zeros((G.n_voxels, 3))
    f[:, 2] = -0.05
    xs = [[2.0, 0.5, 0.1 + 0.25 * k] for k in range(8)]  # radius 0.1: 0.05 apart
    worst = {}
    for packing in (None, "relax"):
        p = particles(xs)
        rs = ReducedSimulation(p, FieldPredictor(G, [f]), G, walls=w, packing=packing, packing_sweeps=16)
        for _ in range(80):
            # 0.025 m per step (half the 0.5-radius cap of a row's move per step), 2 m in all: the
            # field alone stacks them all at the floor
            rs.step(0.5, J1)
        z = np.sort(p.x[:8, 2])
        assert z[0] >= 0.1 - 1e-9
        worst[packing] = float(np.max((0.2 - np.diff(z)) / 0.2))
    assert worst[None] > 0.9                      # all on the floor: fully overlapping
    assert worst["relax"] < 0.05                  # apart again (allow 0.02 + residue)
    assert rs.stats.packing_moved > 0 and rs.stats.t_packing > 0


def test_packing_relax_moves_only_reduced_rows_and_rejects_bad_settings():
    from granrom.core.rom.kernels.packing import relax_overlaps

    x = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.15, 0.0, 0.0]])
    r = np.full(3, 0.1)
    movable = np.array([1, 0, 1], np.uint8)
    x0 = np.zeros_like(x)
    w = Walls()
    x_before = x.copy()
    moved, worst = relax_overlaps(x, r, movable, movable, 3, 0.0, 50, 10.0, x0, w.point, np.zeros((0, 3)),
                                  w.normal, w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided)
    np.testing.assert_array_equal(x[1], x_before[1])   # not movable: stays
    assert moved == 2 and worst < 1e-9                 # rows 0 and 2 (the partners) apart
    assert np.linalg.norm(x[2] - x[0]) == pytest.approx(0.2, abs=1e-9)
    with pytest.raises(ValueError):
        ReducedSimulation(particles([[1.0, 0.5, 1.0]]), FieldPredictor(G, [uniform(G, (0, 0, 0))]), G, packing="pack")
    with pytest.raises(ValueError):
        ReducedSimulation(particles([[1.0, 0.5, 1.0]]), FieldPredictor(G, [uniform(G, (0, 0, 0))]), G,
                          packing="relax", packing_sweeps=0)


def test_settle_closes_the_gaps_of_a_column_bottom_up_and_leaves_a_packing_at_rest():
    """settle_gaps drops each movable row straight down onto the row or wall under it, bottom-up
    (a column with gaps collapses in one call), never into an overlap, at most ``max_drop``; rows
    that touch what lies under them (a packing at rest) and fixed rows stay where they are."""
    from granrom.core.rom.kernels.packing import settle_gaps

    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))  # normal +z
    wa = (w.point, np.zeros((1, 3)), w.normal, w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided)
    r = np.full(4, 0.1)
    # a column with gaps of 0.05 m, the top row offset by 0.05 m sideways; a fixed row far off
    x = np.array([[0.0, 0.0, 0.15], [0.0, 0.0, 0.4], [0.05, 0.0, 0.65], [3.0, 0.0, 2.0]])
    movable = np.array([1, 1, 1, 0], np.uint8)
    z0 = x[:, 2].copy()
    moved, total = settle_gaps(x, r, movable, 4, 1.0, -np.inf, *wa)
    assert moved == 3
    assert x[0, 2] == pytest.approx(0.1, abs=1e-3) and x[0, 2] >= 0.1 - 1e-12   # on the floor
    assert x[1, 2] - x[0, 2] == pytest.approx(0.2, abs=1e-12)                    # in contact
    assert x[2, 2] - x[1, 2] == pytest.approx(np.sqrt(0.2 ** 2 - 0.05 ** 2), abs=1e-12)
    np.testing.assert_array_equal(x[3], [3.0, 0.0, 2.0])                         # not movable
    np.testing.assert_array_equal(x[:, :2], [[0, 0], [0, 0], [0.05, 0], [3, 0]])  # along z only
    assert total == pytest.approx(float(np.sum(z0 - x[:, 2])), abs=1e-12)
    # again: everything touches what is under it, nothing moves
    before = x.copy()
    assert settle_gaps(x, r, movable, 4, 1.0, -np.inf, *wa)[0] == 0
    np.testing.assert_array_equal(x, before)
    # a packing whose rows overlap the rows under them a little (DEM at rest) stays as it is
    y = np.array([[0.0, 0.0, 0.0999], [0.0, 0.0, 0.2997]])
    assert settle_gaps(y, r[:2], np.ones(2, np.uint8), 2, 1.0, -np.inf, *wa)[0] == 0
    # the drop is capped; a fixed row supports
    z = np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 1.0]])
    settle_gaps(z, r[:2], np.array([0, 1], np.uint8), 2, 0.25, -np.inf, *wa)
    assert z[1, 2] == pytest.approx(0.75)
    settle_gaps(z, r[:2], np.array([0, 1], np.uint8), 2, 10.0, 0.5, *wa)
    assert z[1, 2] == pytest.approx(0.5)           # not below the floor height
    settle_gaps(z, r[:2], np.array([0, 1], np.uint8), 2, 10.0, -np.inf, *wa)
    assert z[1, 2] == pytest.approx(0.3)
    # a row below the floor height already stays
    assert settle_gaps(z, r[:2], np.array([0, 1], np.uint8), 2, 10.0, 0.4, *wa)[0] == 0


def _settle_reference(x, r, movable, n, max_drop, z_floor):
    """settle_gaps without walls, by brute force over every pair (the rule of its docstring)."""
    x = x.copy()
    rows = [a for a in range(n) if movable[a]]
    for i in sorted(rows, key=lambda a: x[a, 2]):  # stable: ties in row order, as the kernel's mergesort
        drop = min(max_drop, x[i, 2] - z_floor)
        for j in range(n):
            ez = x[i, 2] - x[j, 2]
            rs = r[i] + r[j]
            h2 = (x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2
            if j != i and ez > 0 and h2 < rs * rs:
                drop = min(drop, ez - np.sqrt(rs * rs - h2))
        if drop > 1e-6 * r[i]:
            x[i, 2] -= drop
    return x


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_settle_gaps_matches_a_brute_force_search_over_every_pair(seed):
    """The kernel's cell search finds the same supports as a search over every pair: a
    polydisperse cloud (radii 0.05-0.15 m, a third of the rows fixed), drops capped and uncapped,
    with and without a floor height, rows far below the floor (not binned) included."""
    from granrom.core.rom.kernels.packing import settle_gaps

    rng = np.random.default_rng(seed)
    n = 400
    x = rng.uniform([-1.0, -0.4, -1.0], [1.0, 0.4, 2.0], size=(n, 3))
    r = rng.uniform(0.05, 0.15, n)
    movable = (rng.uniform(size=n) < 0.67).astype(np.uint8)
    w = Walls()
    wa = (w.point, np.zeros((0, 3)), w.normal, w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided)
    for max_drop, z_floor in ((0.02, -np.inf), (5.0, -np.inf), (5.0, 0.0), (0.3, 0.5)):
        got = x.copy()
        moved, total = settle_gaps(got, r, movable, n, max_drop, z_floor, *wa)
        ref = _settle_reference(x, r, movable, n, max_drop, z_floor)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
        assert moved == int(np.sum(got[:, 2] != x[:, 2])) > 0
        assert total == pytest.approx(float(np.sum(x[:, 2] - got[:, 2])))


def test_packing_settle_keeps_a_column_pulled_apart_by_the_field_closed():
    """A field that pulls a column apart (faster the higher up) thins it; with packing="settle"
    the reduced rows close up again onto the lowest row, a fixed support (an outlet piston's
    flag: not advected, not dropped), as falling grains would."""
    f = np.zeros((G.n_voxels, 3))
    f[:, 2] = 0.02 * G.centres()[:, 2]  # up at 0.01 m/s at the bottom centre, 0.09 at the top
    xs = [[2.0, 0.5, 1.0 + 0.2 * k] for k in range(8)]  # radius 0.1: in contact
    spread = {}
    for packing in (None, "settle"):
        p = particles(xs)
        p.flags[0] = OUTLET
        rs = ReducedSimulation(p, FieldPredictor(G, [f]), G, packing=packing)
        for _ in range(10):
            rs.step(0.5, J1)
        z = np.sort(p.x[:8, 2])
        spread[packing] = float(z[-1] - z[0])
        assert np.all(np.diff(z) >= 0.2 - 1e-9)                 # no overlap made
        assert z[0] == 1.0                                      # the support stays
    assert spread[None] > 1.4 + 0.2                            # the field stretched the column (1.65)
    assert spread["settle"] == pytest.approx(1.4, abs=1e-9)    # closed up on the support
    assert rs.stats.packing_moved > 0
    with pytest.raises(ValueError):
        ReducedSimulation(particles([[1.0, 0.5, 1.0]]), FieldPredictor(G, [uniform(G, (0, 0, 0))]), G,
                          packing="settle", settle_gravity=0.0)


def test_outlet_fraction_of_the_bottom_faces():
    """divergence-free-outlet: the opened fraction of each bottom face is the outlet's x range
    over the face (1.2 m opening centred on x = 0 over 0.5 m voxels: 0.2, 1, 1, 0.2)."""
    from types import SimpleNamespace

    from granrom.core.rom.reduced import _outlet_fraction

    g = GridSpec((-2.5, -0.75, 0.0), (5.0, 1.5, 3.0), (10, 3, 6))
    f = _outlet_fraction(g, SimpleNamespace(z_outlet=0.0, x_centre=0.0, width=1.2))
    np.testing.assert_allclose(f[:, 0], [0, 0, 0, 0.2, 1, 1, 0.2, 0, 0, 0], atol=1e-12)
    assert np.allclose(f, f[:, :1])                      # across y the same
    assert f.sum() * 0.5 / 3 == pytest.approx(1.2)
    assert not _outlet_fraction(g, SimpleNamespace(z_outlet=-1.0, x_centre=0.0, width=1.2)).any()
    with pytest.raises(ValueError):
        ReducedSimulation(particles([[1.0, 0.5, 1.0]]), FieldPredictor(G, [uniform(G, (0, 0, 0))]), G,
                          field_correction="smooth")


def test_outlet_boundary_blends_the_bottom_half_voxel_to_the_piston():
    """With ``outlet_boundary`` a particle over the opening moves at the piston's speed at the
    outlet plane, at the bottom centres' speed from their height up, linearly in between; beside
    the opening (closed faces) nothing changes."""
    from granrom.core.scene.outlet import Outlet

    out = Outlet(z_outlet=0.0, z_sink=-1.0, x_centre=5.0, width=2.0, every_steps=1)  # faces x 4-6: open
    centre = (0.0, 0.0, -0.2)
    pred = FieldPredictor(G, [uniform(G, centre)])
    x = [[4.5, 0.5, 0.0], [4.5, 0.5, 0.25], [4.5, 0.5, 0.5], [4.5, 0.5, 2.0], [1.5, 0.5, 0.1]]
    u = {}
    for ob in (None, out):
        p = particles(x)
        rs = ReducedSimulation(p, pred, G, outlet_boundary=ob, outside="clamp")
        rs.predict()
        rs.controls_vector({"outlet_velocity": 0.3})
        rs.predict(occupancy_fresh=False)  # the field and the face values at j = 0.3 m/s
        u[ob is not None] = rs.field_at_particles()[0][:5, 2].copy()
    # J = 0.3 scales the fake field: centre value -0.06 m/s; the piston -0.3 m/s
    np.testing.assert_allclose(u[False], -0.06, atol=1e-12)
    np.testing.assert_allclose(u[True], [-0.3, -0.18, -0.06, -0.06, -0.06], atol=1e-12)
    # the face values: open faces carry the piston, closed ones the bottom centre's value
    f = K.bottom_face_values(np.tile([1.0, 2.0, 3.0], (10, 1, 5, 1)), np.r_[[0.0] * 4, 1.0, 0.5, [0.0] * 4][:, None],
                             np.array([0.0, 0.0, -1.0])).reshape(10, 1, 3)
    np.testing.assert_allclose(f[0, 0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(f[4, 0], [0.0, 0.0, -1.0])
    np.testing.assert_allclose(f[5, 0], [0.5, 1.0, 1.0])
    # an outlet whose plane is not the grid's bottom face is refused
    with pytest.raises(ValueError, match="bottom face"):
        ReducedSimulation(particles(x), pred, G, outlet_boundary=Outlet(0.5, -1.0, 5.0, 2.0))
