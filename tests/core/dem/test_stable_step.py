"""Issue 19: the stable step covers the damped rotational modes; a resting bed at the largest
step the engine accepts does not gain energy, and at issue 19's 2e-4 s (accepted before) it does."""
import numba
import numpy as np
import pytest

from granrom.core.dem import validate as V
from granrom.core.dem.contact_law import contact_parameters
from granrom.core.dem.stability import contact_spectrum
from granrom.core.dem.state import Material
from granrom.core.dem.timestep import rotational_limit, single_contact_limit, stable_dt

slow_without_jit = pytest.mark.skipif(numba.config.DISABLE_JIT, reason="thousands of DEM steps: JIT only")


@pytest.fixture(scope="module")
def bed():
    return V.settled_small_bed(6, 6, seed=3, settle_time=8.0)


def _check(rows, passed=True):
    assert rows and all(r["passed"] == passed for r in rows), V.format_table(rows)


@slow_without_jit
def test_resting_bed_at_the_accepted_step_gains_no_energy(bed):
    _check(V.resting_bed(hold_steps=2500, settled=bed))


@slow_without_jit
def test_resting_bed_checks_fail_at_2e_4(bed):
    """The step of issue 19 (accepted before): rotational and kinetic energy grow, and the bed
    either sinks or the floor's share of the weight drifts. Which of the last two shows depends on
    the platform (the unstable small bed is chaotic): on one machine (numba 0.68, AMD EPYC) it
    sank 0.045 mm, inside the check's 0.05 mm, while the floor force drifted; on another (numba
    0.68.1, numpy 2.4.6, AMD EPYC) the floor force ended within 0.4 % and the bed sank 0.36 mm.
    The energy checks fail by orders of magnitude on both."""
    rows = V.resting_bed(hold_steps=2500, dt=2e-4, settled=bed)
    by = {r["name"].split(": ")[1]: r for r in rows}
    assert not by["rotational energy gain, max over 2nd half (J)"]["passed"], V.format_table(rows)
    assert not by["kinetic energy gain, max over 2nd half (J)"]["passed"]
    assert not (by["floor force / weight, end vs start"]["passed"] and by["mean height change (mm)"]["passed"]), \
        V.format_table(rows)


def test_2e_4_is_refused_for_the_bench_material():
    _check(V.rejected_step(2e-4))


def test_a_priori_limit_is_below_the_measured_spectrum(bed):
    """The a-priori bound (smallest sphere in a cage of 4 wall-like contacts) lies below the
    limit of the linearised contacts of the settled bed (all springs sticking)."""
    s = contact_spectrum(bed)
    assert s.pairs > 100 and s.walls > 10
    assert bed.stable_dt() < s.stable_dt < 2e-4


def test_rotational_limit_follows_the_damping():
    """The damped rotational limit is ~2/c: it scales with 1/damping, and the LAMMPS restitution
    convention (a weaker damping for the same e) allows a longer step; the single-contact limit
    (rotation coupled, rolling included) is below the old one-contact estimate's 4.5e-4 s."""
    m = Material()
    p = contact_parameters(m)
    base = rotational_limit(0.05, m, p, 1.0)
    half = rotational_limit(0.05, m, contact_parameters(m, tangential_damping=0.5), 1.0)
    assert half > 1.3 * base
    lm = Material(restitution_model="lammps")
    assert rotational_limit(0.05, lm, contact_parameters(lm), 1.0) > 1.7 * base
    assert single_contact_limit(0.05, m, p, 1.0) < 2e-4
    assert stable_dt(0.05, m, p, 1.0) == pytest.approx(base)
    # smaller spheres, shorter steps (c ~ 1/r)
    assert rotational_limit(0.025, m, p, 1.0) < 0.6 * base
