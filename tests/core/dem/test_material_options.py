"""Material options for the LAMMPS conventions (issue 19.2): restitution convention, SDS rolling
with absolute stiffness and damping, limit_damping. Defaults stay granrom's own."""
import numpy as np
import pytest

from granrom.core.dem import validate as V
from granrom.core.dem.contact_law import contact_parameters, damping_constant, lammps_damping_constant
from granrom.core.dem.simulation import Simulation
from granrom.core.dem.state import Material, Particles


def test_lammps_restitution_convention_gives_lammps_rebound():
    """LAMMPS's closed form rebounds at 0.25 for a set 0.1 (issue 19's two-sphere test gave
    0.2525); granrom's calibrated default at 0.1."""
    assert lammps_damping_constant(0.1) == pytest.approx(1.3219, abs=1e-4)
    assert damping_constant(0.1) / lammps_damping_constant(0.1) == pytest.approx(2.1, abs=0.05)
    for model, e_expect, tol in (("calibrated", 0.1, 0.003), ("lammps", 0.2525, 0.01)):
        mat = Material(restitution=0.1, friction=0.0, rolling_friction=0.0, restitution_model=model)
        _, _, _, e = V._impact(mat, 0.05, 2.0, wall=False, steps_per_contact=200)
        assert e == pytest.approx(e_expect, abs=tol)


def test_default_law_array_and_options():
    d = contact_parameters(Material())
    law = d.law
    assert law[4] == 1.0 and law[6] == 0.0 and law[8] == 1.0 and law[9] == 0.0 and law[10] == 1.0
    s = contact_parameters(Material(rolling_model="sds", rolling_stiffness=2e5, rolling_damping=30.0,
                                    limit_damping=False))
    assert s.law[4] == 0.0 and s.law[5] == 0.0 and s.law[6] == 2e5 and s.law[7] == pytest.approx(5e-6)
    assert s.law[8] == 0.0 and s.law[9] == 30.0 and s.law[10] == 0.0
    assert s.rolling_k(123.0) == 2e5 and s.rolling_gamma(7.0) == 30.0
    with pytest.raises(ValueError):
        contact_parameters(Material(rolling_model="twisting"))
    with pytest.raises(ValueError):
        contact_parameters(Material(restitution_model="hooke"))


def _rolling_sphere(mat):
    """A sphere rolling on a floor with a spin; returns its spin after 0.02 s."""
    r = 0.05
    z = r - 2e-5
    p = Particles.from_arrays(np.array([[0, 0, z]]), np.array([r]), mat.density, v=np.array([[0.5, 0, 0]]))
    p.w[0] = (0, 0.5 / r, 0)
    sim = Simulation(p, mat, V._floor(0.5, 0.2), dt=2e-5, threads=1)
    sim.run(0.02)
    return p.w[0, 1]


def test_sds_rolling_stiffness_is_absolute():
    """With SDS the rolling torque builds up with the absolute stiffness: a tiny k_r barely slows
    the rolling in 0.02 s, the default (k_r = k_t) holds it at the limit mu_r F_n r."""
    soft = _rolling_sphere(Material(rolling_model="sds", rolling_stiffness=1.0, rolling_damping=0.0))
    default = _rolling_sphere(Material())
    assert soft > default
    assert soft == pytest.approx(10.0, rel=2e-3)


def test_limit_damping_off_lets_the_dashpot_pull():
    """Without limit_damping the total normal force of a separating contact goes negative."""
    r = 0.05
    for clip in (True, False):
        mat = Material(restitution=0.1, friction=0.0, rolling_friction=0.0, limit_damping=clip)
        p = Particles.from_arrays(np.array([[0, 0, 0], [2 * r - 1e-4, 0, 0]]), np.array([r, r]), mat.density,
                                  v=np.array([[-0.5, 0, 0], [0.5, 0, 0]]))
        sim = Simulation(p, mat, gravity=(0, 0, 0), dt=1e-5, threads=1)
        sim.step(1)
        fx = p.f[1, 0]  # on the sphere moving away (+x): attraction pulls it back (-x)
        assert (fx >= 0.0) if clip else (fx < 0.0)
