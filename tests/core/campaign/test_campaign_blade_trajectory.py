"""Blade trajectory runs: lower into the bed while moving, push, raise, reverse (kind
``blade-trajectory``), with the blade's vertical velocity as a second control."""
import numpy as np
import pytest

from granrom.core.campaign.runner import Campaign
from granrom.core.campaign.plans import plan, profile, trajectory_phases
from granrom.core.samples import read_samples

CONTROLS = ("blade_velocity", "blade_vertical_velocity")


def _forward_travel(phases):
    return sum(d * max(vx, 0.0) for d, vx, _ in phases)


def test_trajectory_phases_reach_depth_and_fit_the_bed():
    ph = trajectory_phases(start_height=0.1, lower_duration=1.0, lower_speed=1.0, push_depth=0.15,
                           push_speed=1.0, push_duration=5.0, raise_speed=0.5, raise_vx=0.0,
                           raise_height=0.25, reverse_speed=1.0, reverse_duration=0.3, travel_max=2.0)
    (tl, vl, vzl), (tp, vp, vzp), (tr, vxr, vzr), (tb, vb, vzb) = ph
    assert tl * vzl == pytest.approx(-0.25)          # from 0.1 above to 0.15 below the surface
    assert vzp == 0.0 and vzb == 0.0 and vb < 0.0
    assert tr * vzr == pytest.approx(0.15 + 0.25)    # back up to 0.25 m above the surface
    assert tp < 5.0 and _forward_travel(ph) == pytest.approx(2.0)  # the push was shortened to fit
    short = trajectory_phases(0.1, 1.0, 1.0, 0.15, 1.0, 0.3, 0.5, 0.0, 0.25, 1.0, 0.0, travel_max=2.0)
    assert len(short) == 3 and short[1][0] == pytest.approx(0.3)  # fits: kept, no reverse phase


def test_standard_plan_has_trajectory_runs_with_two_controls():
    prof = profile("blade", "standard")
    specs = plan("blade", prof, seed=0)
    traj = [s for s in specs if s.kind == "blade-trajectory"]
    assert len(traj) == prof.trajectory_runs > 0
    assert len(specs) == prof.runs + prof.trajectory_runs
    assert len({s.run_id for s in specs}) == len(specs)
    assert len({s.params["run_index"] for s in specs}) == len(specs)
    assert all(s.params["controls"] == list(CONTROLS) for s in specs)
    depths = []
    for s in traj:
        ph = s.params["phases"]
        h0, d = s.params["start_height"], s.params["push_depth"]
        assert ph[0][0] * ph[0][2] == pytest.approx(-(h0 + d))   # lowering ends at the push depth
        assert _forward_travel(ph) <= 2.7                       # the co-moving grid stays off the end wall
        depths.append(d)
    assert min(depths) < 0.1 < 0.15 < max(depths) <= prof.push_depth[1]  # around the standard 0.15 m


def test_quick_trajectory_run(tmp_path):
    prof = profile("blade", "quick", runs=0, trajectory_runs=1, controls=CONTROLS, start_height=(0.02, 0.03),
                   lower_duration=(0.15, 0.2), push_depth=(0.04, 0.06), push_duration=(0.1, 0.15),
                   raise_speed=(0.7, 0.75), raise_height=0.0, reverse_duration=(0.0, 0.0))
    specs = plan("blade", prof, seed=1)
    assert [s.kind for s in specs] == ["blade-trajectory"]
    summary = Campaign(tmp_path, specs).run(workers=1, progress=False)
    assert summary["done"] == 1, summary
    ss = read_samples(tmp_path / "runs")
    assert list(ss.control_names) == list(CONTROLS)
    assert list(ss.force_names) == ["blade_fx", "blade_fy", "blade_fz"]
    assert len(ss) >= 2 and np.all(np.isfinite(ss.F)) and np.all(np.isfinite(ss.U))
    ph = specs[0].params["phases"]
    # the first sample is inside the lowering phase: its controls are that phase's velocities
    assert ss.J[0, 0] == pytest.approx(ph[0][1], rel=1e-4)
    assert ss.J[0, 1] == pytest.approx(ph[0][2], rel=1e-4)
    # the vertical velocity varies over the run (lowering, then push at 0 and/or raise)
    assert ss.J[:, 1].max() > ss.J[0, 1] + 1e-3
    # quasi-static reaction: no inertial impulse, the weight (about m g) holds the blade up
    assert np.all(np.abs(ss.F) < 1e5)
    res = Campaign(tmp_path, specs).summary()
    assert res["done"] == 1


def test_long_push_extension_adds_longer_pushes_under_new_ids():
    std = plan("blade", profile("blade", "standard"), seed=0)
    ext = plan("blade", profile("blade", "long-push"), seed=1)
    assert not {s.run_id for s in std} & {s.run_id for s in ext}
    assert not {s.params["run_index"] for s in std} & {s.params["run_index"] for s in ext}

    def mean_push(specs):
        return np.mean([s.params["phases"][1][0] for s in specs if s.kind == "blade-trajectory"])

    assert mean_push(ext) > mean_push(std)
    assert all(_forward_travel(s.params["phases"]) <= 2.7 for s in ext)


def test_near_standard_extension_stays_at_the_standard_trajectorys_conditions():
    """The ``near-standard`` runs (seed 2) have new ids, push at 0.8-1.2 m/s and 0.1-0.2 m depth
    (around the standard trajectory's 1 m/s and 0.15 m), lower at 0.8-1.2 m/s and raise straight up."""
    prof = profile("blade", "near-standard")
    ext = plan("blade", prof, seed=2)
    others = plan("blade", profile("blade", "standard"), seed=0) + plan("blade", profile("blade", "long-push"), seed=1)
    assert len(ext) == prof.trajectory_runs > 0 and all(s.kind == "blade-trajectory" for s in ext)
    assert not {s.run_id for s in others} & {s.run_id for s in ext}
    assert not {s.params["run_index"] for s in others} & {s.params["run_index"] for s in ext}
    for s in ext:
        (tl, vl, vzl), (tp, vp, vzp), (tr, vxr, vzr) = s.params["phases"][:3]
        assert 0.8 <= vp <= 1.2 and 0.1 <= s.params["push_depth"] <= 0.2 and vzp == 0.0
        assert 0.8 <= tl <= 1.2 and vl <= 1.2 and vzl < 0.0
        assert vxr == 0.0 and 0.4 <= vzr <= 0.6
        assert _forward_travel(s.params["phases"]) <= 2.7
    long_push = [s for s in plan("blade", profile("blade", "long-push"), seed=1)]
    assert np.mean([s.params["phases"][1][0] for s in ext]) > np.mean([s.params["phases"][1][0] for s in long_push])


def test_raise_forward_fraction_default_keeps_half_of_the_raises_moving():
    traj = [s for s in plan("blade", profile("blade", "standard"), seed=0) if s.kind == "blade-trajectory"]
    moving = np.mean([s.params["phases"][2][1] > 0 for s in traj])
    assert 0.35 < moving < 0.65


def test_matched_push_lowers_at_the_push_speed():
    """``matched-push`` (seed 4): as near-standard, but the lowering's vx equals the push's (no
    horizontal velocity step at the start of the push, as in the standard trajectory)."""
    prof = profile("blade", "matched-push")
    ext = plan("blade", prof, seed=4)
    others = plan("blade", profile("blade", "near-standard"), seed=2) + plan("blade", profile("blade", "near-standard"), seed=3)
    assert len(ext) == prof.trajectory_runs > 0
    assert not {s.run_id for s in others} & {s.run_id for s in ext}
    assert all(s.params["phases"][0][1] == pytest.approx(s.params["phases"][1][1]) for s in ext)
    near = plan("blade", profile("blade", "near-standard"), seed=4)
    assert any(abs(s.params["phases"][0][1] - s.params["phases"][1][1]) > 0.05 for s in near)


def test_standard_exact_runs_the_standard_trajectory_on_new_beds():
    """``standard-exact`` (seed 10): the standard trajectory's own phases, one run per bed, on
    beds that are not the benchmark's (0-5) and not another profile's."""
    from granrom.core.scene.spec import load_scene_spec

    prof = profile("blade", "standard-exact")
    ext = plan("blade", prof, seed=10)
    lo, hi = prof.standard_beds
    assert len(ext) == hi - lo > 0 and all(s.kind == "blade-trajectory" for s in ext)
    beds = [s.params["bed_seed"] for s in ext]
    assert len(set(beds)) == len(beds) and min(beds) > 5
    std = load_scene_spec("blade", scale=prof.scale).trajectory_phases()
    for s in ext:
        assert s.params["phases"] == [list(p) for p in std]
        assert s.params["start_height"] == 0.1 and s.params["push_depth"] == 0.15
        assert s.params["controls"] == list(CONTROLS)
    others = (plan("blade", profile("blade", "standard"), seed=0) + plan("blade", profile("blade", "long-push"), seed=1)
              + plan("blade", profile("blade", "near-standard"), seed=2)
              + plan("blade", profile("blade", "near-standard"), seed=3))
    assert not {s.run_id for s in others} & {s.run_id for s in ext}
    assert not {s.params["run_index"] for s in others} & {s.params["run_index"] for s in ext}
    assert not set(beds) & {s.params["bed_seed"] for s in others}
    # the other profiles have no standard-trajectory runs
    assert not any(s.run_id.split("-", 1)[-1].startswith("standard-") for s in others)
