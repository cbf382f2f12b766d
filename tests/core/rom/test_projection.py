"""The divergence-free correction of the predicted field (issue 15's packing lever)."""
import numpy as np
import pytest

from granrom.core.rom.projection import divergence, divergence_free

H = np.array([0.6, 0.6, 0.6])
SHAPE = (10, 3, 6)


def _block(top=4):
    occ = np.zeros(SHAPE, bool)
    occ[:, :, :top] = True
    return occ


def test_a_compacting_column_becomes_a_translating_one():
    """u_z = -(0.1 + 0.2 z): the top moves down faster than the bottom (the bulk compacts).
    Projected: no divergence left, and the bottom's outflow (the grid boundary) is kept."""
    occ = _block()
    z = (np.arange(SHAPE[2]) + 0.5) * H[2]
    u = np.zeros(SHAPE + (3,))
    u[..., 2] = -(0.1 + 0.2 * z)[None, None, :]
    assert np.abs(divergence(u, occ, H)[occ]).max() == pytest.approx(0.2)
    v = divergence_free(u, occ, H)
    assert np.abs(divergence(v, occ, H)[occ]).max() < 1e-6
    assert np.allclose(v[:, :, 0, 2], u[:, :, 0, 2])       # the bottom voxels' outflow is kept
    assert np.allclose(v[..., :2][occ], 0.0, atol=1e-9)    # no sideways flow appears
    assert np.array_equal(v[~occ], u[~occ])                 # empty voxels keep the prediction


def test_a_divergence_free_field_is_unchanged_and_out_may_alias():
    occ = _block()
    occ[3:7, :, 4] = True  # a heap on top
    u = np.zeros(SHAPE + (3,))
    u[..., 2] = -1.0
    u[..., 0] = 0.25
    v = divergence_free(u, occ, H)
    assert np.allclose(v, u, atol=1e-12)
    w = u.copy()
    assert divergence_free(w, occ, H, out=w) is w and np.allclose(w, u, atol=1e-12)


def test_lateral_convergence_is_turned_upward():
    """Material converging toward x = 3 m with nowhere to go but up: the projection halves the
    divergence of the voxel field and lifts the material (the surface rises instead of packing)."""
    occ = _block()
    x = (np.arange(SHAPE[0]) + 0.5) * H[0]
    u = np.zeros(SHAPE + (3,))
    u[..., 0] = -0.3 * (x - 3.0)[:, None, None]
    v = divergence_free(u, occ, H)
    assert np.abs(divergence(v, occ, H)[occ]).max() < 0.6 * np.abs(divergence(u, occ, H)[occ]).max()
    assert v[..., 2][occ].max() > 0.1


def test_empty_and_full_grids():
    u = np.random.default_rng(1).normal(size=SHAPE + (3,))
    assert np.array_equal(divergence_free(u, np.zeros(SHAPE, bool), H), u)
    v = divergence_free(u, np.ones(SHAPE, bool), H)  # no free surface: pressure up to a constant
    assert np.all(np.isfinite(v))
    assert np.abs(divergence(v, np.ones(SHAPE, bool), H)).max() < np.abs(divergence(u, np.ones(SHAPE, bool), H)).max()


def test_the_cached_projector_matches_and_refactorises_only_on_a_new_occupancy():
    from granrom.core.rom.projection import DivergenceFree

    rng = np.random.default_rng(2)
    proj = DivergenceFree(H)
    occ = _block()
    for k in range(3):
        u = rng.normal(size=SHAPE + (3,))
        assert np.allclose(proj(u, occ), divergence_free(u, occ, H), atol=1e-12)
    assert proj.factorisations == 1
    occ[0, 0, 4] = True
    proj(u, occ)
    assert proj.factorisations == 2


def test_closed_wall_voxels_carry_no_flux_and_the_flow_turns_along_them():
    """A field pushing the material sideways into a wall (solid voxels at x >= 4.8 m): with the
    walls closed, no flux crosses the faces to the wall and the divergence this makes at the wall
    drops (not to zero: the voxel field is the mean of its faces, module doc); without, the wall
    is a free surface and the flux into it stays."""
    occ = np.zeros(SHAPE, bool)
    occ[:8, :, :3] = True
    solid = np.zeros(SHAPE, bool)
    solid[8:, :, :] = True
    u = np.zeros(SHAPE + (3,))
    u[..., 0] = 0.2
    v = divergence_free(u, occ, H, solid=solid)
    d0 = np.abs(divergence(u, occ, H, solid=solid)[occ]).max()
    assert d0 == pytest.approx(0.2 / 0.6)
    assert np.abs(divergence(v, occ, H, solid=solid)[occ]).max() < 0.3 * d0
    # the last occupied column's face flux to the wall is zero: its own x velocity is half the
    # inner face's, and the material goes up instead
    assert np.all(v[7, :, :3, 0] < 0.5 * 0.2 + 1e-9)
    assert v[..., 2][occ].max() > 0.01
    w = divergence_free(u, occ, H)                 # open: the flux into the wall stays
    assert np.allclose(w[7, :, :3, 0], 0.2)


def test_bottom_flux_sets_the_outflow_and_solid_voxels_of_the_hopper():
    from granrom.core.rom.projection import DivergenceFree, solid_voxels
    from granrom.core.scene.scene import build_scene
    from granrom.core.scene.spec import load_scene_spec

    occ = _block()
    u = np.zeros(SHAPE + (3,))
    bottom = np.full(SHAPE[:2], np.nan)
    bottom[4:6, :] = -0.3                           # an opening under two columns
    v = DivergenceFree(H)(u, occ, bottom_flux=bottom)
    assert np.all(np.isfinite(v))
    # the bottom voxels over the opening move down, the others stay put at the floor
    assert np.all(v[4:6, :, 0, 2] < -0.1) and np.allclose(v[:3, :, 0, 2], v[:3, :, 0, 2].mean(), atol=0.2)
    spec = load_scene_spec("pile", scale=0.25)
    sc = build_scene(spec, seed=0)
    s = solid_voxels(sc.grid, sc.sim.walls)
    assert s.shape == sc.grid.shape and not s[4:6].any()    # nothing solid over the outlet
    assert s[0, :, 0].all() and not s[:, :, -1].any()       # under the inclined walls; the top is open
