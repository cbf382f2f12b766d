"""A quick blade campaign: pushes at LHS (velocity, depth) plus a run above the bed."""
import numpy as np
import pytest

from granrom.core.campaign.runner import Campaign
from granrom.core.campaign.plans import plan, profile
from granrom.core.samples import read_samples


def test_plan_blade_has_above_bed_runs():
    prof = profile("blade", "standard")
    specs = [s for s in plan("blade", prof, seed=0) if s.kind == "blade-push"]
    depths = np.array([s.params["depth"] for s in specs])
    v = np.array([s.params["blade_velocity"] for s in specs])
    assert len(specs) == prof.runs
    assert np.sum(depths < 0) == round(prof.above_fraction * prof.runs)  # blade above the bed
    assert depths.max() <= prof.depth_max and v.min() >= 0 and v.max() <= prof.v_max


@pytest.mark.slow
def test_quick_blade_campaign(tmp_path):
    prof = profile("blade", "quick", runs=2)
    specs = plan("blade", prof, seed=1)
    summary = Campaign(tmp_path, specs).run(workers=1, progress=False)
    assert summary["done"] == 2, summary
    ss = read_samples(tmp_path / "runs")
    assert list(ss.force_names) == ["blade_fx", "blade_fy", "blade_fz"]
    assert ss.grid.body == "blade" and ss.grid.shape[0] == 8 and ss.grid.shape[2] == 8
    assert len(ss) >= 2 and np.all(np.isfinite(ss.F)) and np.all(np.isfinite(ss.U))
    # the constant control of each run is its blade velocity
    for r in set(ss.run.tolist()):
        j = ss.J[ss.run == r, 0]
        assert np.allclose(j, j[0])
    # both runs cut into the bed: the bed resists the push, so the reaction pushes forward (+x).
    # (The vertical reaction is the blade's weight, 1962 N, less the bed's push up on the blade's
    # edge; a blade 5 mm into the top layer at 1.4 m/s is pushed up by more than its weight, so its
    # sign is no invariant.)
    assert np.all(np.array([s.params["depth"] for s in specs]) > 0)
    assert np.all(ss.F[:, 0] > 0)
