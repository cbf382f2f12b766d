"""A quick pile campaign end to end: initial states, discharges, samples readable as one dataset."""
import json

import numpy as np

from granrom.core.campaign.runner import Campaign
from granrom.core.campaign.plans import plan, profile
from granrom.core.samples import read_samples


def test_quick_pile_campaign(tmp_path):
    prof = profile("pile", "quick", runs=2, n_initial=1)
    specs = plan("pile", prof, seed=3)
    assert [s.phase for s in specs] == [0, 1, 1]
    summary = Campaign(tmp_path, specs, meta={"scene": "pile"}).run(workers=1, progress=False)
    assert summary["done"] == 3, json.loads((tmp_path / "manifest.json").read_text())
    ss = read_samples(tmp_path / "runs")  # the state file of phase 0 is skipped, samples are read
    assert len(ss) >= 2
    assert ss.control_names == ["outlet_velocity"] or list(ss.control_names) == ["outlet_velocity"]
    nv = ss.grid.n_voxels
    assert ss.P.shape == (len(ss), nv) and ss.U.shape == (len(ss), nv, 3)
    assert np.all(np.isfinite(ss.U)) and ss.P.sum() > 0
    # each discharge keeps its own run index and its constant control
    assert len(set(ss.run.tolist())) == 2
    for r in set(ss.run.tolist()):
        j = ss.J[ss.run == r, 0]
        assert np.allclose(j, j[0]) and 0.0 <= j[0] <= prof.j_max


def test_cli_transient_and_sample_time_override_the_profile(tmp_path, capsys):
    """``granrom campaign --transient --sample-time`` reach every discharge run's parameters
    (plan only); values that are not times are refused with a clear message."""
    import json

    import pytest

    from granrom.core.cli import main as cli

    out = tmp_path / "c"
    assert cli(["campaign", "pile", "--out", str(out), "--profile", "quick", "--transient", "0",
                "--sample-time", "0.25", "--plan-only"]) == 0
    runs = json.loads((out / "manifest.json").read_text())["runs"]
    dis = [r["spec"] for r in runs if r["spec"]["kind"] == "pile-discharge"]
    assert dis and all(r["params"]["transient"] == 0.0 and r["params"]["sample_time"] == 0.25 for r in dis)
    for bad in (["--transient", "-1"], ["--sample-time", "0"], ["--sample-time", "nan"]):
        with pytest.raises(SystemExit, match="must be a finite number"):
            cli(["campaign", "pile", "--out", str(tmp_path / "d"), "--profile", "quick", "--plan-only", *bad])
