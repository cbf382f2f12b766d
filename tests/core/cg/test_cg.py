"""Coarse-graining: conservation, uniform motion, Gaussian normalisation, height maps."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from granrom.core.cg.fields import (TRUNCATED_GAUSSIAN_MASS, CGFields, bulk_threshold, coarse_grain, fill_height,
                                    inside_fraction, occupancy, occupancy_from_height, particle_surface_height,
                                    surface_height)
from granrom.core.grid import GridSpec

GRID = GridSpec((-1.0, 0.5, 0.0), (3.0, 1.2, 2.0), (6, 3, 4))


def _reference_heaviside(x, v, m, r, grid, origin):
    """Brute-force numpy box-overlap weights (n, nv): independent of the kernels."""
    o = np.asarray(origin, float)
    h = grid.voxel_size
    idx = np.indices(grid.shape).reshape(3, -1).T  # (nv, 3)
    lo_v = o + idx * h
    hi_v = lo_v + h
    w = np.ones((len(x), grid.n_voxels))
    for ax in range(3):
        a = (x[:, ax] - r)[:, None]
        b = (x[:, ax] + r)[:, None]
        ov = np.clip(np.minimum(b, hi_v[None, :, ax]) - np.maximum(a, lo_v[None, :, ax]), 0, None)
        w *= ov / (2 * r[:, None])
    return w


def _inside_box_fraction(x, r, grid, origin):
    o = np.asarray(origin, float)
    top = o + np.asarray(grid.extent)
    f = np.ones(len(x))
    for ax in range(3):
        f *= (np.clip(x[:, ax] + r, o[ax], top[ax]) - np.clip(x[:, ax] - r, o[ax], top[ax])) / (2 * r)
    return f


particles = st.integers(0, 25).flatmap(lambda n: st.tuples(
    arrays(np.float64, (n, 3), elements=st.floats(-0.5, 1.0)),   # scaled to the grid below
    arrays(np.float64, (n, 3), elements=st.floats(-5, 5)),
    arrays(np.float64, (n,), elements=st.floats(0.1, 10.0)),
    arrays(np.float64, (n,), elements=st.floats(0.01, 0.6)),
))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(p=particles, shift=arrays(np.float64, (3,), elements=st.floats(-3, 3)))
@pytest.mark.slow
def test_heaviside_conserves_mass_and_momentum_anywhere(p, shift):
    u, v, m, r = p
    origin = np.asarray(GRID.origin) + shift
    x = origin - 0.5 + u * (np.asarray(GRID.extent) + 1.0)  # spans beyond every face
    f = coarse_grain(x, v, m, r, GRID, origin=origin, stress=True)
    V = GRID.voxel_volume
    frac = _inside_box_fraction(x, r, GRID, origin)
    # what lands inside the grid equals the overlap-weighted particle totals
    np.testing.assert_allclose(f.mass_density.sum() * V, (m * frac).sum(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f.momentum_density.sum(0) * V, (m * frac) @ v, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(inside_fraction(x, r, GRID, origin), frac, rtol=1e-12, atol=1e-12)
    # and per voxel it equals the brute-force overlap
    w = _reference_heaviside(x, v, m, r, GRID, origin)
    np.testing.assert_allclose(f.mass_density * V, m @ w, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(f.momentum_density * V, (w * m[:, None]).T @ v, rtol=1e-11, atol=1e-10)
    assert (f.temperature >= 0).all()
    np.testing.assert_allclose(np.trace(f.kinetic_stress, axis1=1, axis2=2),
                               f.mass_density * f.temperature, rtol=1e-10, atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(p=particles)
def test_heaviside_particles_inside_keep_their_totals(p):
    u, v, m, r = p
    r = np.minimum(r, 0.25)
    lo = np.asarray(GRID.origin) + 0.25
    x = lo + (u + 0.5) / 1.5 * (np.asarray(GRID.extent) - 0.5)  # every box inside the grid
    f = coarse_grain(x, v, m, r, GRID)
    np.testing.assert_allclose(f.total_mass(GRID), m.sum(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f.total_momentum(GRID), m @ v, rtol=1e-12, atol=1e-10)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["heaviside", "gaussian"])
def test_uniform_motion_gives_that_velocity_and_zero_temperature(method):
    rng = np.random.default_rng(1)
    n = 400
    x = np.asarray(GRID.origin) + rng.uniform(0, 1, (n, 3)) * np.asarray(GRID.extent)
    c = np.array([0.7, -1.3, 2.1])
    v = np.tile(c, (n, 1))
    m = rng.uniform(1, 3, n)
    r = rng.uniform(0.02, 0.2, n)
    f = coarse_grain(x, v, m, r, GRID, method=method)
    occ = f.mass_density > 0
    assert occ.sum() > GRID.n_voxels // 2
    np.testing.assert_allclose(f.velocity[occ], np.tile(c, (occ.sum(), 1)), rtol=1e-12)
    assert (f.velocity[~occ] == 0).all()
    assert f.temperature.max() <= 1e-12 * (c @ c)
    fs = coarse_grain(x, v, m, r, GRID, method=method, stress=True)
    assert np.abs(fs.temperature).max() <= 1e-24 + 1e-14 * (c @ c)
    assert np.abs(fs.kinetic_stress).max() <= 1e-10


def test_two_particles_temperature_and_stress_known():
    g = GridSpec((0, 0, 0), (1, 1, 1), (1, 1, 1))
    x = np.array([[0.5, 0.5, 0.5], [0.4, 0.6, 0.5]])
    v = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    m = np.array([1.0, 3.0])
    r = np.array([0.1, 0.1])
    for stress in (False, True):
        f = coarse_grain(x, v, m, r, g, stress=stress)
        np.testing.assert_allclose(f.velocity[0], [-0.5, 0, 0])
        # <|v-u|^2> = (1 * 1.5^2 + 3 * 0.5^2) / 4 = 0.75
        np.testing.assert_allclose(f.temperature[0], 0.75, rtol=1e-12)
    np.testing.assert_allclose(f.kinetic_stress[0], np.diag([3.0, 0, 0]), atol=1e-12)
    np.testing.assert_allclose(f.mass_density[0], 4.0)


def test_gaussian_normalisation_matches_truncated_kernel():
    g = GridSpec((0, 0, 0), (4, 4, 4), (40, 40, 40))
    x = np.array([[2.013, 1.977, 2.031]])
    for R, tol in ((0.1, 3e-3), (0.2, 3e-4)):
        f = coarse_grain(x, np.zeros((1, 3)), [2.0], None, g, method="gaussian", R=R)
        np.testing.assert_allclose(f.total_mass(g), 2.0, rtol=1e-12)  # truncation accounted for
        d2 = ((g.centres() - x) ** 2).sum(1)
        phi = (np.sqrt(2 * np.pi) * R) ** -3 * np.exp(-d2 / (2 * R * R))
        inside = d2 <= 9 * R * R
        assert (f.mass_density[~inside] == 0).all()
        np.testing.assert_allclose(f.mass_density[inside], 2.0 * phi[inside] / TRUNCATED_GAUSSIAN_MASS,
                                   rtol=tol)


def test_gaussian_near_edge_drops_the_outside_share_consistently():
    g = GridSpec((0, 0, 0), (2, 2, 2), (10, 10, 10))
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.5, 2.5, (200, 3))
    v = rng.normal(size=(200, 3))
    m = rng.uniform(1, 2, 200)
    f = coarse_grain(x, v, m, None, g, method="gaussian", R=0.25)
    frac = inside_fraction(x, None, g, method="gaussian", R=0.25)
    assert frac.min() == 0.0 and frac.max() == pytest.approx(1.0)
    np.testing.assert_allclose(f.total_mass(g), m @ frac, rtol=1e-12)
    np.testing.assert_allclose(f.total_momentum(g), (m * frac) @ v, rtol=1e-11, atol=1e-10)
    deep = ((x > 0.75) & (x < 1.25)).all(1)
    np.testing.assert_allclose(frac[deep], 1.0, rtol=1e-12)


def test_empty_input():
    f = coarse_grain(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), GRID)
    assert f.mass_density.shape == (GRID.n_voxels,) and not f.mass_density.any()
    assert f.velocity.shape == (GRID.n_voxels, 3) and not f.velocity.any()
    assert not f.occupancy.any() and not f.temperature.any()
    fg = coarse_grain([], [], [], None, GRID, method="gaussian")
    assert not fg.mass_density.any()


def test_single_particle_and_point_particle():
    g = GridSpec((0, 0, 0), (1, 1, 1), (2, 2, 2))
    v = np.array([[1.0, 2.0, 3.0]])
    f = coarse_grain([[0.25, 0.25, 0.75]], v, [5.0], [0.1], g)
    k = (0 * 2 + 0) * 2 + 1
    np.testing.assert_allclose(f.mass_density[k], 5.0 / g.voxel_volume)
    assert f.mass_density.sum() == f.mass_density[k]
    np.testing.assert_allclose(f.velocity[k], v[0])
    assert f.occupancy.sum() == 1 and f.occupancy[k]
    # a box centred on the grid's middle point is shared equally by all 8 voxels
    f = coarse_grain([[0.5, 0.5, 0.5]], v, [8.0], [0.2], g)
    np.testing.assert_allclose(f.mass_density * g.voxel_volume, np.ones(8), rtol=1e-12)
    # r = 0 is a point: all of it in the containing voxel; on the upper face it is outside
    f = coarse_grain([[0.5, 0.1, 0.9]], v, [2.0], [0.0], g)
    assert f.mass_density[(1 * 2 + 0) * 2 + 1] == 2.0 / g.voxel_volume
    f = coarse_grain([[1.0, 0.1, 0.9]], v, [2.0], [0.0], g)
    assert not f.mass_density.any()


def test_body_frame_needs_origin_and_is_translation_invariant():
    g = GridSpec((-0.5, -1.25, 0.0), (1.0, 2.5, 1.0), (8, 5, 8), frame="body:blade")
    rng = np.random.default_rng(4)
    x = rng.uniform(-0.6, 1.6, (300, 3))
    v = rng.normal(size=(300, 3))
    m = np.full(300, 1.3)
    r = np.full(300, 0.05)
    with pytest.raises(ValueError, match="origin"):
        coarse_grain(x, v, m, r, g)
    body = np.array([0.5, 1.25, 0.2])
    f1 = coarse_grain(x, v, m, r, g, origin=g.world_origin(body))
    d = np.array([10.25, -3.0, 0.5])
    f2 = coarse_grain(x + d, v, m, r, g, origin=g.world_origin(body + d))
    np.testing.assert_allclose(f2.mass_density, f1.mass_density, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(f2.velocity, f1.velocity, rtol=1e-8, atol=1e-9)
    assert f1.mass_density.sum() > 0


def test_workspace_is_reused_and_matches_fresh_call():
    rng = np.random.default_rng(5)
    ws = CGFields.empty(GRID)
    arrays_before = [id(a) for a in (ws.mass_density, ws.velocity, ws.occupancy, ws.temperature)]
    for _ in range(3):
        x = np.asarray(GRID.origin) + rng.uniform(0, 1, (50, 3)) * np.asarray(GRID.extent)
        v = rng.normal(size=(50, 3))
        out = coarse_grain(x, v, 1.0, 0.1, GRID, out=ws, occupancy_threshold=0.5)
        ref = coarse_grain(x, v, 1.0, 0.1, GRID, occupancy_threshold=0.5, check=False)
        assert out is ws
        np.testing.assert_array_equal(out.mass_density, ref.mass_density)
        np.testing.assert_array_equal(out.velocity, ref.velocity)
        np.testing.assert_array_equal(out.occupancy, ref.mass_density > 0.5)
    assert arrays_before == [id(a) for a in (ws.mass_density, ws.velocity, ws.occupancy, ws.temperature)]
    with pytest.raises(ValueError, match="stress"):
        coarse_grain(x, v, 1.0, 0.1, GRID, out=ws, stress=True)


@pytest.mark.parametrize("chunks", [1, 2, 3, 7])
def test_parallel_deposit_equals_the_serial_one(chunks):
    """heaviside_deposit_parallel: the same sums as the serial kernel up to summation order, for
    any chunk count (chunks larger than the thread count just run in turn)."""
    from granrom.core.cg import kernels as K

    rng = np.random.default_rng(11)
    n = 2000
    x = np.asarray(GRID.origin) + rng.uniform(-0.1, 1.1, (n, 3)) * np.asarray(GRID.extent)
    v, m, r = rng.normal(size=(n, 3)), rng.uniform(0.5, 2.0, n), rng.uniform(0.0, 0.4, n)
    o, h = np.asarray(GRID.origin), np.asarray(GRID.voxel_size)
    ref, acc = np.zeros((GRID.n_voxels, 5)), np.full((GRID.n_voxels, 5), np.nan)
    K.heaviside_deposit(x, v, m, r, o, h, *GRID.shape, ref)
    K.heaviside_deposit_parallel(x, v, m, r, o, h, *GRID.shape, acc, np.full((chunks, GRID.n_voxels, 5), np.nan))
    np.testing.assert_allclose(acc, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_large_inputs_take_the_parallel_deposit(monkeypatch):
    import granrom.core.cg.fields as C

    rng = np.random.default_rng(12)
    x = np.asarray(GRID.origin) + rng.uniform(0, 1, (500, 3)) * np.asarray(GRID.extent)
    v = rng.normal(size=(500, 3))
    serial = coarse_grain(x, v, 1.0, 0.1, GRID)
    monkeypatch.setattr(C, "PARALLEL_MIN_PARTICLES", 100)
    monkeypatch.setattr(C, "_deposit_threads", lambda n: 3 if n >= C.PARALLEL_MIN_PARTICLES else 1)
    ws = CGFields.empty(GRID)
    par = coarse_grain(x, v, 1.0, 0.1, GRID, out=ws)
    assert ws._part is not None and ws._part.shape == (3, GRID.n_voxels, 5)
    np.testing.assert_allclose(par.mass_density, serial.mass_density, rtol=1e-12)
    np.testing.assert_allclose(par.velocity, serial.velocity, rtol=1e-10, atol=1e-12)


def test_occupancy_threshold():
    rho = np.array([0.0, 10.0, 75.0, 76.0, 1500.0])
    assert bulk_threshold(1500.0, 0.05) == 75.0
    np.testing.assert_array_equal(occupancy(rho, 75.0), [False, False, False, True, True])
    np.testing.assert_array_equal(occupancy(rho), [False, True, True, True, True])
    with pytest.raises(ValueError):
        occupancy(rho, -1)


@pytest.mark.parametrize("bad", [
    dict(x=np.zeros((3, 2))), dict(v=np.zeros((2, 3))), dict(mass=-np.ones(3)),
    dict(radius=-np.ones(3)), dict(x=np.full((3, 3), np.nan)), dict(method="cubic"),
    dict(method="gaussian", R=0.0), dict(occupancy_threshold=-1.0),
])
def test_bad_input_raises_value_error(bad):
    kw = dict(x=np.zeros((3, 3)), v=np.zeros((3, 3)), mass=np.ones(3), radius=np.ones(3) * 0.1,
              grid=GRID)
    kw.update(bad)
    with pytest.raises(ValueError):
        coarse_grain(**kw)


@settings(max_examples=30, deadline=None)
@given(levels=arrays(np.int64, (6, 3), elements=st.integers(0, 4)),
       noise=arrays(np.float64, (6, 3), elements=st.floats(-0.49, 0.49)))
def test_height_map_round_trip(levels, noise):
    o, hz = GRID.origin[2], GRID.voxel_size[2]
    h = o + levels * hz                     # on voxel faces: exact round trip
    occ = occupancy_from_height(h, GRID)
    assert occ.dtype == bool and occ.shape == (GRID.n_voxels,)
    np.testing.assert_allclose(surface_height(occ, GRID), h, atol=1e-12)
    # off the faces, the centre rule rounds to the nearest face
    h2 = np.clip(h + noise * hz, o, o + GRID.extent[2])
    np.testing.assert_allclose(surface_height(occupancy_from_height(h2, GRID), GRID), h, atol=1e-12)
    # fraction mode is exact for any height inside the grid
    frac = occupancy_from_height(h2, GRID, mode="fraction")
    assert frac.min() >= 0 and frac.max() <= 1
    np.testing.assert_allclose(fill_height(frac, GRID), h2, atol=1e-12)


def test_surface_from_particles_and_fields():
    g = GridSpec((0, 0, 0), (2, 1, 2), (2, 1, 4))
    x = np.array([[0.5, 0.5, 0.3], [0.5, 0.5, 0.9], [1.5, 0.5, 1.9], [3.0, 0.5, 1.0]])
    r = np.array([0.1, 0.05, 0.5, 0.1])
    hp = particle_surface_height(x, r, g)
    np.testing.assert_allclose(hp, [[0.95], [2.0]])     # second column clipped at the top
    f = coarse_grain(x, np.zeros((4, 3)), 1.0, r, g)
    hs = surface_height(f.occupancy, g)
    np.testing.assert_allclose(hs, [[1.0], [2.0]])
    np.testing.assert_allclose(surface_height(np.zeros(g.n_voxels, bool), g, empty=np.nan),
                               [[np.nan], [np.nan]])
    with pytest.raises(ValueError):
        occupancy_from_height(np.zeros((3, 3)), g)


def test_bench_cg_command_writes_cases(tmp_path, capsys):
    import json

    from granrom.core.cli import main

    out = tmp_path / "cg.json"
    assert main(["bench", "cg", "--n", "2000", "--repeats", "2", "--gaussian-repeats", "1",
                 "--json", str(out)]) == 0
    cases = json.loads(out.read_text())["cases"]
    assert {c["method"] for c in cases} >= {"heaviside", "gaussian"}
    assert {c["grid"] for c in cases} == {"pile 40x3x25", "blade 8x5x8"}
    for c in cases:
        assert c["n_particles"] == 2000 and c["ms_per_call"] > 0
        assert 0.3 < c["mass_inside_fraction"] < 0.8   # particles spread 10 % beyond each face
    assert "heaviside" in capsys.readouterr().out
