"""`granrom bench dem` machinery on a tiny bed (speed is not asserted: benchmarks print tables)."""
import pytest

from granrom.core.dem import bench

pytestmark = pytest.mark.slow  # benchmark runs in subprocesses


def test_bench_runs_repeats_and_keeps_the_fastest(tmp_path):
    res = bench.run([150], [1], steps=20, cache=str(tmp_path), repeat=2)
    (case,) = res["cases"]
    assert case["engine"] == "granrom" and case["n"] == 150 and case["threads"] == 1
    assert len(case["repeats"]) == 2 and case["particle_steps_per_s"] == max(case["repeats"]) > 0
    assert case["contacts_per_particle"] > 0
    assert res["ratio_vs_lammps_1thread"] is None
    assert case["wait_policy"] == res["wait_policy"] == "active"


def test_bench_case_runs_in_its_own_process_with_the_wait_policy(tmp_path):
    res = bench.run([150], [2], steps=10, cache=str(tmp_path), wait_policy="passive")
    (case,) = res["cases"]
    assert case["threads"] == 2 and case["wait_policy"] == "passive" and case["particle_steps_per_s"] > 0
    with pytest.raises(ValueError, match="wait_policy"):
        bench.time_granrom_isolated("unused.h5", 1, 10, wait_policy="spin")
