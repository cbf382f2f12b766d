"""``pile-discharge`` (paper Fig. 6/7): a filled pile discharged at a constant outlet velocity,
resolved and fully reduced from the same initial state (see :mod:`granrom.core.experiments`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from granrom.core.experiments.common import (ExperimentResult, Timer, check_grid, coarse_grain_particles,
                                             check_twin_amplitude, extrapolation_since, load_predictor, perturb_positions,
                                             warm_once)
from granrom.core.rom import metrics as M


_RESOLVED_CACHE: dict = {}


def _model_controls(names, c: dict[str, float]) -> list[float]:
    return [float(c.get(n, 0.0)) for n in names]


def _pile_discharge_resolved(res_scene, pred, grid, spec, controls, j, v0, duration, sample_dt, profile=None,
                             control_dt: float = 1 / 60, h0=None):
    """The resolved discharge: wall time, exit times (id -> s) and E_v, E_v weighted, E_T series.

    ``profile`` (a :class:`~granrom.core.profiles.Profile` of the scene's controls, time from the
    start): the controls are set from it every ``control_dt`` s (at each chunk's start) instead of
    the constant ``controls``; the model on the resolved occupancy gets the profile's values at
    the sample time. With ``h0`` (the hopper floor), the surface heights at the samples are in
    ``surfaces`` of the extra dict returned last."""
    from granrom.core.experiments.pile_fill import _fill_surface

    timer = Timer()
    res_scene.set_controls(controls if profile is None else profile.at(0.0))
    sim = res_scene.sim
    t_start = sim.t
    ts, ev, ev_w, et, nocc = [], [], [], [], []
    surfaces, n_pred = [], []
    ex0 = dict(getattr(pred, "extrapolation", {}) or {})
    rho0 = 0.6 * spec.material.density
    names = list(pred.control_names)
    n_samples = max(1, int(round(duration / sample_dt)))

    def more() -> bool:
        if profile is None:
            return sim.t - t_start < duration - 1e-9
        return len(ts) < n_samples  # whole windows of round(sample_dt / dt) steps

    while more():
        if profile is None:
            timer(sim.run, sample_dt)
        else:
            if not np.isfinite(sim.dt):
                sim.run(0.0)  # prepares the automatic step
            n_total = max(1, int(round(sample_dt / sim.dt)))
            chunk = max(1, int(round(control_dt / sim.dt)))
            done = 0
            while done < n_total:
                res_scene.set_controls(profile.at(sim.t - t_start))
                k = min(chunk, n_total - done)
                timer(sim.step, k)
                done += k
        f = coarse_grain_particles(sim.particles, grid)
        c = profile.at(sim.t - t_start) if profile is not None else {"outlet_velocity": j}
        out = pred.predict(f.occupancy, _model_controls(names, c), fill=pred.fill_of(f.mass_density))
        mask = f.mass_density > 0
        ts.append(sim.t - t_start)
        ev.append(M.velocity_error(f.velocity, out.velocity, v0, mask=mask))
        ev_w.append(M.velocity_error(f.velocity, out.velocity, v0, rho=f.mass_density, rho0=rho0))
        et.append(M.temperature_error(f.temperature, v0, mask=mask))
        nocc.append(int(mask.sum()))
        if h0 is not None:
            surfaces.append(_fill_surface(sim.particles, grid, h0))
    res_exit = {i: t - t_start for i, t in res_scene.exit_times.items()}
    extra = {"surfaces": surfaces, "extrapolation": extrapolation_since(pred, ex0), "cpu": timer.cpu}
    return timer.total, res_exit, ts, ev, ev_w, et, nocc, extra


def _profile_key(pred, spec, state, profile, *rest) -> tuple:
    """Cache key of a resolved profile run: the model, scene, state, profile values and settings."""
    from granrom.core.scene.spec import spec_to_json

    values = tuple((k, np.asarray(v, float).tobytes()) for k, v in sorted(profile.values.items()))
    return ("profile", str(getattr(pred.model, "path", id(pred.model))), spec_to_json(spec), str(state),
            profile.name, np.asarray(profile.t, float).tobytes(), values, str(profile.interp), *rest)


def pile_profile_run(pred, spec, state, profile, duration: float, dt_red: float = 0.17, cfl: float = 0.3,
                     sample_dt: float = 0.5, seed: int = 0, v0: float | None = None, surfaces: bool = True,
                     control_dt: float = 1 / 60, field_correction: str | None = "auto",
                     packing: str | None = None, outlet_boundary: bool | None = None) -> dict:
    """Resolved and fully reduced from the same ``state`` under a control ``profile``
    (:class:`~granrom.core.profiles.Profile` of the pile's controls, time from the start), for
    ``duration`` s. The resolved run sets the controls every ``control_dt`` s; each reduced step
    (``dt_red``, cut to end on the sample times) gets the profile's mean over the step. Returns
    the raw numbers (wall times, exit times, E_v/E_T series of the model on the resolved
    occupancy, the surfaces h of both runs at every ``sample_dt`` with the hopper floor h0, the
    predictor's extrapolation counts of both runs, the reduced scene's field correction).
    ``outlet_boundary``: of the reduced scene (:class:`~granrom.core.rom.scene.ReducedScene`)."""
    from granrom.core.experiments.pile_fill import _fill_surface, hopper_floor
    from granrom.core.rom.scene import ReducedScene
    from granrom.core.rom.scene_setup import settled_state
    from granrom.core.scene.scene import build_scene

    res_scene = build_scene(spec, seed=seed, state=state)
    grid = res_scene.grid
    check_grid(pred, grid)
    v0 = float(v0 if v0 is not None else (getattr(pred.model, "v0", 0.0) or 1.0))
    n0 = res_scene.sim.particles.n
    ids0 = set(res_scene.sim.particles.ids[:n0].tolist())
    h0 = hopper_floor(spec, grid) if surfaces else None
    h_init = _fill_surface(res_scene.sim.particles, grid, h0) if surfaces else None
    # the resolved run depends on neither the reduced step nor the CFL number: a sweep over them
    # (bench rom --sweep) reuses it within the process
    key = _profile_key(pred, spec, state, profile, duration, sample_dt, seed, control_dt, v0, surfaces)
    if key not in _RESOLVED_CACHE:
        _RESOLVED_CACHE[key] = _pile_discharge_resolved(
            res_scene, pred, grid, spec, None, None, v0, duration, sample_dt, profile=profile, control_dt=control_dt,
            h0=h0)
    t_res, res_exit, ts, ev, ev_w, et, nocc, rx = _RESOLVED_CACHE[key]

    def make_scene():
        return ReducedScene(spec, pred, "reduced", initial=settled_state(spec, seed=seed, state=state), grid=grid,
                            cfl=cfl, predict_period=dt_red, v0=v0, seed=seed, field_correction=field_correction,
                            packing=packing, outlet_boundary=outlet_boundary)

    warm_once(pred, make_scene, {**{k: 0.0 for k in pred.control_names}, **profile.at(0.0)}, dt_red,
              ("profile", spec.scale, grid.shape, field_correction, packing, str(state), outlet_boundary))
    red = make_scene()
    rs = red.sim
    zero = {k: 0.0 for k in red.control_names}
    ex0 = dict(getattr(pred, "extrapolation", {}) or {})
    timer = Timer()
    h_red = []
    k = 0
    end = float(ts[-1]) if ts else duration  # the resolved run's whole windows
    while rs.t < end - 1e-9:
        t_next = ts[k] if k < len(ts) else end
        dt = min(dt_red, t_next - rs.t)
        if dt <= 1e-9:
            dt = min(dt_red, end - rs.t)
        c = {**zero, **profile.mean(rs.t, rs.t + dt)}
        timer(red.step, dt, c)
        while k < len(ts) and rs.t >= ts[k] - 1e-6:
            if surfaces:
                h_red.append(_fill_surface(red.particles, grid, h0))
            k += 1
    t_red = timer.total
    return {"t_res": t_res, "t_red": t_red, "cpu_res": rx["cpu"], "cpu_red": timer.cpu, "res_exit": res_exit, "red_exit": dict(red.exit_times), "ids0": ids0,
            "n0": n0, "t": ts, "E_v": ev, "E_v_weighted": ev_w, "E_T": et, "occupied": nocc,
            "h_res": rx["surfaces"], "h_red": h_red, "h0": h0, "h_init": h_init,
            "cell_area": float(grid.voxel_size[0] * grid.voxel_size[1]), "predictions": rs.stats.predictions,
            "extrapolation_resolved": rx["extrapolation"], "extrapolation": extrapolation_since(pred, ex0),
            "field_correction": red.field_correction, "outlet_boundary": bool(red.outlet_boundary)}


def pile_twin_run(pred, spec, state, profile, duration: float, amplitude: float = 1e-6, sample_dt: float = 0.5,
                  seed: int = 0, control_dt: float = 1 / 60, perturbation_seed: int = 0) -> dict:
    """A resolved twin of :func:`pile_profile_run`'s resolved run: the same ``state``, profile,
    sampling and seed, with every initial position moved by a normal deviate of standard deviation
    ``amplitude`` (m) per axis (a microscopic change that granular flow amplifies to its own
    run-to-run scatter). Returns its surfaces ``h`` at the same sample times and its exit times
    (id -> s from the start): what no deterministic reduced model can be expected to beat. (The
    flow amplifies fast: the outlet's capture every few steps and the removals are discrete
    events, so even a 1e-12 m move changes which step a particle crosses on within a second.)"""
    from granrom.core.experiments.pile_fill import hopper_floor
    from granrom.core.scene.scene import build_scene

    check_twin_amplitude(amplitude)
    sc = build_scene(spec, seed=seed, state=state)
    perturb_positions(sc.sim.particles, amplitude, perturbation_seed)
    sc.sim.invalidate()
    out = _pile_discharge_resolved(sc, pred, sc.grid, spec, None, None, 1.0, duration, sample_dt, profile=profile,
                                   control_dt=control_dt, h0=hopper_floor(spec, sc.grid))
    return {"t_res": out[0], "exit": out[1], "t": out[2], "h": out[7]["surfaces"]}


def pile_discharge(model_path: str | Path, scale: float = 0.25, j: float = 0.5, duration: float = 30.0,
                   dt_red: float = 0.17, cfl: float = 0.3, sample_dt: float = 1.0, seed: int = 0,
                   state: str | Path | None = None, progress: bool = False,
                   outlet_boundary: bool | None = None) -> ExperimentResult:
    """Paper Fig. 6/7 (see module doc); ``j`` outlet velocity, m/s; ``duration`` s simulated;
    ``outlet_boundary``: of the reduced scene (:class:`~granrom.core.rom.scene.ReducedScene`)."""
    from granrom.core.rom.scene import ReducedScene
    from granrom.core.rom.scene_setup import settled_state
    from granrom.core.scene.pile_state import pile_state
    from granrom.core.scene.scene import build_scene
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("pile", scale=scale)
    state = state or pile_state(spec, seed=seed, progress=progress)
    res_scene = build_scene(spec, seed=seed, state=state)
    grid = res_scene.grid
    pred = load_predictor(model_path)
    check_grid(pred, grid)
    controls = {"outlet_velocity": float(j)}
    v0 = float(getattr(pred.model, "v0", 0.0) or j or 1.0)
    n0 = res_scene.sim.particles.n
    # resolved (cached per process: a sweep over reduced settings reuses one resolved run)
    key = ("pile-discharge", scale, j, duration, sample_dt, seed, str(state), str(model_path))
    if key not in _RESOLVED_CACHE:
        _RESOLVED_CACHE[key] = _pile_discharge_resolved(res_scene, pred, grid, spec, controls, j, v0, duration,
                                                        sample_dt)
    t_res, res_exit, ts, ev, ev_w, et, nocc, _ = _RESOLVED_CACHE[key]
    live = np.asarray(nocc) > 0  # samples with material in the grid (an empty pile has E = 0)

    def live_mean(series):
        a = np.asarray(series, dtype=np.float64)[live] if len(series) else np.zeros(0)
        return float(np.mean(a)) if a.size else None

    # reduced, same controls, from the same state (the service's reduced scene)
    def make_scene():
        return ReducedScene(spec, pred, "reduced", initial=settled_state(spec, seed=seed, state=state), grid=grid,
                            cfl=cfl, predict_period=dt_red, v0=v0, seed=seed, outlet_boundary=outlet_boundary)

    warm_once(pred, make_scene, controls, dt_red, ("discharge", spec.scale, grid.shape, str(state), outlet_boundary))
    red = make_scene()
    rs = red.sim
    ex0 = dict(getattr(pred, "extrapolation", {}) or {})
    timer = Timer()
    while rs.t < duration - 1e-9:
        timer(red.step, min(dt_red, duration - rs.t), controls)
    t_red = timer.total
    extrap = extrapolation_since(pred, ex0)
    cmp_ = M.compare_exit_times(res_exit, dict(red.exit_times), bin_width=1.0, t_max=duration)
    # the paper's base (metrics.ExitTimeComparison.duration_relative_mad); per mean exit time in extra
    err = cmp_.duration_relative_mad if np.isfinite(cmp_.duration_relative_mad) else 1.0
    exits = np.sort(np.fromiter(res_exit.values(), float, len(res_exit)))
    n_t = n0 - np.searchsorted(exits, np.asarray(ts, float), side="right") if len(ts) else np.array([n0])
    return ExperimentResult(
        name="pile-discharge", mode="reduced", t_real=duration, t_res=t_res, t_red=t_red, reduction=0.0,
        error=float(err), error_measure="exit-time MAD / discharge duration", n_particles=n0,
        mean_particles=float(np.mean(np.r_[n0, n_t])), peak_particles=int(n0),
        settings={"scale": scale, "j": j, "dt_red": dt_red, "cfl": cfl, "seed": seed, "model": str(model_path),
                  "field_correction": red.field_correction, "outlet_boundary": red.outlet_boundary},
        extra={"exit": {k: v for k, v in cmp_.summary().items() if k not in ("bins", "rate_resolved", "rate_reduced")},
               "E_v_mean": live_mean(ev), "E_v_weighted_mean": live_mean(ev_w), "E_T_mean": live_mean(et),
               "error_means_over": "samples with material in the grid", "samples_with_material": int(live.sum()),
               "predictions": rs.stats.predictions},
        extrapolation=extrap,
        series={"t": ts, "E_v": ev, "E_v_weighted": ev_w, "E_T": et, "rate_bins": cmp_.bins.tolist(),
                "rate_resolved": cmp_.rate_resolved.tolist(), "rate_reduced": cmp_.rate_reduced.tolist(),
                "exit_pairs": [[res_exit[i], red.exit_times[i]] for i in sorted(set(res_exit) & set(red.exit_times))]})
