"""`granrom bench dem` machinery on a tiny bed (speed is not asserted: benchmarks print tables)."""
from granrom.core.dem import bench


def test_bench_runs_repeats_and_keeps_the_fastest(tmp_path):
    res = bench.run([150], [1], steps=20, cache=str(tmp_path), repeat=2)
    (case,) = res["cases"]
    assert case["engine"] == "granrom" and case["n"] == 150 and case["threads"] == 1
    assert len(case["repeats"]) == 2 and case["particle_steps_per_s"] == max(case["repeats"]) > 0
    assert case["contacts_per_particle"] > 0
    assert res["ratio_vs_lammps_1thread"] is None
