"""The stall probe (`granrom bench stalls`): classification of slow ticks and a short run."""
from __future__ import annotations

import json

import pytest

from granrom.server.bench import stalls as P


@pytest.mark.parametrize("kw, cause", [
    (dict(nivcsw=1, majflt=3, steal=2), "preempted"),   # a context switch explains the rest
    (dict(majflt=1), "faulting"),
    (dict(minflt=500), "faulting"),
    (dict(steal=1), "steal"),
    (dict(wall=0.020, cpu=0.004), "blocked"),
    (dict(wall=0.020, cpu=0.019), "cpu_slow"),
    (dict(wall=0.005, cpu=0.0045), "other"),
])
def test_slow_ticks_are_classified_by_what_the_thread_saw(kw, cause):
    args = dict(wall=0.02, cpu=0.019, cpu_median=0.004, minflt=0, majflt=0, nivcsw=0, steal=0)
    args.update(kw)
    assert P.classify(**args) == cause


def test_short_probe_reports_every_tick_and_explains_each_slow_one(tmp_path):
    res = P.run(seconds=0.5, rate_hz=60.0, work_ms=0.5, priority=0)
    assert res["ticks"] == 30 and res["scheduling"] == "other"
    assert 0 < res["work_ms"]["p50"] <= res["work_ms"]["p99"] <= res["work_ms"]["max"]
    assert res["iterations"] > 0 and res["missed"] >= 0
    assert res["slow"] == len(res["slow_ticks"]) == sum(res["by_cause"].values())
    assert all(t["wall_ms"] > res["slow_factor"] * res["work_ms"]["p50"] * 0.999 for t in res["slow_ticks"])
    json.dumps(res)  # JSON-ready
    assert "stall probe: 30 ticks" in P.format_table(res)


@pytest.mark.parametrize("kw", [dict(seconds=0), dict(rate_hz=-1), dict(slow_factor=1.0)])
def test_bad_arguments_are_refused(kw):
    with pytest.raises(ValueError):
        P.run(**{**dict(seconds=0.1, work_ms=0.1, priority=0), **kw})
    with pytest.raises(ValueError):
        P.calibrate(0.0)
