"""The held-out profile generator: seeded, deterministic, inside / beyond the training range as
stated, blade trajectories on the bed, and seeds no campaign derives."""
from __future__ import annotations

import numpy as np
import pytest

from granrom.core.profiles.heldout import (HELDOUT_INDEX_SPAN, HELDOUT_SEED_OFFSET, blade_profile, heldout_profiles,
                                           pile_profile, profile_seed)
from granrom.core.scene.spec import load_scene_spec


def test_deterministic_and_different_per_seed():
    a = pile_profile(0, 1, j_range=(0.006, 0.469))
    b = pile_profile(0, 1, j_range=(0.006, 0.469))
    c = pile_profile(1, 1, j_range=(0.006, 0.469))
    np.testing.assert_array_equal(a.values["outlet_velocity"], b.values["outlet_velocity"])
    assert not np.array_equal(a.t, c.t) or not np.array_equal(a.values["outlet_velocity"], c.values["outlet_velocity"])


def test_pile_kinds_and_ranges():
    lo, hi = 0.006, 0.469
    spec = load_scene_spec("pile", scale=0.25)
    ps = heldout_profiles("pile", 12, seed=5, duration=20.0, j_range=(lo, hi))
    assert [p.meta["kind"] for p in ps[:3]] == ["smooth", "step", "fill-discharge"]
    for p in ps:
        j0, j1 = p.range("outlet_velocity")
        assert p.duration == pytest.approx(20.0)
        assert j0 >= (0.0 if p.meta["kind"] == "fill-discharge" else lo)  # the fill may close the outlet
        if p.meta["beyond"]:
            assert j1 == pytest.approx(1.2 * hi)       # up to 20 % beyond, reached
        else:
            assert j1 <= hi + 1e-12
        if p.meta["kind"] == "fill-discharge":
            r = p.values["emitter_rate"]
            assert r[0] > 0 and r[-1] == 0 and r.max() <= spec.emitter_rate_max_eff
            x0, x1 = spec.emitter_x_range
            assert np.all((p.values["emitter_x"] >= x0) & (p.values["emitter_x"] <= x1))
    assert sum(p.meta["beyond"] for p in ps) == 6


def test_blade_trajectories_stay_on_the_bed_and_inside_the_limits():
    spec = load_scene_spec("blade", scale=0.25)
    travel_max = spec.bed_length - spec.grid_extent[0] - 0.1 - spec.start_x
    for i in range(12):
        p = blade_profile(2, i)
        t, vx, vz = p.t, p.values["blade_velocity"], p.values["blade_vertical_velocity"]
        dt = np.diff(t)
        x = np.concatenate([[0.0], np.cumsum(vx[:-1] * dt)])
        z = np.concatenate([[0.0], np.cumsum(vz[:-1] * dt)])
        assert x.max() <= travel_max + 1e-9 and x.min() >= -spec.start_x
        depth = -z.min() - spec.start_height
        top = 1.2 * spec.depth_max if p.meta["beyond"] else spec.depth_max
        assert 0.0 < depth <= top + 1e-9 and z[-1] == pytest.approx(0.0, abs=1e-9)   # back at the start height
        assert vx.max() <= (1.2 * spec.blade_velocity_max if p.meta["beyond"] else spec.blade_velocity_max) + 1e-9
        t0, t1 = p.meta["t_push"]
        assert 0 < t0 < t1 < p.duration


def _campaign_seeds(campaign_seed: int, k_max: int) -> set[int]:
    """Every seed ``granrom.core.campaign.plans`` derives from a campaign seed, for run numbers
    below ``k_max`` (run seeds, run indices, Latin-hypercube and bed seeds)."""
    s, k = campaign_seed, np.arange(k_max)
    out = set((s * 1000 + k).tolist()) | set((s * 1000 + 500 + k).tolist()) | set((s * 10000 + k).tolist())
    out |= {s + i for i in range(8)} | set(range(s, s + k_max))
    return out


def test_seed_space_is_disjoint_from_every_campaign():
    from granrom.core.campaign.plans import PROFILES, plan

    # the real plans of the campaigns the shipped models came from (and a few more seeds)
    seen = set()
    for prof in PROFILES.values():
        for scene, pr in prof.items():
            for seed in (0, 1, 2, 3, 4, 10, 100):
                for r in plan(scene, pr, seed):
                    seen.add(int(r.seed))
                    seen.add(int(r.params.get("run_index", 0)))
                    seen.add(int(r.params.get("bed_seed", 0)))
    assert seen <= _campaign_seeds(0, 10**6) | set().union(*(_campaign_seeds(s, 2000) for s in (1, 2, 3, 4, 10, 100)))
    # the campaign formulas for campaign seeds 0..10^4 (run numbers < 10^4) stay below the offset
    top = 10**4 * 10000 + 10**4
    assert top < HELDOUT_SEED_OFFSET
    held = {profile_seed(s, i) for s in range(0, 10**4 + 1, 97) for i in range(0, 200, 7)}
    assert min(held) >= HELDOUT_SEED_OFFSET and not (held & seen)
    assert profile_seed(0, 0) == HELDOUT_SEED_OFFSET and profile_seed(1, 0) == HELDOUT_SEED_OFFSET + HELDOUT_INDEX_SPAN
    with pytest.raises(ValueError):
        profile_seed(0, HELDOUT_INDEX_SPAN)
