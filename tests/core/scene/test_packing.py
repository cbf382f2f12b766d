"""Packing of initial states without a resolved DEM run (granrom.core.scene.packing)."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from granrom.core.scene.geometry import distance_to_walls, inside_hopper, pile_walls
from granrom.core.scene.packing import pack_blade_bed, pack_pile, pack_spheres, pile_fill_mass
from granrom.core.scene.spec import load_scene_spec

TOL = 1e-9


def max_overlap(x, r):
    pairs = cKDTree(x).query_pairs(2 * r.max(), output_type="ndarray")
    if len(pairs) == 0:
        return -np.inf
    d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    return float(np.max(r[pairs[:, 0]] + r[pairs[:, 1]] - d))


def test_pile_count_no_overlap_inside_hopper():
    spec = load_scene_spec("pile", scale=0.25)
    p = pack_pile(spec, n=1500, seed=3)
    x, r = p.x[: p.n], p.radius[: p.n]
    assert p.n == 1500
    assert max_overlap(x, r) <= TOL
    assert inside_hopper(spec, x, r).all()
    assert distance_to_walls(pile_walls(spec), x, r).min() >= -TOL
    assert (x[:, 2] >= r - TOL).all()  # above the outlet plane
    assert set(np.unique(np.round(2 * r, 6))) <= set(np.round(spec.diameters, 6))
    assert np.all(p.v[: p.n] == 0)


def test_pile_mass_and_fill():
    spec = load_scene_spec("pile", scale=0.25)
    p = pack_pile(spec, mass=2000.0, seed=1)
    m = float(p.mass[: p.n].sum())
    assert 2000.0 <= m <= 2000.0 + 2500 * np.pi / 6 * 0.3**3 + 1e-9  # at most one particle over
    q = pack_pile(spec, fill=0.3, seed=1)
    assert q.mass[: q.n].sum() == pytest.approx(pile_fill_mass(spec, 0.3), rel=0.02)
    # a larger fill reaches higher
    r = pack_pile(spec, fill=0.6, seed=1)
    assert np.percentile(r.x[: r.n, 2], 90) > np.percentile(q.x[: q.n, 2], 90)


def test_pile_heap_is_higher_at_its_peak():
    spec = load_scene_spec("pile", scale=0.25)
    p = pack_pile(spec, n=1200, heap_angle_deg=30.0, heap_x=0.0, seed=2)
    x = p.x[: p.n]
    centre = x[np.abs(x[:, 0]) < 0.5, 2].max()
    side = x[np.abs(x[:, 0]) > 1.5, 2]
    assert side.size == 0 or side.max() < centre


def test_blade_bed_flat_and_clear_of_blade():
    from granrom.core.scene.geometry import blade_bodies_and_walls

    spec = load_scene_spec("blade", scale=0.25, bed_thickness=0.3, bed_front_margin=0.6)
    _, walls = blade_bodies_and_walls(spec, np.array([spec.start_x, 0.0, 0.15]))  # blade in the bed
    p, surf = pack_blade_bed(spec, walls=walls, seed=0)
    x, r = p.x[: p.n], p.radius[: p.n]
    assert max_overlap(x, r) <= TOL
    assert distance_to_walls(walls, x, r).min() >= -TOL
    assert (x[:, 0] >= r - TOL).all() and (x[:, 0] <= spec.bed_length - r + TOL).all()
    assert (np.abs(x[:, 1]) <= 0.5 * spec.bed_width_eff - r + TOL).all()
    assert 0.3 - 0.8 * 0.1 <= surf <= 0.3 + 1e-9  # flat, within a lattice layer below the thickness
    solid = float(np.sum(4 / 3 * np.pi * r**3))
    assert 0.35 <= solid / (spec.bed_length * spec.bed_width_eff * surf) <= 0.65  # 0.6 in the bulk, less at walls


def test_pack_spheres_errors():
    with pytest.raises(ValueError):
        pack_spheres(np.array([0.1, -0.1]), (0, 0, 0), (1, 1, 1))
    with pytest.raises(ValueError, match="do not fit"):
        pack_spheres(np.full(500, 0.1), (0, 0, 0), (1, 1, 1), top=lambda x, y: np.full(np.shape(x), 1.0))
    with pytest.raises(ValueError):
        pack_pile(load_scene_spec("pile", scale=0.25), n=10, mass=5.0)
