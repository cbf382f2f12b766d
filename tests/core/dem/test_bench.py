"""`granrom bench dem` machinery on a tiny bed (speed is not asserted: benchmarks print tables)."""
import pytest

from granrom.core.dem import bench

pytestmark = pytest.mark.slow  # benchmark runs in subprocesses


def test_bench_runs_repeats_and_keeps_the_fastest(tmp_path):
    res = bench.run([150], [1], steps=20, cache=str(tmp_path), repeat=2, cases=("settled",))
    (case,) = res["cases"]
    assert case["engine"] == "granrom" and case["n"] == 150 and case["threads"] == 1
    assert len(case["repeats"]) == 2 and case["particle_steps_per_s"] == max(case["repeats"]) > 0
    assert case["contacts_per_particle"] > 0
    assert res["ratio_vs_lammps_1thread"] is None
    assert case["wait_policy"] == res["wait_policy"] == "active"


def test_bench_case_runs_in_its_own_process_with_the_wait_policy(tmp_path):
    res = bench.run([150], [2], steps=10, cache=str(tmp_path), wait_policy="passive", cases=("collapse",))
    (case,) = res["cases"]
    assert case["case"] == "collapse" and case["dt"] == bench.DT <= res["stable_dt"]
    assert case["threads"] == 2 and case["wait_policy"] == "passive" and case["particle_steps_per_s"] > 0
    with pytest.raises(ValueError, match="wait_policy"):
        bench.time_granrom_isolated("unused.h5", 1, 10, wait_policy="spin")
    assert "coeff_restitution" in res["lammps_keywords"]["pair_coeff"] and res["beds"][150]["v_max"] < 1e-3


def test_lammps_input_matches_the_material():
    """Every keyword of the LAMMPS side is the bench material's: coeff_restitution, SDS rolling
    with the absolute stiffness/damping, limit_damping, the same step and skin."""
    m = bench.MATERIAL
    assert m.restitution_model == "lammps" and m.rolling_model == "sds" and m.limit_damping
    kw = bench.lammps_keywords()
    pc = kw["pair_coeff"]
    for word in ("hertz/material", "tangential mindlin NULL 1", "rolling sds", "damping coeff_restitution",
                 "limit_damping", f"{bench.KR:.17g}", f"{bench.GR:.17g}"):
        assert word in pc
    assert kw["timestep"] == bench.DT and kw["neighbor"].startswith("0.02")
    inp = bench.lammps_input("bed.data", 3.3, 100, case="collapse")
    assert "xplane 0.0 NULL" in inp and "timestep" in inp
