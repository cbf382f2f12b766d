"""Scene specs (loading, overrides, scaling record) and polydisperse size generation."""
import json

import numpy as np
import pytest

from granrom.core.scene.sizes import SizeDistribution, mass_fractions_of
from granrom.core.scene.spec import BladeSpec, PileSpec, load_scene_spec, spec_from_dict, spec_to_dict, spec_to_json


def test_mass_fractions_converge_to_target():
    sd = SizeDistribution((0.1, 0.16, 0.22, 0.3), (0.3, 0.5, 0.15, 0.05))
    rng = np.random.default_rng(1)
    errs = []
    for n in (500, 5000, 50000):
        f = mass_fractions_of(sd.sample(n, rng), sd.diameters)
        errs.append(np.abs(f - np.array(sd.mass_fractions)).max())
    assert errs[-1] < 0.01
    assert errs[-1] < errs[0]


def test_sample_mass_reaches_total():
    sd = SizeDistribution((0.1, 0.3), (0.5, 0.5))
    d = sd.sample_mass(1000.0, 2500.0, np.random.default_rng(0))
    m = 2500.0 * np.pi / 6 * d**3
    assert m.sum() >= 1000.0 and m[:-1].sum() < 1000.0


def test_bad_distribution_raises():
    with pytest.raises(ValueError, match="sum to 1"):
        SizeDistribution((0.1, 0.2), (0.5, 0.6))
    with pytest.raises(ValueError, match="as many"):
        SizeDistribution((0.1, 0.2), (1.0,))


def test_pile_spec_paper_numbers_at_scale_1():
    s = load_scene_spec("pile")
    g = s.grid()
    assert g.extent == (24.0, 1.9, 15.0) and g.shape == (40, 3, 25)
    assert s.outlet_width_eff == 1.9 and s.plateau_width_eff == 19.9 and s.depth_eff == 1.9
    assert s.hopper_height == pytest.approx(9.0 * np.tan(np.radians(48.0)))
    assert s.material.density == 2500 and s.material.youngs_modulus == 1e8
    assert s.control_names == ("outlet_velocity",)


def test_blade_spec_paper_numbers_at_scale_1():
    s = load_scene_spec("blade")
    g = s.grid()
    assert g.extent == (1.0, 2.5, 1.0) and g.shape == (8, 5, 8) and g.frame == "body:blade"
    assert s.blade_width_eff == 1.6 and s.bend_angle_deg == 35.0
    ph = s.trajectory_phases()
    # lowered to the push depth during the first phase
    assert ph[0][0] * ph[0][2] == pytest.approx(-(s.start_height + s.push_depth))
    assert ph[1][1] == 1.0 and ph[1][2] == 0.0


def test_scale_and_floors_recorded():
    s = load_scene_spec("pile", scale=0.2)
    assert s.outlet_width_eff == pytest.approx(4 * 0.3)  # floor: 4 largest diameters
    assert s.plateau_width_eff == pytest.approx(0.2 * 19.9)
    rec = spec_to_dict(s)["scaled"]
    assert rec["outlet_width"] == {"base": 1.9, "effective": s.outlet_width_eff}
    # the grid keeps its voxel size (0.6 m), so voxel counts shrink with the extent
    assert np.allclose(s.grid().voxel_size[[0, 2]], 0.6, rtol=0.1)
    b = load_scene_spec("blade", scale=0.25)
    assert b.blade_width_eff == pytest.approx(0.4)
    assert b.push_duration_eff == pytest.approx(1.25)


def test_overrides_and_round_trip(tmp_path):
    s = load_scene_spec("blade", scale=0.5, bed_thickness=0.3, material={"restitution": 0.2})
    assert isinstance(s, BladeSpec) and s.bed_thickness == 0.3 and s.material.restitution == 0.2
    assert s.material.friction == 0.5
    p = tmp_path / "b.json"
    p.write_text(spec_to_json(s))
    assert load_scene_spec(p) == s
    t = tmp_path / "p.toml"
    t.write_text('scene = "pile"\nscale = 0.4\ndiameters = [0.1, 0.2]\nmass_fractions = [0.5, 0.5]\n'
                 '[material]\nfriction = 0.4\n')
    ps = load_scene_spec(t, emitter_every=0.05)
    assert isinstance(ps, PileSpec) and ps.scale == 0.4 and ps.diameters == (0.1, 0.2)
    assert ps.material.friction == 0.4 and ps.emitter_every == 0.05
    assert spec_from_dict(json.loads(spec_to_json(ps))) == ps


def test_bad_specs_raise():
    with pytest.raises(ValueError, match="unknown PileSpec field"):
        load_scene_spec("pile", outlet_widht=2.0)
    with pytest.raises(ValueError, match="scale"):
        load_scene_spec("pile", scale=-1)
    with pytest.raises(FileNotFoundError):
        load_scene_spec("no-such-scene")
    with pytest.raises(ValueError, match="unknown material"):
        load_scene_spec("pile", material={"elasticity": 1})
