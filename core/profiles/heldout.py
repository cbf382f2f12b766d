"""A seeded generator of held-out control profiles: controls no campaign trained on.

``heldout_profiles(scene, k, seed, scale)`` returns ``k`` profiles; profile ``i`` of seed ``S``
depends only on (scene, S, i, scale, the ranges), and is drawn from
``numpy.random.default_rng(profile_seed(S, i))`` with

    profile_seed(S, i) = HELDOUT_SEED_OFFSET + S * HELDOUT_INDEX_SPAN + i      (HELDOUT_SEED_OFFSET = 10**12)

Every seed a campaign derives (``granrom.core.campaign.plans``: run seeds ``seed * 1000 + k``
and ``seed * 1000 + 500 + k``, run indices ``seed * 10000 + k``, Latin-hypercube seeds
``seed + 0..7``, bed seeds) is below 10**9 for campaign seeds up to 10**5 and k < 10**4, so the
two seed spaces never meet (tests/core/profiles/test_heldout.py checks it).

Pile (controls ``outlet_velocity``, and for ``fill-discharge`` also ``emitter_rate``,
``emitter_x``), from a filled hopper; ``j_range`` is the model's training range of the outlet
velocity (its envelope), ``beyond`` (0.2) how far above its top the "beyond" profiles go:

* ``smooth``: a sum of three sinusoids (periods 3-15 s) sampled every 0.5 s, linear, scaled to
  [a, top] with a random a in the lower 40 % of the range;
* ``step``: levels held 1.5-5 s, uniform in [lo, top] (a "beyond" profile visits the top);
* ``fill-discharge``: inflow first (30-80 % of the emitter's maximum rate for 15-35 % of the
  duration, the emitter moving across the plateau, the outlet closed or slow), then stepwise
  discharge levels; step interpolation.

The kinds cycle with the index (smooth, step, fill-discharge); profiles with ``(i // 3)`` odd
are "beyond": their top is ``(1 + beyond) * j_max`` instead of ``j_max``.

Blade (controls ``blade_velocity``, ``blade_vertical_velocity``; step profiles from phases): the
standard trajectory's structure (lower while moving, push, raise, reverse) with its numbers
drawn around the standard ones: lowering 0.7-1.4 s, push depth 0.08-0.2 m, push speed 0.7-1.3
m/s, push length 0.6-1.6 times the standard's, raise at 0.35-0.7 m/s, reverse at 0.6-1.4 m/s for
0.5-1.5 times the standard's. ``two-speed`` profiles (odd i) split the push into two halves
with different speeds and a depth change of up to 0.05 m between them. "Beyond" profiles
(``(i // 2)`` odd): push speed up to ``(1 + beyond) * blade_velocity_max`` (the training range's
top), push depth up to ``(1 + beyond) * depth_max``. The forward travel is capped to stay on the
bed (as the campaign's trajectory runs: ``bed_length - grid x extent - 0.1 - start_x``).
"""
from __future__ import annotations

import math

import numpy as np

from granrom.core.profiles import Profile, phases_profile

HELDOUT_SEED_OFFSET = 10**12
HELDOUT_INDEX_SPAN = 10**6
PILE_KINDS = ("smooth", "step", "fill-discharge")
BLADE_KINDS = ("phases", "two-speed")

__all__ = ["HELDOUT_SEED_OFFSET", "HELDOUT_INDEX_SPAN", "profile_seed", "heldout_profile", "heldout_profiles",
           "pile_profile", "blade_profile"]


def profile_seed(seed: int, index: int) -> int:
    """The random seed of held-out profile ``index`` of generator seed ``seed`` (see module doc)."""
    seed, index = int(seed), int(index)
    if seed < 0 or not 0 <= index < HELDOUT_INDEX_SPAN:
        raise ValueError(f"held-out seed must be >= 0 and index in [0, {HELDOUT_INDEX_SPAN}), got {seed}, {index}")
    return HELDOUT_SEED_OFFSET + seed * HELDOUT_INDEX_SPAN + index


def _spec(scene: str, scale: float, spec=None):
    if spec is not None:
        return spec
    from granrom.core.scene.spec import load_scene_spec

    return load_scene_spec(scene, scale=scale)


def pile_profile(seed: int, index: int, scale: float = 0.25, duration: float = 20.0,
                 j_range: tuple[float, float] | None = None, beyond: float = 0.2, spec=None) -> Profile:
    """Held-out pile profile ``index`` of ``seed`` (see module doc); ``j_range`` (m/s) defaults
    to the scene's training range [0, outlet_velocity_max]."""
    sp = _spec("pile", scale, spec)
    rng = np.random.default_rng(profile_seed(seed, index))
    lo, hi = (0.0, float(sp.outlet_velocity_max)) if j_range is None else (float(j_range[0]), float(j_range[1]))
    lo = max(lo, 0.0)
    kind = PILE_KINDS[index % len(PILE_KINDS)]
    out_of_range = (index // len(PILE_KINDS)) % 2 == 1
    top = hi * (1.0 + beyond) if out_of_range else hi
    floor_ = lo + 0.1 * (hi - lo)  # keep the outlet moving (a closed outlet is not a discharge)
    meta = {"generator": "heldout-pile", "seed": int(seed), "index": int(index), "rng_seed": profile_seed(seed, index),
            "kind": kind, "beyond": bool(out_of_range), "j_range": [lo, hi], "j_top": top, "scale": float(sp.scale)}
    name = f"heldout-pile-{seed}-{index}"
    if kind == "smooth":
        t = np.arange(0.0, duration + 1e-9, 0.5)
        s = np.zeros_like(t)
        for _ in range(3):
            period = rng.uniform(3.0, 15.0)
            s += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
        s = (s - s.min()) / max(float(np.ptp(s)), 1e-12)
        a = floor_ + rng.uniform(0.0, 0.4) * (hi - floor_)
        j = a + (top - a) * s
        return Profile(name, t, {"outlet_velocity": j}, interp="linear", meta=meta)
    if kind == "step":
        t, j = [0.0], [rng.uniform(floor_, top)]
        while True:
            nt = t[-1] + rng.uniform(1.5, 5.0)
            if nt >= duration - 0.5:
                break
            t.append(nt)
            j.append(rng.uniform(floor_, top))
        if out_of_range:  # visit the top once
            j[int(rng.integers(len(j)))] = top
        t.append(duration)
        j.append(j[-1])
        return Profile(name, np.asarray(t), {"outlet_velocity": np.asarray(j)}, interp="previous", meta=meta)
    # fill-discharge: inflow, then discharge
    x0, x1 = sp.emitter_x_range
    rate = rng.uniform(0.3, 0.8) * sp.emitter_rate_max_eff
    t_fill = rng.uniform(0.15, 0.35) * duration
    n_fill = int(rng.integers(2, 5))
    t = list(np.linspace(0.0, t_fill, n_fill + 1)[:-1])
    rates = [rate] * n_fill
    xs = list(x0 + (x1 - x0) * rng.uniform(0.1, 0.9, n_fill))
    j_fill = 0.0 if rng.uniform() < 0.5 else rng.uniform(floor_, lo + 0.3 * (hi - lo))
    js = [j_fill] * n_fill
    tt = t_fill
    while tt < duration - 0.5:
        t.append(tt)
        rates.append(0.0)
        xs.append(0.0)
        js.append(rng.uniform(floor_, top))
        tt += rng.uniform(2.0, 6.0)
    if out_of_range:
        js[n_fill + int(rng.integers(len(js) - n_fill))] = top
    t.append(duration)
    rates.append(0.0)
    xs.append(0.0)
    js.append(js[-1])
    meta.update(fill_rate=rate, fill_time=t_fill, fill_outlet_velocity=j_fill)
    return Profile(name, np.asarray(t), {"outlet_velocity": np.asarray(js), "emitter_rate": np.asarray(rates),
                                         "emitter_x": np.clip(np.asarray(xs), x0, x1)}, interp="previous", meta=meta)


def _travel_max(sp) -> float:
    return float(sp.bed_length - sp.grid_extent[0] - 0.1 - sp.start_x)


def blade_profile(seed: int, index: int, scale: float = 0.25, beyond: float = 0.2, spec=None) -> Profile:
    """Held-out blade trajectory ``index`` of ``seed`` (see module doc), as a step profile."""
    sp = _spec("blade", scale, spec)
    rng = np.random.default_rng(profile_seed(seed, index))
    kind = BLADE_KINDS[index % len(BLADE_KINDS)]
    out_of_range = (index // len(BLADE_KINDS)) % 2 == 1
    v_max, d_max = float(sp.blade_velocity_max), float(sp.depth_max)
    if out_of_range:
        v_push = rng.uniform(1.3, (1.0 + beyond) * v_max)
        depth = rng.uniform(d_max, (1.0 + beyond) * d_max)
    else:
        v_push = rng.uniform(0.7, 1.3)
        depth = rng.uniform(0.08, d_max)
    t_lower = rng.uniform(0.7, 1.4)
    v_lower = v_push * rng.uniform(0.8, 1.0)
    push_len = sp.push_speed * sp.push_duration_eff * rng.uniform(0.6, 1.6)
    travel = _travel_max(sp)
    x_lower = min(v_lower * t_lower, 0.5 * travel)
    v_lower = x_lower / t_lower
    push_len = max(0.05, min(push_len, travel - x_lower))
    vz_lower = -(sp.start_height + depth) / t_lower
    v_raise = rng.uniform(0.35, 0.7)
    v_rev = rng.uniform(0.6, 1.4)
    t_rev = sp.reverse_duration_eff * rng.uniform(0.5, 1.5)
    phases = [(t_lower, v_lower, vz_lower)]
    meta = {"generator": "heldout-blade", "seed": int(seed), "index": int(index), "rng_seed": profile_seed(seed, index),
            "kind": kind, "beyond": bool(out_of_range), "push_speed": v_push, "push_depth": depth,
            "push_length": push_len, "lower_duration": t_lower, "raise_speed": v_raise, "reverse_speed": v_rev,
            "reverse_duration": t_rev, "scale": float(sp.scale),
            "t_push": [t_lower, None]}
    if kind == "two-speed":
        v2 = v_push * rng.uniform(0.6, 1.0) if out_of_range else float(np.clip(v_push * rng.uniform(0.6, 1.4), 0.5, v_max))
        half = 0.5 * push_len
        t1, t2 = half / v_push, half / v2
        dz = rng.uniform(-0.05, 0.05)
        d_top = (1.0 + beyond) * d_max if out_of_range else d_max
        # stay in the bed (not on the floor), within the depth range, at least 0.05 m deep
        dz = float(np.clip(dz, max(-(sp.bed_thickness - depth) + 0.05, depth - d_top), depth - 0.05))
        # the depth change happens over the second half's first 40 %
        t2a = 0.4 * t2
        phases += [(t1, v_push, 0.0), (t2a, v2, dz / t2a), (t2 - t2a, v2, 0.0)]
        meta.update(second_speed=v2, depth_change=dz)
        t_push_end = t_lower + t1 + t2
        depth_end = depth - dz
    else:
        phases.append((push_len / v_push, v_push, 0.0))
        t_push_end = t_lower + push_len / v_push
        depth_end = depth
    t_raise = (sp.start_height + depth_end) / v_raise
    phases += [(t_raise, 0.0, v_raise), (t_rev, -v_rev, 0.0)]
    meta["t_push"] = [t_lower, t_push_end]
    return phases_profile(phases, f"heldout-blade-{seed}-{index}", meta=meta)


def heldout_profile(scene: str, seed: int, index: int, scale: float = 0.25, **kw) -> Profile:
    if scene == "pile":
        return pile_profile(seed, index, scale=scale, **kw)
    if scene == "blade":
        return blade_profile(seed, index, scale=scale, **kw)
    raise ValueError(f"held-out profiles exist for 'pile' and 'blade', got {scene!r}")


def heldout_profiles(scene: str, k: int, seed: int = 0, scale: float = 0.25, **kw) -> list[Profile]:
    """``k`` held-out profiles of ``scene`` (indices 0..k-1 of ``seed``)."""
    if k < 1:
        raise ValueError(f"need at least one profile, got {k}")
    return [heldout_profile(scene, seed, i, scale=scale, **kw) for i in range(int(k))]
