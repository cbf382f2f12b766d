"""``pile-discharge`` (paper Fig. 6/7): a filled pile discharged at a constant outlet velocity,
resolved and fully reduced from the same initial state (see :mod:`granrom.core.experiments`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from granrom.core.experiments.common import ExperimentResult, Timer, check_grid, coarse_grain_particles, load_predictor
from granrom.core.rom import metrics as M


_RESOLVED_CACHE: dict = {}


def _pile_discharge_resolved(res_scene, pred, grid, spec, controls, j, v0, duration, sample_dt):
    """The resolved discharge: wall time, exit times (id -> s) and E_v, E_v weighted, E_T series."""
    timer = Timer()
    res_scene.set_controls(controls)
    t_start = res_scene.sim.t
    ts, ev, ev_w, et, nocc = [], [], [], [], []
    rho0 = 0.6 * spec.material.density
    while res_scene.sim.t - t_start < duration - 1e-9:
        timer(res_scene.sim.run, sample_dt)
        f = coarse_grain_particles(res_scene.sim.particles, grid)
        out = pred.predict(f.occupancy, [j])
        mask = f.mass_density > 0
        ts.append(res_scene.sim.t - t_start)
        ev.append(M.velocity_error(f.velocity, out.velocity, v0, mask=mask))
        ev_w.append(M.velocity_error(f.velocity, out.velocity, v0, rho=f.mass_density, rho0=rho0))
        et.append(M.temperature_error(f.temperature, v0, mask=mask))
        nocc.append(int(mask.sum()))
    res_exit = {i: t - t_start for i, t in res_scene.exit_times.items()}
    return timer.total, res_exit, ts, ev, ev_w, et, nocc


def pile_discharge(model_path: str | Path, scale: float = 0.25, j: float = 0.5, duration: float = 30.0,
                   dt_red: float = 0.17, cfl: float = 0.3, sample_dt: float = 1.0, seed: int = 0,
                   state: str | Path | None = None, progress: bool = False) -> ExperimentResult:
    """Paper Fig. 6/7 (see module doc); ``j`` outlet velocity, m/s; ``duration`` s simulated."""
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
    t_res, res_exit, ts, ev, ev_w, et, nocc = _RESOLVED_CACHE[key]
    live = np.asarray(nocc) > 0  # samples with material in the grid (an empty pile has E = 0)

    def live_mean(series):
        a = np.asarray(series, dtype=np.float64)[live] if len(series) else np.zeros(0)
        return float(np.mean(a)) if a.size else None

    # reduced, same controls, from the same state (the service's reduced scene)
    red = ReducedScene(spec, pred, "reduced", initial=settled_state(spec, seed=seed, state=state), grid=grid,
                       cfl=cfl, predict_period=dt_red, v0=v0, seed=seed)
    rs = red.sim
    timer = Timer()
    while rs.t < duration - 1e-9:
        timer(red.step, min(dt_red, duration - rs.t), controls)
    t_red = timer.total
    cmp_ = M.compare_exit_times(res_exit, dict(red.exit_times), bin_width=1.0, t_max=duration)
    # the paper's base (metrics.ExitTimeComparison.duration_relative_mad); per mean exit time in extra
    err = cmp_.duration_relative_mad if np.isfinite(cmp_.duration_relative_mad) else 1.0
    exits = np.sort(np.fromiter(res_exit.values(), float, len(res_exit)))
    n_t = n0 - np.searchsorted(exits, np.asarray(ts, float), side="right") if len(ts) else np.array([n0])
    return ExperimentResult(
        name="pile-discharge", mode="reduced", t_real=duration, t_res=t_res, t_red=t_red, reduction=0.0,
        error=float(err), error_measure="exit-time MAD / discharge duration", n_particles=n0,
        mean_particles=float(np.mean(np.r_[n0, n_t])), peak_particles=int(n0),
        settings={"scale": scale, "j": j, "dt_red": dt_red, "cfl": cfl, "seed": seed, "model": str(model_path)},
        extra={"exit": {k: v for k, v in cmp_.summary().items() if k not in ("bins", "rate_resolved", "rate_reduced")},
               "E_v_mean": live_mean(ev), "E_v_weighted_mean": live_mean(ev_w), "E_T_mean": live_mean(et),
               "error_means_over": "samples with material in the grid", "samples_with_material": int(live.sum()),
               "predictions": rs.stats.predictions},
        series={"t": ts, "E_v": ev, "E_v_weighted": ev_w, "E_T": et, "rate_bins": cmp_.bins.tolist(),
                "rate_resolved": cmp_.rate_resolved.tolist(), "rate_reduced": cmp_.rate_reduced.tolist(),
                "exit_pairs": [[res_exit[i], red.exit_times[i]] for i in sorted(set(res_exit) & set(red.exit_times))]})
