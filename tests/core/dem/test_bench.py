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


def test_flowing_case_runs_the_collapse_lead_untimed_in_both_engines():
    inp = bench.lammps_input("bed.data", 3.3, 100, case="flowing")
    assert "xplane 0.0 NULL" in inp and f"run {bench.REST_STEPS + bench.FLOW_LEAD}\nrun 100" in inp
    assert f"run {bench.REST_STEPS}\nrun 100" in bench.lammps_input("bed.data", 3.3, 100, case="collapse")
    assert bench.box_walls(3.3, "flowing").count == bench.box_walls(3.3, "collapse").count == 4


def test_merge_keeps_the_fastest_run_per_case_and_recomputes_the_ratios():
    def case(engine, rate, cpu, threads=1):
        return {"engine": engine, "case": "settled", "n": 10, "threads": threads, "steps": 5,
                "particle_steps_per_s": rate, "cpu_seconds": cpu}

    common = {"dt": bench.DT, "material": {}, "lammps_keywords": {}, "wait_policy": "passive"}
    a = dict(common, cases=[case("granrom", 3.0, 1.0), case("lammps", 1.0, 3.0)], beds={10: {}})
    b = dict(common, cases=[case("granrom", 5.0, 1.2), case("granrom", 4.0, 1.0, threads=2)], beds={})
    res = bench.merge([a, b])
    g1 = [c for c in res["cases"] if c["engine"] == "granrom" and c["threads"] == 1]
    assert len(g1) == 1 and g1[0]["particle_steps_per_s"] == 5.0 and g1[0]["repeats"] == [3.0, 5.0]
    assert res["ratio_vs_lammps"]["settled"]["10"] == {"1": 5.0, "2": 4.0}
    assert res["ratio_vs_lammps_cpu_1thread"]["settled"]["10"] == 3.0 / 1.2
    with pytest.raises(ValueError, match="dt"):
        bench.merge([a, dict(b, dt=1.0)])
