"""Campaign plans: which runs a pile or blade campaign makes, per profile.

As in the paper (section 5):

- pile: phase 0 builds ``n_initial`` initial states by filling the empty hopper with different
  emitter paths, mass rates and outlet velocities (so the surface profiles vary); phase 1 runs
  ``runs`` constant-outflow discharges (no inflow) whose (initial state, outlet velocity) pairs
  come from a Latin hypercube over [0, n_initial) x [0, j_max] (scipy.stats.qmc); the first
  transient is discarded and 1 s samples are taken from the rest.
- blade: ``runs`` pushes at constant velocity in [0, 1.5] m/s and cutting depth in [0, 0.2] m
  (Latin hypercube), plus ``above_fraction`` of the runs with the blade moving above the bed (no
  material in the grid) so the model learns the blade's weight; 1/6 s samples. And
  ``trajectory_runs`` runs that follow segments like the standard trajectory (paper Fig. 13a):
  start above the bed, lower into it while moving (various rates, speeds and depths), push at
  constant depth, raise (with or without forward motion), back up above the bed; the blade's
  vertical velocity is then a second control (``controls``).

Profiles (``quick`` for tests, seconds; ``standard`` sized for about 90 minutes per scene on two
cores — see docs/campaign.md for the measured counts; ``long-push`` and ``near-standard``, blade
only, extensions of a standard blade campaign with long pushes, the second at the standard
trajectory's conditions; ``matched-push``, near-standard lowering at the push's speed;
``standard-exact``, the standard trajectory itself on new beds, one run per bed) set the scale,
run counts and durations.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from granrom.core.campaign.runner import RunSpec, latin_hypercube


@dataclass(frozen=True)
class PileProfile:
    scale: float
    n_initial: int
    runs: int
    duration: float          # s of discharge per run (after the transient)
    transient: float = 2.0   # s discarded after opening the outlet
    sample_time: float = 1.0  # s per sample (paper: 1 s)
    snapshot_dt: float = 0.1  # s between snapshots inside a sample
    j_max: float = 0.5       # m/s, training range of the outlet velocity
    fill_fraction: tuple[float, float] = (0.35, 0.8)  # of the hopper volume
    rate_fraction: tuple[float, float] = (0.3, 1.0)   # of the emitter's maximum mass rate
    settle_time: float = 1.5
    # s; None = the engine's automatic step (1.5e-4 s before issue 19: above the damped
    # rotational limit of a resting polydisperse bed, ~8e-5 s measured, docs/dem.md)
    dt: float | None = None


@dataclass(frozen=True)
class BladeProfile:
    scale: float
    runs: int
    duration: float          # s of pushing per run (after the transient)
    transient: float = 0.25
    sample_time: float = 1.0 / 6.0
    snapshot_dt: float = 1.0 / 60.0
    v_max: float = 1.5
    depth_max: float = 0.2
    above_fraction: float = 0.1
    above_height: float = 0.3   # m above the bed surface for the empty-grid runs
    dt: float | None = None  # s; None = the engine's automatic step (1.5e-4 before issue 19: unstable)
    scene_overrides: dict = field(default_factory=dict)  # BladeSpec fields, e.g. a thinner bed
    # the model's controls (J); the vertical velocity is constant 0 in the pushes
    controls: tuple[str, ...] = ("blade_velocity",)
    # trajectory runs (kind ``blade-trajectory``): Latin hypercube over these ranges
    trajectory_runs: int = 0
    start_height: tuple[float, float] = (0.05, 0.2)     # m above the bed surface at the start
    lower_duration: tuple[float, float] = (0.4, 1.2)    # s to reach the cutting depth
    lower_speed: tuple[float, float] = (0.2, 1.5)       # m/s horizontal while lowering
    push_depth: tuple[float, float] = (0.03, 0.2)       # m
    push_speed: tuple[float, float] = (0.2, 1.5)        # m/s
    push_duration: tuple[float, float] = (0.2, 1.3)     # s (shortened so the travel fits the bed)
    raise_speed: tuple[float, float] = (0.25, 0.75)     # m/s upwards
    raise_height: float = 0.25                          # m above the surface at the end of the raise
    reverse_speed: tuple[float, float] = (0.2, 1.5)     # m/s backwards after the raise
    reverse_duration: tuple[float, float] = (0.0, 0.4)  # s
    travel_max: float | None = None  # m of forward travel; None = up to 0.1 m before the grid meets the end wall
    raise_forward_fraction: float = 0.5  # of the raises moving forward (the others straight up, as the standard)
    lower_at_push_speed: bool = False  # lower at the push's horizontal speed (as the standard trajectory: no vx step)
    # runs of the standard trajectory itself (BladeSpec.trajectory_phases at the profile's scale:
    # lower, push, raise, reverse, exact phases), one per bed, on the beds of seeds
    # range(*standard_beds) (kind ``blade-trajectory``, ids ``standard-bed<seed>``)
    standard_beds: tuple[int, int] = (0, 0)


PROFILES: dict[str, dict[str, object]] = {
    "quick": {
        "pile": PileProfile(scale=0.2, n_initial=2, runs=3, duration=1.0, transient=0.3, settle_time=0.3,
                            sample_time=0.5, fill_fraction=(0.04, 0.06)),
        "blade": BladeProfile(scale=0.25, runs=3, duration=0.34, transient=0.05,
                              scene_overrides={"bed_thickness": 0.3, "bed_front_margin": 0.6}),
    },
    "standard": {
        "pile": PileProfile(scale=0.25, n_initial=6, runs=30, duration=8.0, transient=1.5,
                            fill_fraction=(0.3, 0.65), rate_fraction=(0.8, 1.0)),
        # the engine's automatic step (dt=None), the one of the resolved reference runs: at
        # 1.5e-4 s the blade's reaction is about half of the reaction at smaller steps
        # (docs/campaign.md, "Time step")
        "blade": BladeProfile(scale=0.25, runs=30, duration=1.5, dt=None,
                              controls=("blade_velocity", "blade_vertical_velocity"), trajectory_runs=150),
    },
    # an extension of a standard blade campaign (run it with --seed 1 into the same folder):
    # trajectory runs around the standard trajectory's lowering and its long push (1.25 s at
    # 1 m/s and 0.15 m), where the heap grows taller than in the standard profile's shorter pushes
    "long-push": {
        "blade": BladeProfile(scale=0.25, runs=0, duration=1.5, dt=None,
                              controls=("blade_velocity", "blade_vertical_velocity"), trajectory_runs=40,
                              start_height=(0.05, 0.15), lower_duration=(0.6, 1.2), lower_speed=(0.6, 1.2),
                              push_depth=(0.1, 0.2), push_speed=(0.6, 1.4), push_duration=(1.0, 1.6),
                              reverse_duration=(0.0, 0.2)),
    },
    # a second extension (run it with --seed 2 into the same folder): trajectory runs at the
    # standard trajectory's own conditions (lowering about 1 s at about 1 m/s from 0.1 m above
    # the bed, push at 0.8-1.2 m/s and 0.1-0.2 m depth for 1.0-1.6 s, raise at about 0.5 m/s),
    # so the model sees more heaps as large as the standard push builds
    "near-standard": {
        "blade": BladeProfile(scale=0.25, runs=0, duration=1.5, dt=None,
                              controls=("blade_velocity", "blade_vertical_velocity"), trajectory_runs=50,
                              start_height=(0.05, 0.15), lower_duration=(0.8, 1.2), lower_speed=(0.8, 1.2),
                              push_depth=(0.1, 0.2), push_speed=(0.8, 1.2), push_duration=(1.0, 1.6),
                              raise_speed=(0.4, 0.6), raise_forward_fraction=0.0, reverse_duration=(0.0, 0.2)),
    },
    # the same with the lowering's horizontal speed equal to the push's, as in the standard
    # trajectory (--seed 4): a test of whether near-standard's horizontal velocity step at the
    # start of the push is why its pushes are weaker than the standard trajectory's (it is not:
    # models/README.md)
    # the standard trajectory itself (exact phases, paper Fig. 13a at scale 0.25) on 30 new beds
    # (bed seeds 10-39, none of the benchmark's beds 0-5), one run each (--seed 10 into a copy of
    # a standard folder): the standard trajectory pushes about 30% harder than the campaign's runs
    # around it (models/README.md), so the model sees it
    "standard-exact": {
        "blade": BladeProfile(scale=0.25, runs=0, duration=1.5, dt=None,
                              controls=("blade_velocity", "blade_vertical_velocity"), standard_beds=(10, 40)),
    },
    # the paper's full-width blade (scale 1: 1.6 m blade, 3.0 m wide bed; issue 14), at the
    # automatic step and a 2.5 m front margin (the 6 m push builds a heap about 1.7 m long; with
    # it the bed holds about 12,500 spheres).
    # "paper": pushes and trajectory runs on bed seed = --seed (use 100); "paper-exact": the
    # standard trajectory itself, one run per bed, beds 110-115 (the benchmark's beds 0-2 unseen)
    "paper": {
        # the scale-0.5 hopper of pile-fill-paper: initial states from nearly empty to nearly
        # full, outlet velocities up to 1.2 m/s (the schedule's 1 m/s plus 20 %), at the
        # engine's automatic step (the one of the resolved reference runs)
        "pile": PileProfile(scale=0.5, n_initial=10, runs=40, duration=6.0, transient=1.5,
                            j_max=1.2, fill_fraction=(0.05, 0.95), rate_fraction=(0.8, 1.0), dt=None),
        "blade": BladeProfile(scale=1.0, runs=16, duration=1.5, dt=None,
                              scene_overrides={"bed_front_margin": 2.5},
                              controls=("blade_velocity", "blade_vertical_velocity"), trajectory_runs=48),
    },
    "wide-fill": {
        # scale 0.25 with initial states from nearly empty to nearly full (the standard profile
        # spans 30-65 %): the held-out discharges drain the hopper below the standard fills
        "pile": PileProfile(scale=0.25, n_initial=8, runs=40, duration=8.0, transient=1.5,
                            fill_fraction=(0.1, 0.9), rate_fraction=(0.8, 1.0)),
    },
    "paper-exact": {
        "blade": BladeProfile(scale=1.0, runs=0, duration=1.5, dt=None,
                              scene_overrides={"bed_front_margin": 2.5},
                              controls=("blade_velocity", "blade_vertical_velocity"), standard_beds=(110, 116)),
    },
    "matched-push": {
        "blade": BladeProfile(scale=0.25, runs=0, duration=1.5, dt=None,
                              controls=("blade_velocity", "blade_vertical_velocity"), trajectory_runs=40,
                              start_height=(0.05, 0.15), lower_duration=(0.8, 1.2), lower_speed=(0.8, 1.2),
                              push_depth=(0.1, 0.2), push_speed=(0.8, 1.2), push_duration=(1.0, 1.6),
                              raise_speed=(0.4, 0.6), raise_forward_fraction=0.0, reverse_duration=(0.0, 0.2),
                              lower_at_push_speed=True),
    },
}


def profile(scene: str, name: str, **overrides) -> PileProfile | BladeProfile:
    """The named profile of ``scene`` with ``overrides`` (field=value) applied."""
    if name not in PROFILES:
        raise ValueError(f"unknown profile {name!r}; known: {sorted(PROFILES)}")
    if scene not in PROFILES[name]:
        raise ValueError(f"unknown scene {scene!r}; known: {sorted(PROFILES[name])}")
    prof = PROFILES[name][scene]
    return replace(prof, **{k: v for k, v in overrides.items() if v is not None})


def _overrides(prof) -> dict:
    out = dict(getattr(prof, "scene_overrides", {}) or {})
    if prof.dt is not None:
        out["dt"] = float(prof.dt)
    return out


def _prefix(seed: int) -> str:
    """Run-id prefix: campaigns with different seeds can share a folder (seed 0 has none)."""
    return "" if seed == 0 else f"s{seed}-"


def plan_pile(prof: PileProfile, seed: int = 0) -> list[RunSpec]:
    """Initial-state runs (phase 0) and discharge runs (phase 1) of a pile campaign.

    Runs of another ``seed`` have their own ids, so a second seed extends a campaign folder
    (a second Latin hypercube with its own initial states)."""
    pre = _prefix(seed)
    base = {"scene": "pile", "scale": prof.scale, "overrides": _overrides(prof)}
    specs: list[RunSpec] = []
    lhs = latin_hypercube(prof.n_initial, [prof.fill_fraction, prof.rate_fraction, (0.0, 1.0), (0.0, 1.0), (0.0, 1.0)],
                          seed=seed)
    for i, (fill, rate, a, b, open_frac) in enumerate(lhs):
        # emitter path: from a to b across the plateau (fractions of its x range); a third of the
        # states fill with the outlet partly open, which tilts and hollows the profile
        j_fill = 0.0 if open_frac < 0.66 else 0.25 * prof.j_max * (open_frac - 0.66) / 0.34
        specs.append(RunSpec(run_id=f"{pre}init-{i:03d}", kind="pile-initial", phase=0, seed=seed * 1000 + i,
                             params={**base, "fill_fraction": fill, "rate_fraction": rate,
                                     "emitter_path": [a, 0.5 * (a + b), b], "fill_outlet_velocity": j_fill,
                                     "settle_time": prof.settle_time}))
    pts = latin_hypercube(prof.runs, [(0.0, float(prof.n_initial)), (0.0, prof.j_max)], seed=seed + 7)
    for k, (u, j) in enumerate(pts):
        init = min(int(u), prof.n_initial - 1)
        specs.append(RunSpec(run_id=f"{pre}discharge-{k:04d}", kind="pile-discharge", phase=1, seed=seed * 1000 + 500 + k,
                             params={**base, "initial": f"{pre}init-{init:03d}", "outlet_velocity": j,
                                     "duration": prof.duration, "transient": prof.transient,
                                     "sample_time": prof.sample_time, "snapshot_dt": prof.snapshot_dt,
                                     "run_index": seed * 10000 + k}))
    return specs


def trajectory_phases(start_height: float, lower_duration: float, lower_speed: float, push_depth: float,
                      push_speed: float, push_duration: float, raise_speed: float, raise_vx: float,
                      raise_height: float, reverse_speed: float, reverse_duration: float,
                      travel_max: float) -> list[tuple[float, float, float]]:
    """Phases ``(duration s, vx m/s, vz m/s)`` of one trajectory run: lower from ``start_height``
    (m above the surface) to ``push_depth`` (m below) in ``lower_duration`` s moving at
    ``lower_speed``; push at ``push_speed`` for ``push_duration`` s; raise at ``raise_speed``
    (m/s up) moving forward at ``raise_vx`` until ``raise_height`` m above the surface; reverse at
    ``reverse_speed`` (m/s, backwards) for ``reverse_duration`` s. The forward travel is kept
    within ``travel_max`` m by shortening the push, then slowing the raise's forward motion,
    then the lowering's."""
    t_raise = (push_depth + raise_height) / raise_speed
    x_lower = lower_speed * lower_duration
    if x_lower > travel_max:
        lower_speed = travel_max / lower_duration
        x_lower = travel_max
    x_raise = min(raise_vx * t_raise, travel_max - x_lower)
    raise_vx = x_raise / t_raise
    push_duration = min(push_duration, max(0.0, travel_max - x_lower - x_raise) / max(push_speed, 1e-9))
    vz_lower = -(start_height + push_depth) / lower_duration
    phases = [(lower_duration, lower_speed, vz_lower), (push_duration, push_speed, 0.0),
              (t_raise, raise_vx, raise_speed)]
    if reverse_duration > 0:
        phases.append((reverse_duration, -reverse_speed, 0.0))
    return [tuple(float(v) for v in ph) for ph in phases]


def _travel_max(prof: BladeProfile) -> float:
    if prof.travel_max is not None:
        return float(prof.travel_max)
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("blade", scale=prof.scale, **dict(prof.scene_overrides or {}))
    return float(spec.bed_length - spec.grid_extent[0] - 0.1 - spec.start_x)


def plan_blade(prof: BladeProfile, seed: int = 0) -> list[RunSpec]:
    """Push runs (phase 0) of a blade campaign, including blade-above-the-bed runs, and the
    trajectory runs (ids as for :func:`plan_pile`)."""
    pre = _prefix(seed)
    base = {"scene": "blade", "scale": prof.scale, "bed_seed": seed, "overrides": _overrides(prof)}
    if tuple(prof.controls) != ("blade_velocity",):
        base["controls"] = list(prof.controls)
    n_above = int(round(prof.above_fraction * prof.runs)) if prof.runs > 2 else 0
    n_push = prof.runs - n_above
    specs: list[RunSpec] = []
    pts = latin_hypercube(n_push, [(0.0, prof.v_max), (0.0, prof.depth_max)], seed=seed)
    above = latin_hypercube(n_above, [(0.0, prof.v_max), (0.0, 1.0)], seed=seed + 1)
    rows = [(v, d) for v, d in pts] + [(v, -prof.above_height * (0.5 + 0.5 * u)) for v, u in above]
    for k, (v, d) in enumerate(rows):
        specs.append(RunSpec(run_id=f"{pre}push-{k:04d}", kind="blade-push", phase=0, seed=seed * 1000 + k,
                             params={**base, "blade_velocity": v, "depth": d, "duration": prof.duration,
                                     "transient": prof.transient, "sample_time": prof.sample_time,
                                     "snapshot_dt": prof.snapshot_dt, "run_index": seed * 10000 + k}))
    if prof.trajectory_runs:
        if "blade_vertical_velocity" not in prof.controls:
            raise ValueError("trajectory runs need blade_vertical_velocity among the profile's controls")
        travel = _travel_max(prof)
        lhs = latin_hypercube(prof.trajectory_runs,
                              [prof.start_height, prof.lower_duration, prof.lower_speed, prof.push_depth,
                               prof.push_speed, prof.push_duration, prof.raise_speed, (0.0, 1.0),
                               prof.reverse_speed, prof.reverse_duration], seed=seed + 2)
        for i, (h0, tl, vl, d, vp, tp, vr, u, vb, tb) in enumerate(lhs):
            # raises straight up (as in the standard trajectory) or, a fraction
            # ``raise_forward_fraction`` of them (default half), moving on
            f = float(prof.raise_forward_fraction)
            raise_vx = vp * max(0.0, (u - (1.0 - f)) / f) if f > 0 else 0.0
            if prof.lower_at_push_speed:
                vl = vp
            ph = trajectory_phases(h0, tl, vl, d, vp, tp, vr, raise_vx, prof.raise_height, vb, tb, travel)
            k = len(rows) + i
            specs.append(RunSpec(run_id=f"{pre}trajectory-{i:04d}", kind="blade-trajectory", phase=0,
                                 seed=seed * 1000 + k,
                                 params={**base, "start_height": h0, "push_depth": d, "phases": [list(p) for p in ph],
                                         "sample_time": prof.sample_time, "snapshot_dt": prof.snapshot_dt,
                                         "run_index": seed * 10000 + k}))
    lo, hi = (int(v) for v in prof.standard_beds)
    if hi > lo:
        if "blade_vertical_velocity" not in prof.controls:
            raise ValueError("standard-trajectory runs need blade_vertical_velocity among the profile's controls")
        from granrom.core.scene.spec import load_scene_spec

        spec = load_scene_spec("blade", scale=prof.scale, **_overrides(prof))
        ph = [list(map(float, p)) for p in spec.trajectory_phases()]
        for i, bed in enumerate(range(lo, hi)):
            k = len(specs)
            specs.append(RunSpec(run_id=f"{pre}standard-bed{bed:04d}", kind="blade-trajectory", phase=0,
                                 seed=seed * 1000 + k,
                                 params={**base, "bed_seed": bed, "standard_trajectory": True,
                                         "start_height": float(spec.start_height), "push_depth": float(spec.push_depth),
                                         "phases": ph, "sample_time": prof.sample_time,
                                         "snapshot_dt": prof.snapshot_dt, "run_index": seed * 10000 + k}))
    return specs


def plan(scene: str, prof, seed: int = 0) -> list[RunSpec]:
    return plan_pile(prof, seed) if scene == "pile" else plan_blade(prof, seed)


def profile_dict(prof) -> dict:
    return asdict(prof)
