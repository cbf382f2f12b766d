"""The work of one campaign run, per kind (see :data:`granrom.core.campaign.runner.RUN_KINDS`).

Every function has the signature ``fn(spec: RunSpec, out_path: Path, workdir: Path) -> dict``:
it runs one resolved DEM simulation described by ``spec.params``, writes exactly one file at
``out_path`` (a temporary name the campaign renames when the function returns) and returns a
small JSON-able result dict for the manifest.

Kinds:

- ``pile-initial``: fill the empty hopper from the emitter (position path, mass rate, outlet
  velocity while filling all vary, so the surface profiles differ), settle, save the state
  (HDF5 state file, :func:`granrom.core.dem.snapshot.save_state`).
- ``pile-discharge``: start from an initial state (a ``pile-initial`` run of phase 0), no
  inflow, constant outlet velocity j; discard the first ``transient`` seconds; samples of
  ``sample_time`` seconds (paper: 1 s) until ``duration`` or until the hopper is empty.
- ``blade-push``: the settled bed, the blade placed at cutting depth ``depth`` (negative:
  above the bed, no material in the grid, so the model learns the blade's weight), pushed at
  constant horizontal velocity; samples of 1/6 s (paper) after the first ``transient`` seconds.
- ``blade-trajectory``: the settled bed, the blade placed ``start_height`` above the surface and
  moved along ``phases`` (duration s, vx m/s, vz m/s) — lower into the bed while moving, push,
  raise, reverse (:func:`granrom.core.campaign.plans.trajectory_phases`) — by a velocity driver
  as in the standard trajectory; samples of 1/6 s from the start, to the end of the phases.

Blade runs record the controls ``params["controls"]`` (default: the scene's, ``blade_velocity``);
with ``blade_vertical_velocity`` among them both come from the body's velocity. The sampled
forces are the blade's reaction at the snapshot times (60 Hz); in trajectory runs without its
inertial term (``reaction - m a``: weight and contact forces), so the impulse of a velocity step
(one engine step of ``m dv / dt``) cannot land in a sample.

Samples are written with :func:`granrom.core.samples.write_samples` (one HDF5 file per run).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def _spec(params: dict):
    from granrom.core.scene.spec import load_scene_spec

    return load_scene_spec(params["scene"], scale=float(params.get("scale", 1.0)),
                           **dict(params.get("overrides") or {}))


def _run_meta(spec, extra: dict) -> dict:
    return {"kind": spec.kind, "run_id": spec.run_id, "seed": spec.seed, **spec.params, **extra}


# ------------------------------------------------------------------------------------- pile
def run_pile_initial(spec, out_path: Path, workdir: Path) -> dict:
    """Fill and settle a pile; the run file is a state file."""
    from granrom.core.dem.snapshot import save_state
    from granrom.core.scene.pile_state import fill_pile
    from granrom.core.scene.geometry import hopper_volume

    p = spec.params
    scene_spec = _spec(p)
    bulk = 0.6 * scene_spec.material.density
    fill_mass = float(p.get("fill_fraction", 0.5)) * hopper_volume(scene_spec) * bulk
    rate = float(p.get("rate_fraction", 0.5)) * scene_spec.emitter_rate_max_eff
    lo, hi = scene_spec.emitter_x_range
    path = [lo + (hi - lo) * float(u) for u in p.get("emitter_path", [0.5])]
    t0 = time.perf_counter()
    scene = fill_pile(scene_spec, seed=spec.seed, fill_mass=fill_mass, rate=rate, emitter_path=path,
                      outlet_velocity=float(p.get("fill_outlet_velocity", 0.0)),
                      settle_time=float(p.get("settle_time", 2.0)))
    sim = scene.sim
    # the state starts a new clock; particles captured by the outlet are not part of it
    from granrom.core.dem.state import OUTLET

    n = sim.particles.n
    if n:
        sim.particles.remove((sim.particles.flags[:n] & OUTLET) != 0)
    save_state(sim, out_path, scene="pile", run_id=spec.run_id, seed=int(spec.seed))
    n = sim.particles.n
    return {"particles": int(n), "mass_kg": float(sim.particles.mass[:n].sum()),
            "sim_time_s": float(sim.t), "steps": int(sim.step_count), "wall_s": time.perf_counter() - t0}


def run_pile_discharge(spec, out_path: Path, workdir: Path) -> dict:
    """Discharge an initial state at constant outlet velocity and write its samples."""
    from granrom.core.campaign.runner import STATES_DIR
    from granrom.core.samples import SampleAccumulator, write_samples
    from granrom.core.dem.snapshot import load_state
    from granrom.core.dem.state import OUTLET
    from granrom.core.scene.scene import build_pile

    p = spec.params
    scene_spec = _spec(p)
    state = Path(workdir) / STATES_DIR / f"{p['initial']}.h5"
    particles, _, _ = load_state(state)
    scene = build_pile(scene_spec, seed=spec.seed, particles=particles)
    j = float(p["outlet_velocity"])
    scene.set_controls({"outlet_velocity": j, "emitter_rate": 0.0})
    snap_dt = float(p.get("snapshot_dt", 0.1))
    sample_time = float(p.get("sample_time", 1.0))
    n_tau = max(1, int(round(sample_time / snap_dt)))
    acc = SampleAccumulator.for_scene(scene, n_tau=n_tau, run=int(p.get("run_index", 0)))
    duration, transient = float(p.get("duration", 30.0)), float(p.get("transient", 2.0))
    sim = scene.sim
    t_start = sim.t
    t0 = time.perf_counter()
    steps0 = sim.step_count
    sim.run(transient)
    min_mass = float(p.get("min_mass_fraction", 0.02)) * float(particles.mass[: particles.n].sum() or 1.0)
    while sim.t - t_start < duration - 1e-9:
        sim.run(snap_dt)
        acc.add_scene(scene, exclude_flags=int(OUTLET))
        if scene.particle_mass_in_domain() < min_mass and acc.pending == 0:
            break  # the hopper is (nearly) empty: no more informative samples
    acc.discard_partial()
    ss = acc.pop(runs={acc.run: _run_meta(spec, {"state": str(p["initial"])})})
    write_samples(out_path, ss, overwrite=True)
    return {"samples": int(len(ss)), "particles": int(particles.n), "sim_time_s": float(sim.t - t_start),
            "steps": int(sim.step_count - steps0), "wall_s": time.perf_counter() - t0,
            "exited": int(len(scene.exit_times))}


# ------------------------------------------------------------------------------------ blade
_BLADE_CONTROLS = ("blade_velocity", "blade_vertical_velocity")


def _blade_scene(p: dict):
    """The blade scene of run parameters ``p`` (bed of ``bed_seed``, no trajectory) whose
    ``control_names`` are ``p["controls"]`` (default: the scene's)."""
    from granrom.core.scene.scene import build_blade

    scene_spec = _spec(p)
    scene = build_blade(scene_spec, seed=int(p.get("bed_seed", 0)), trajectory=None)
    names = tuple(p.get("controls") or scene.control_names)
    bad = [n for n in names if n not in _BLADE_CONTROLS]
    if bad:
        raise ValueError(f"unknown blade control(s) {bad}; known: {list(_BLADE_CONTROLS)}")
    scene.control_names = names
    return scene_spec, scene


def _sync_controls(scene) -> None:
    """The scene's control values from its body velocity (vx, vz), m/s."""
    v = scene.sim.bodies.velocity[scene.body]
    scene.controls["blade_velocity"] = float(v[0])
    scene.controls["blade_vertical_velocity"] = float(v[2])


def run_blade_push(spec, out_path: Path, workdir: Path) -> dict:
    """Push the blade at constant velocity and depth through the settled bed; write samples."""
    from granrom.core.samples import SampleAccumulator, write_samples

    p = spec.params
    scene_spec, scene = _blade_scene(p)
    depth = float(p["depth"])
    scene.place_blade(float(p.get("start_x", scene_spec.start_x)), depth)
    v = float(p["blade_velocity"])
    scene.set_controls({"blade_velocity": v, "blade_vertical_velocity": 0.0})
    snap_dt = float(p.get("snapshot_dt", 1.0 / 60.0))
    sample_time = float(p.get("sample_time", 1.0 / 6.0))
    n_tau = max(1, int(round(sample_time / snap_dt)))
    acc = SampleAccumulator.for_scene(scene, n_tau=n_tau, run=int(p.get("run_index", 0)))
    sim = scene.sim
    t0, steps0, t_start = time.perf_counter(), sim.step_count, sim.t
    sim.run(float(p.get("transient", 0.25)))
    duration = float(p.get("duration", 3.0))
    # stop before the co-moving grid reaches the bed's far end wall
    x_stop = float(p.get("x_stop", scene_spec.bed_length - scene_spec.grid_extent[0] - 0.1))
    while sim.t - t_start < duration - 1e-9 and scene.body_position()[0] < x_stop:
        sim.run(snap_dt)
        acc.add_scene(scene)
    acc.discard_partial()
    ss = acc.pop(runs={acc.run: _run_meta(spec, {})})
    write_samples(out_path, ss, overwrite=True)
    return {"samples": int(len(ss)), "particles": int(sim.particles.n), "sim_time_s": float(sim.t - t_start),
            "steps": int(sim.step_count - steps0), "wall_s": time.perf_counter() - t0}


def _add_quasi_static(acc, scene) -> bool:
    """Add the scene's snapshot with the blade force ``m (-g) - F_contact`` (the reaction without
    its inertial term), N."""
    sim, b = scene.sim, scene.body
    p = sim.particles
    n = p.n
    bodies = sim.bodies
    force = bodies.mass[b] * (-np.asarray(sim.gravity, dtype=np.float64)) - bodies.contact_force[b]
    origin = acc.grid.world_origin(scene.body_position())
    return acc.add(p.x[:n], p.v[:n], p.mass[:n], p.radius[:n], scene.control_vector(), force, origin=origin,
                   t=sim.t)


def run_blade_trajectory(spec, out_path: Path, workdir: Path) -> dict:
    """Move the blade along ``params["phases"]`` (lower, push, raise, reverse) from
    ``start_height`` above the settled bed; write samples (controls from the body velocity)."""
    from granrom.core.samples import SampleAccumulator, write_samples
    from granrom.core.scene.trajectory import PiecewiseVelocity, VelocityDriver

    p = spec.params
    scene_spec, scene = _blade_scene(p)
    sim = scene.sim
    scene.place_blade(float(p.get("start_x", scene_spec.start_x)), -float(p["start_height"]))
    profile = PiecewiseVelocity([tuple(ph) for ph in p["phases"]], t0=float(sim.t))
    driver = VelocityDriver(profile, body=scene.body)
    driver.act(sim)  # the first step's velocity
    sim.add_operation(driver)
    snap_dt = float(p.get("snapshot_dt", 1.0 / 60.0))
    sample_time = float(p.get("sample_time", 1.0 / 6.0))
    n_tau = max(1, int(round(sample_time / snap_dt)))
    acc = SampleAccumulator.for_scene(scene, n_tau=n_tau, run=int(p.get("run_index", 0)))
    t0, steps0, t_start = time.perf_counter(), sim.step_count, sim.t
    x_stop = float(p.get("x_stop", scene_spec.bed_length - scene_spec.grid_extent[0] - 0.1))
    while sim.t - t_start < profile.duration - 1e-9 and scene.body_position()[0] < x_stop:
        sim.run(snap_dt)
        _sync_controls(scene)
        _add_quasi_static(acc, scene)
    acc.discard_partial()
    ss = acc.pop(runs={acc.run: _run_meta(spec, {})})
    write_samples(out_path, ss, overwrite=True)
    return {"samples": int(len(ss)), "particles": int(sim.particles.n), "sim_time_s": float(sim.t - t_start),
            "steps": int(sim.step_count - steps0), "wall_s": time.perf_counter() - t0,
            "final_depth_m": float(scene.depth)}
