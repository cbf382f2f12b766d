"""The paper's validation experiments: resolved DEM vs reduced DEM from the same initial state.

Each experiment builds the scene twice from the same initial state (two independent particle
sets), runs the resolved DEM on one and the reduced variant on the other with identical
control signals, in the same process, and reports (paper Table 1):

- ``t_res / t_real``, ``t_red / t_real`` and the speed-up (wall time of the stepping only;
  sampling and analysis are excluded from both);
- the reduction factor R = mean N_A / N (0 for fully reduced);
- the accuracy ``1 - error`` with the name of the error used.

Experiments (:data:`EXPERIMENTS`):

``pile-discharge`` (paper Fig. 6/7) fully reduced: a filled pile discharged at a constant
outlet velocity. Error: the exit-time mean absolute deviation relative to the mean resolved exit
time (the paper's "about 10 %"). Also: E_v over time of the model predicting from the resolved
run's occupancy (eq. 12), exit-time std/MAD, outflow-rate histograms.

``pile-fill`` (paper Fig. 8/9) adaptive: from empty, variable inflow and outflow, the outflow
ending at 1 m/s (outside the training range). Error: mean relative surface height error E_h
(eq. 13, relative form) over the samples with at least 20 % of the peak volume; both runs step
in the same chunks (``ceil(dt_red / dt)`` DEM steps) and are sampled at the same instants with
the same control values.

``blade`` (paper Fig. 12-14): the standard blade trajectory, reduced with the engine resolving
particles that leave the co-moving grid until they are at rest. Error: E_h of the final surface;
also E_v over time and the blade force (predicted vs measured reaction).

Everything is parameterised by the scene ``scale`` and the durations so a small version runs on
two cores; the model file must match the scene's grid (``--model``).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from granrom.core.rom import metrics as M

EXPERIMENTS = ("pile-discharge", "pile-fill", "blade")


@dataclass
class ExperimentResult:
    """One row of the Table-1-style output (see module doc); ``series`` holds time series."""

    name: str
    mode: str
    t_real: float
    t_res: float
    t_red: float
    reduction: float
    error: float
    error_measure: str
    n_particles: int = 0
    settings: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    series: dict[str, list] = field(default_factory=dict)

    @property
    def speedup(self) -> float:
        return self.t_res / self.t_red if self.t_red > 0 else float("inf")

    @property
    def accuracy(self) -> float:
        return 1.0 - self.error

    def row(self) -> dict[str, Any]:
        """The JSON entry of ``granrom bench rom``."""
        return {"name": self.name, "mode": self.mode, "t_res_over_t_real": self.t_res / self.t_real,
                "t_red_over_t_real": self.t_red / self.t_real, "speedup": self.speedup,
                "reduction": self.reduction, "accuracy": self.accuracy, "error_measure": self.error_measure,
                "error": self.error, "t_real": self.t_real, "t_res": self.t_res, "t_red": self.t_red,
                "n_particles": self.n_particles, "settings": self.settings, "extra": self.extra}


# -- helpers -----------------------------------------------------------------------------

class _Timer:
    """Wall time (``total``, s) and process CPU time (``cpu``, s, all threads) of the calls."""

    def __init__(self) -> None:
        self.total = 0.0
        self.cpu = 0.0

    def __call__(self, fn: Callable, *a, **k):
        t0 = time.perf_counter()
        c0 = time.process_time()
        out = fn(*a, **k)
        self.total += time.perf_counter() - t0
        self.cpu += time.process_time() - c0
        return out


def _cg(particles, grid, origin=None):
    from granrom.core.cg import coarse_grain

    p = particles
    n = p.n
    return coarse_grain(p.x[:n], p.v[:n], p.mass[:n], p.radius[:n], grid, origin=origin, temperature=True)


def _predictor(model_path: str | Path):
    from granrom.core.rom.modelfile import load_model
    from granrom.core.rom.predictor import Predictor

    pred = Predictor(load_model(model_path))
    pred.warmup()
    return pred


def _check_grid(pred, grid) -> None:
    g = pred.grid
    if tuple(g.shape) != tuple(grid.shape) or not np.allclose(g.extent, grid.extent) \
            or not np.allclose(g.origin, grid.origin):
        raise ValueError(f"the model's grid {g} does not match the scene's grid {grid}; train a model for "
                         "this scene and scale (or pass --synthetic for a machinery check)")


def synthetic_model_for(scene: str, grid, path: str | Path, seed: int = 0) -> Path:
    """A synthetic model on the scene's grid (machinery checks only: its fields are random)."""
    from granrom.core.rom.train import train_synthetic_model

    return train_synthetic_model(path, scene=scene, grid=grid, seed=seed)


def _hopper_floor(spec, grid) -> np.ndarray:
    """(nx, ny) height of the empty hopper's floor under each grid column (reference h0), m."""
    import math

    c = grid.centres().reshape(*grid.shape, 3)[:, :, 0, :]
    ax = np.abs(c[..., 0])
    z = (ax - 0.5 * spec.outlet_width_eff) * math.tan(math.radians(spec.wall_angle_deg))
    return np.clip(z, 0.0, spec.hopper_height)


# -- pile discharge (fully reduced) -----------------------------------------------------

_RESOLVED_CACHE: dict = {}


def _pile_discharge_resolved(res_scene, pred, grid, spec, controls, j, v0, duration, sample_dt):
    """The resolved discharge: wall time, exit times (id -> s) and E_v, E_v weighted, E_T series."""
    timer = _Timer()
    res_scene.set_controls(controls)
    t_start = res_scene.sim.t
    ts, ev, ev_w, et, nocc = [], [], [], [], []
    rho0 = 0.6 * spec.material.density
    while res_scene.sim.t - t_start < duration - 1e-9:
        timer(res_scene.sim.run, sample_dt)
        f = _cg(res_scene.sim.particles, grid)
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
    from granrom.core.rom.reduced import ReducedSimulation
    from granrom.core.scene.initial import pile_state
    from granrom.core.scene.scene import build_scene
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("pile", scale=scale)
    state = state or pile_state(spec, seed=seed, progress=progress)
    res_scene = build_scene(spec, seed=seed, state=state)
    red_scene = build_scene(spec, seed=seed, state=state)
    grid = res_scene.grid
    pred = _predictor(model_path)
    _check_grid(pred, grid)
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

    # reduced, same controls
    sim2 = red_scene.sim
    rs = ReducedSimulation(sim2.particles, pred, grid, walls=sim2.walls, outlet=red_scene.outlet,
                           on_controls=red_scene.set_controls, cfl=cfl, predict_period=dt_red, t0=0.0, v0=v0)
    timer = _Timer()
    while rs.t < duration - 1e-9:
        timer(rs.step, min(dt_red, duration - rs.t), controls)
    t_red = timer.total
    cmp_ = M.compare_exit_times(res_exit, dict(rs.exit_times), bin_width=1.0, t_max=duration)
    # the paper's base (metrics.ExitTimeComparison.duration_relative_mad); per mean exit time in extra
    err = cmp_.duration_relative_mad if np.isfinite(cmp_.duration_relative_mad) else 1.0
    return ExperimentResult(
        name="pile-discharge", mode="reduced", t_real=duration, t_res=t_res, t_red=t_red, reduction=0.0,
        error=float(err), error_measure="exit-time MAD / discharge duration", n_particles=n0,
        settings={"scale": scale, "j": j, "dt_red": dt_red, "cfl": cfl, "seed": seed, "model": str(model_path)},
        extra={"exit": {k: v for k, v in cmp_.summary().items() if k not in ("bins", "rate_resolved", "rate_reduced")},
               "E_v_mean": live_mean(ev), "E_v_weighted_mean": live_mean(ev_w), "E_T_mean": live_mean(et),
               "error_means_over": "samples with material in the grid", "samples_with_material": int(live.sum()),
               "predictions": rs.stats.predictions},
        series={"t": ts, "E_v": ev, "E_v_weighted": ev_w, "E_T": et, "rate_bins": cmp_.bins.tolist(),
                "rate_resolved": cmp_.rate_resolved.tolist(), "rate_reduced": cmp_.rate_reduced.tolist(),
                "exit_pairs": [[res_exit[i], rs.exit_times[i]] for i in sorted(set(res_exit) & set(rs.exit_times))]})


# -- pile fill and discharge (adaptive) -------------------------------------------------

def fill_schedule(spec, duration: float) -> Callable[[float], dict[str, float]]:
    """Controls over time for the fill-and-discharge experiment (a shortened Fig. 8b): inflow
    for the first 45 %, outflow at 0.3 m/s from 30 %, then 0.5 m/s, then 1 m/s for the last 20 %."""
    rate = 0.6 * spec.emitter_rate_max_eff
    lo, hi = spec.emitter_x_range

    def controls(t: float) -> dict[str, float]:
        s = t / duration
        c = {"emitter_rate": rate if s < 0.45 else 0.0,
             "emitter_x": float(np.clip(lo + (hi - lo) * (0.5 + 0.25 * np.sin(2 * np.pi * s)), lo, hi)),
             "outlet_velocity": 0.0 if s < 0.3 else (0.3 if s < 0.6 else (0.5 if s < 0.8 else 1.0))}
        return c

    return controls


def pile_fill(model_path: str | Path, scale: float = 0.25, duration: float = 40.0, dt_red: float = 0.17,
              eps: float = 0.01, surface_depth: float = 0.25, sample_dt: float = 1.0, seed: int = 0,
              progress: bool = False) -> ExperimentResult:
    """Paper Fig. 8/9 (see module doc). ``surface_depth`` d_s, m: the paper's 0.5 m is for its
    scale-1 hopper (8.4 m deep); the scale-0.25 hopper is 2.1 m deep with the same particles, and
    0.25 m kept the accuracy of 0.5 m at a smaller resolved fraction (docs/reduced.md)."""
    from granrom.core.rom.adaptive import AdaptivePolicy, parking_stats, release_stats
    from granrom.core.rom.reduced import ReducedSimulation
    from granrom.core.scene.scene import build_scene
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("pile", scale=scale)
    res_scene = build_scene(spec, seed=seed)
    red_scene = build_scene(spec, seed=seed)
    grid = res_scene.grid
    pred = _predictor(model_path)
    _check_grid(pred, grid)
    sched = fill_schedule(spec, duration)
    h0 = _hopper_floor(spec, grid)
    cell = float(grid.voxel_size[0] * grid.voxel_size[1])
    v0 = float(getattr(pred.model, "v0", 0.0) or 1.0)
    # resolved, in the chunks of the adaptive run's steps (ceil(dt_red / dt) DEM steps), sampled
    # at the same instants (the first chunk end at or after each sample time) with the same
    # control values: the surfaces change fast while filling (the stream), so surfaces a
    # fraction of a step apart differ by more than the model error
    import math

    timer = _Timer()
    sim = res_scene.sim
    h_res = []
    t0 = sim.t
    while sim.t - t0 < duration - 1e-9:
        tt = sim.t - t0
        res_scene.set_controls(sched(np.floor(tt / sample_dt + 1e-9) * sample_dt))
        timer(sim.step, max(1, int(math.ceil(dt_red / sim.dt - 1e-9))))
        while sim.t - t0 >= (len(h_res) + 1) * sample_dt - 1e-9:
            h_res.append(_fill_surface(sim.particles, grid, h0))
    t_res, cpu_res = timer.total, timer.cpu
    n_res = sim.particles.n
    # adaptive
    sim2 = red_scene.sim
    pol = AdaptivePolicy(eps=eps, v0=1.0, surface_depth=surface_depth)
    rs = ReducedSimulation(sim2.particles, pred, grid, mode="adaptive", engine=sim2, policy=pol,
                           predict_period=dt_red, on_controls=red_scene.set_controls, v0=v0,
                           record_counts=True)
    timer = _Timer()
    eh, ts = [], []
    k = 0
    t0 = sim2.t
    while sim2.t - t0 < duration - 1e-9:
        tt = sim2.t - t0
        names = pred.control_names
        c = sched(np.floor(tt / sample_dt + 1e-9) * sample_dt)  # the resolved run's control values
        timer(rs.step, dt_red, {**c, **{n: c.get(n, 0.0) for n in names}})
        while k < len(h_res) and sim2.t - t0 >= (k + 1) * sample_dt - 1e-9:
            eh.append(M.surface_height_error(h_res[k], _fill_surface(sim2.particles, grid, h0), cell, h0=h0))
            ts.append((k + 1) * sample_dt)
            k += 1
    t_red, cpu_red = timer.total, timer.cpu
    # E_h is relative to the material volume: it diverges as the hopper empties (paper: "increases
    # towards the end when there is less remaining material"); the accuracy uses the samples with
    # at least 20 % of the largest resolved volume
    vol = np.array([float(np.sum(h - h0)) for h in h_res[: len(eh)]])
    keep = (vol >= 0.2 * vol.max()) if vol.size and vol.max() > 0 else np.zeros(len(eh), bool)
    finite = [e for e, k in zip(eh, keep) if k and np.isfinite(e)]
    err = float(np.mean(finite)) if finite else 1.0
    return ExperimentResult(
        name="pile-fill", mode="adaptive", t_real=duration, t_res=t_res, t_red=t_red,
        reduction=rs.reduction_factor(), error=err,
        error_measure="mean relative E_h (eq. 13) while >= 20% of the peak volume",
        n_particles=n_res,
        settings={"scale": scale, "dt_red": dt_red, "eps": eps, "surface_depth": surface_depth, "seed": seed,
                  "model": str(model_path)},
        extra={"E_h_median": float(np.median(finite)) if finite else None,
               "E_h_fraction_below_10pct": float(np.mean(np.asarray(finite) < 0.1)) if finite else None,
               "samples_used": int(np.count_nonzero(keep)),
               "cpu_res_s": cpu_res, "cpu_red_s": cpu_red, "speedup_cpu": cpu_res / cpu_red if cpu_red > 0 else None,
               "engine_s": rs.stats.t_engine, "classify_s": rs.stats.t_classify, "advect_s": rs.stats.t_advect,
               "cg_s": rs.stats.t_cg, "predict_s": rs.stats.t_predict, "engine_skipped": rs.stats.engine_skipped,
               "reduced_steps": rs.stats.steps, "engine_steps": int(sim2.step_count),
               "reduction_particle_weighted": (float(np.sum(rs.stats.n_resolved_samples))
                                               / max(float(np.sum(rs.stats.n_total_samples)), 1.0)),
               "parking": parking_stats(rs), "release": release_stats(rs)},
        series={"t": ts, "E_h": eh, "N_A": list(map(int, rs.stats.n_resolved_samples)),
                "N": list(map(int, rs.stats.n_total_samples))})


def _fill_surface(p, grid, h0: np.ndarray) -> np.ndarray:
    """Surface height (nx, ny), m, of the pile-fill experiment: per column the top of the
    particles, not below the empty hopper's floor ``h0`` (an empty column: the floor)."""
    from granrom.core.cg import particle_surface_height

    n = p.n
    return np.maximum(particle_surface_height(p.x[:n], p.radius[:n], grid), h0)


# -- blade -------------------------------------------------------------------------------

def _blade_controls(names, velocity) -> dict[str, float]:
    """The model's controls from the blade's velocity (3,), m/s: ``blade_velocity`` = vx,
    ``blade_vertical_velocity`` = vz."""
    known = {"blade_velocity": float(velocity[0]), "blade_vertical_velocity": float(velocity[2])}
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"the blade experiment cannot supply control(s) {bad}; known: {sorted(known)}")
    return {n: known[n] for n in names}


def push_force_errors(t, f_res, f_model, t_push: tuple[float, float], sample_dt: float,
                      t_forward: float | None = None) -> dict[str, float]:
    """Horizontal-force errors of a model against the resolved force over the push phase.

    Args:
        t: (n,) end time of each 1/6 s sample, s. f_res, f_model: (n, >= 1) forces, N (column 0 = fx).
        t_push: (start, end) of the push phase, s; the samples whose window [t - sample_dt, t]
            lies inside it are used. t_forward: end of the forward motion (lowering + push), s,
            for the peak over lowering and push (default: the push's end).

    Returns: ``fx_mean_resolved``/``fx_mean_model`` (N), ``fx_mean_relative_error`` (signed,
    model mean / resolved mean - 1), ``fx_rms_relative_error`` (sqrt(sum (model - resolved)^2 /
    sum resolved^2), the training report's measure), ``fx_peak_relative_error`` (signed, on the
    largest fx of the push phase), ``fx_peak_forward_relative_error`` (the same from t = 0 to the
    push's end, which includes the lowering spikes) and the sample count.
    """
    t = np.asarray(t, float)
    fr = np.asarray(f_res, float).reshape(len(t), -1)[:, 0]
    fm = np.asarray(f_model, float).reshape(len(t), -1)[:, 0]
    eps = 1e-9
    push = (t - sample_dt >= t_push[0] - eps) & (t <= t_push[1] + eps)
    fwd = t <= (t_forward if t_forward is not None else t_push[1]) + eps
    if not push.any():
        return {"push_samples": 0}
    mr, mm = float(fr[push].mean()), float(fm[push].mean())
    return {"push_samples": int(push.sum()), "fx_mean_resolved": mr, "fx_mean_model": mm,
            "fx_mean_relative_error": mm / mr - 1.0,
            "fx_rms_relative_error": float(np.sqrt(np.sum((fm[push] - fr[push]) ** 2) / np.sum(fr[push] ** 2))),
            "fx_peak_resolved": float(fr[push].max()), "fx_peak_model": float(fm[push].max()),
            "fx_peak_relative_error": float(fm[push].max() / fr[push].max() - 1.0),
            "fx_peak_forward_resolved": float(fr[fwd].max()), "fx_peak_forward_model": float(fm[fwd].max()),
            "fx_peak_forward_relative_error": float(fm[fwd].max() / fr[fwd].max() - 1.0)}


def blade(model_path: str | Path, scale: float = 0.5, duration: float | None = None, dt_red: float = 1 / 60,
          cfl: float = 0.3, sample_dt: float = 1 / 6, seed: int = 0, progress: bool = False) -> ExperimentResult:
    """Paper Fig. 12-14 (see module doc).

    The model's controls come from the blade's velocity (``blade_velocity`` = vx and, for a model
    that has it, ``blade_vertical_velocity`` = vz). Forces: ``force_resolved`` is the resolved
    reaction averaged over every engine step of a sample (it includes the inertial impulses
    ``m dv / T`` of the trajectory's velocity steps); ``force_resolved_quasi_static`` the same
    without the inertial term (weight and contact forces: what the model is trained on). The
    push-phase errors of fx (:func:`push_force_errors`) are in ``extra["force"]``: of the model
    on the resolved occupancy, and of the reduced run's force averaged over the same windows."""
    from granrom.core.cg import particle_surface_height
    from granrom.core.grid import GridSpec
    from granrom.core.rom.reduced import ReducedSimulation
    from granrom.core.scene.scene import build_scene
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("blade", scale=scale)
    res_scene = build_scene(spec, seed=seed)
    red_scene = build_scene(spec, seed=seed)
    grid = res_scene.grid
    pred = _predictor(model_path)
    _check_grid(pred, grid)
    names = list(pred.control_names)
    if duration is None:
        duration = float(sum(ph[0] for ph in spec.trajectory_phases())) if hasattr(spec, "trajectory_phases") else 9.0
    v0 = float(getattr(pred.model, "v0", 0.0) or 1.0)
    sim = res_scene.sim
    b = res_scene.body
    weight = float(sim.bodies.mass[b]) * (-np.asarray(sim.gravity, dtype=np.float64))
    # resolved: E_v of the model on the resolved state, measured force
    timer = _Timer()
    ts, ev, f_res, f_qs, f_pred = [], [], [], [], []
    t0 = sim.t
    while sim.t - t0 < duration - 1e-9:
        nsteps = max(1, int(round(sample_dt / sim.dt)))
        acc = np.zeros(3)
        acc_qs = np.zeros(3)
        for _ in range(nsteps):  # force time-averaged over the sample (paper: 1/6 s)
            timer(sim.step, 1)
            acc += sim.bodies.reaction[b]
            acc_qs += weight - sim.bodies.contact_force[b]
        f_res.append((acc / nsteps).tolist())
        f_qs.append((acc_qs / nsteps).tolist())
        org = grid.world_origin(sim.bodies.position[b])
        f = _cg(sim.particles, grid, origin=org)
        c = _blade_controls(names, sim.bodies.velocity[b])
        out = pred.predict(f.occupancy, [c[n] for n in names])
        ts.append(sim.t - t0)
        ev.append(M.velocity_error(f.velocity, out.velocity, v0, mask=f.mass_density > 0))
        f_pred.append(None if out.force is None else np.asarray(out.force, float).tolist())
    t_res = timer.total
    # the final surfaces on a world grid over the bed
    L, W = spec.bed_length, spec.bed_width_eff
    bed_grid = GridSpec((0.0, -0.5 * W, -0.5), (L, W, 3.0), (max(1, int(L / 0.1)), max(1, int(W / 0.1)), 1))
    p = sim.particles
    h_res = particle_surface_height(p.x[: p.n], p.radius[: p.n], bed_grid)
    # reduced (engine resolves particles outside the co-moving grid until at rest)
    sim2 = red_scene.sim
    rs = ReducedSimulation(sim2.particles, pred, grid, engine=sim2, cfl=cfl, predict_period=1 / 6, v0=v0)
    timer = _Timer()
    t1 = sim2.t
    f_red, t_red_series = [], []
    while sim2.t - t1 < duration - 1e-9:
        c = _blade_controls(names, sim2.bodies.velocity[red_scene.body])
        fl = timer(rs.step, dt_red, c)
        f_red.append(None if fl.force is None else np.asarray(fl.force, float).tolist())
        t_red_series.append(sim2.t - t1)
    t_red = timer.total
    p2 = sim2.particles
    h_red = particle_surface_height(p2.x[: p2.n], p2.radius[: p2.n], bed_grid)
    e_h = M.surface_height_error(h_res, h_red, float(bed_grid.voxel_size[0] * bed_grid.voxel_size[1]),
                                 h0=-0.0)
    force_err: dict[str, Any] = {}
    if f_pred and f_pred[0] is not None and hasattr(spec, "trajectory_phases"):
        ph = spec.trajectory_phases()
        t_push = (float(ph[0][0]), float(ph[0][0] + ph[1][0]))
        force_err["model_on_resolved"] = push_force_errors(ts, f_qs, f_pred, t_push, sample_dt)
        # the reduced run's force, averaged over the resolved samples' windows
        tr, fr = np.asarray(t_red_series), np.asarray([x if x is not None else [np.nan] * 3 for x in f_red])
        red_avg = []
        for te in ts:
            m = (tr > te - sample_dt + 1e-9) & (tr <= te + 1e-9)
            red_avg.append(fr[m].mean(axis=0).tolist() if m.any() else [np.nan] * 3)
        force_err["reduced"] = push_force_errors(ts, f_qs, red_avg, t_push, sample_dt)
    return ExperimentResult(
        name="blade", mode="reduced", t_real=duration, t_res=t_res, t_red=t_red, reduction=rs.reduction_factor(),
        error=float(e_h if np.isfinite(e_h) else 1.0), error_measure="final-surface relative E_h (eq. 13)",
        n_particles=int(p.n),
        settings={"scale": scale, "dt_red": dt_red, "cfl": cfl, "seed": seed, "model": str(model_path),
                  "controls": names, "dt": float(sim.dt)},
        extra={"E_v_mean": float(np.mean(ev)) if ev else None, "force": force_err},
        series={"t": ts, "E_v": ev, "force_resolved": f_res, "force_resolved_quasi_static": f_qs,
                "force_model_on_resolved": f_pred, "force_reduced": f_red})


# -- output ------------------------------------------------------------------------------

def table(results: list[ExperimentResult]) -> str:
    """Paper-Table-1-style text table."""
    head = f"{'experiment':16s} {'mode':9s} {'N':>7s} {'t_res/t_real':>12s} {'t_red/t_real':>12s} " \
           f"{'speed-up':>9s} {'reduction':>9s} {'accuracy':>9s}  error measure"
    lines = [head, "-" * len(head)]
    for r in results:
        lines.append(f"{r.name:16s} {r.mode:9s} {r.n_particles:7d} {r.t_res / r.t_real:12.3g} "
                     f"{r.t_red / r.t_real:12.3g} {r.speedup:9.3g} {r.reduction:9.3g} {100 * r.accuracy:8.1f}%  "
                     f"{r.error_measure}")
    return "\n".join(lines)


def write_json(path: str | Path, results: list[ExperimentResult], extra: dict | None = None) -> Path:
    """``{"experiments": [row...], ...}`` (see :meth:`ExperimentResult.row`)."""
    path = Path(path)
    doc = {"experiments": [r.row() for r in results], **(extra or {})}
    path.write_text(json.dumps(doc, indent=2, default=float))
    return path


def plot(results: list[ExperimentResult], out_dir: str | Path) -> list[Path]:
    """Error-over-time (and blade force) plots, one PNG per experiment."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    for r in results:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
        s = r.series
        for key in ("E_v", "E_v_weighted", "E_T", "E_h"):
            if s.get(key):
                axes[0].plot(s["t"][: len(s[key])], s[key], label=key)
        axes[0].set_xlabel("t (s)")
        axes[0].set_ylabel("error")
        axes[0].legend()
        axes[0].set_title(f"{r.name} ({r.mode})")
        if s.get("exit_pairs"):
            ep = np.asarray(s["exit_pairs"])
            axes[1].plot(ep[:, 0], ep[:, 1], ".", ms=2)
            m = float(ep.max()) if ep.size else 1.0
            axes[1].plot([0, m], [0, m], "-", color="orange")
            axes[1].set_xlabel("resolved exit time (s)")
            axes[1].set_ylabel("reduced exit time (s)")
        elif s.get("force_resolved"):
            fr = np.asarray(s["force_resolved"])
            axes[1].plot(s["t"], fr[:, 0], "--", label="fx resolved")
            axes[1].plot(s["t"], fr[:, 2], "--", label="fz resolved")
            if s.get("force_resolved_quasi_static"):
                fq = np.asarray(s["force_resolved_quasi_static"])
                axes[1].plot(s["t"], fq[:, 0], ":", color="k", lw=1, label="fx resolved, no m a")
            fp = [x for x in s.get("force_model_on_resolved", []) if x is not None]
            if fp:
                fp = np.asarray(fp)
                axes[1].plot(s["t"][: len(fp)], fp[:, 0], label="fx model")
                axes[1].plot(s["t"][: len(fp)], fp[:, -1], label="fz model")
            axes[1].set_xlabel("t (s)")
            axes[1].set_ylabel("force (N)")
            axes[1].legend()
        elif s.get("N_A"):
            axes[1].plot(s["N_A"], label="N_A")
            axes[1].plot(s["N"], label="N")
            axes[1].set_xlabel("reduced step")
            axes[1].legend()
        fig.tight_layout()
        pth = d / f"{r.name}.png"
        fig.savefig(pth, dpi=100)
        plt.close(fig)
        out.append(pth)
    return out


# -- throughput of the reduced step ------------------------------------------------------

def step_throughput(model_path: str | Path, counts=(100_000, 1_000_000), steps: int = 30, dt: float = 1 / 60,
                    j: float = 0.3, seed: int = 0) -> list[dict[str, float]]:
    """ms per fully reduced 60 Hz step for ``counts`` particles in the pile hopper at scale 1
    (random positions, walls, predictor every 0.17 s). The model must be on the pile grid.
    ``cpu_ms_per_step`` is the process CPU time (all threads): on a shared, loaded machine the
    wall time mostly measures the scheduler; with one thread the CPU time is the cost."""
    from granrom.core.dem.state import Particles
    from granrom.core.rom.reduced import ReducedSimulation
    from granrom.core.scene.geometry import inside_hopper, pile_walls
    from granrom.core.scene.outlet import Outlet
    from granrom.core.scene.spec import load_scene_spec

    pred = _predictor(model_path)
    spec = load_scene_spec("pile")
    walls = pile_walls(spec)
    rows = []
    rng = np.random.default_rng(seed)
    for n in counts:
        xs = []
        got = 0
        while got < n:
            x = np.column_stack([rng.uniform(-0.5 * spec.plateau_width_eff, 0.5 * spec.plateau_width_eff, 2 * n),
                                 rng.uniform(-0.45, 0.45, 2 * n) * spec.depth_eff,
                                 rng.uniform(0.2, spec.hopper_height, 2 * n)])
            x = x[inside_hopper(spec, x, 0.06)]
            xs.append(x)
            got += len(x)
        x = np.concatenate(xs)[:n]
        p = Particles.from_arrays(x, np.full(n, 0.05), 2500.0)
        out = Outlet(0.0, spec.sink_z, 0.0, spec.outlet_width_eff, every_steps=1)
        rs = ReducedSimulation(p, pred, pred.grid, walls=walls, outlet=out)
        rs.step(dt, {"outlet_velocity": j})  # warm-up
        rs.stats.__init__()
        t0 = time.perf_counter()
        c0 = time.process_time()
        for _ in range(steps):
            rs.step(dt, {"outlet_velocity": j})
        el = (time.perf_counter() - t0) / steps
        cpu = (time.process_time() - c0) / steps
        st = rs.stats
        import numba

        rows.append({"n": int(n), "ms_per_step": 1e3 * el, "cpu_ms_per_step": 1e3 * cpu,
                     "threads": int(numba.get_num_threads()),
                     "advect_ms_per_step": 1e3 * st.t_advect / max(st.steps, 1),
                     "cg_ms_per_prediction": 1e3 * st.t_cg / max(st.predictions, 1),
                     "predict_ms_per_prediction": 1e3 * st.t_predict / max(st.predictions, 1),
                     "predictions": st.predictions, "steps": st.steps, "real_time_60hz": el < 1 / 60})
    return rows


def result_dict(r: ExperimentResult) -> dict:
    return asdict(r)


# -- a quick model from a few resolved discharges (when no campaign model exists) ------

def quick_pile_model(out: str | Path, scale: float = 0.25, js=(0.1, 0.2, 0.3, 0.4, 0.5), duration: float = 6.0,
                     sample_dt: float = 1.0, snapshots_per_sample: int = 5, skip: float = 1.0, seed: int = 0,
                     state: str | Path | None = None, alphas=(0.1, 1.0, 10.0, 100.0)) -> Path:
    """Train a small pile model from resolved discharges of the experiment's initial state, one
    per outlet velocity in ``js``, sampled as in the paper (1 s averages of snapshots, the first
    ``skip`` s dropped). Much less data than a campaign, and the validation state is the training
    state: an optimistic model, for benchmarking the machinery when no campaign model exists."""
    from granrom.core.rom.modelfile import save_model
    from granrom.core.rom.train import ArraySamples, train_model
    from granrom.core.scene.initial import pile_state
    from granrom.core.scene.scene import build_scene
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("pile", scale=scale)
    state = state or pile_state(spec, seed=seed)
    P, U, T, J, run, tt = [], [], [], [], [], []
    grid = None
    for r, j in enumerate(js):
        sc = build_scene(spec, seed=seed, state=state)
        grid = sc.grid
        sc.set_controls({"outlet_velocity": float(j)})
        sim = sc.sim
        t0 = sim.t
        while sim.t - t0 < duration - 1e-9:
            m_acc = p_acc = t_acc = None
            for _ in range(snapshots_per_sample):
                sim.run(sample_dt / snapshots_per_sample)
                f = _cg(sim.particles, grid)
                m_acc = f.mass_density.copy() if m_acc is None else m_acc + f.mass_density
                p_acc = f.momentum_density.copy() if p_acc is None else p_acc + f.momentum_density
                t_acc = f.temperature * f.mass_density if t_acc is None else t_acc + f.temperature * f.mass_density
            if sim.t - t0 <= skip + 1e-9:
                continue
            rho = m_acc / snapshots_per_sample
            with np.errstate(invalid="ignore", divide="ignore"):
                u = np.where(m_acc[:, None] > 0, p_acc / np.maximum(m_acc[:, None], 1e-300), 0.0)
                tmp = np.where(m_acc > 0, t_acc / np.maximum(m_acc, 1e-300), 0.0)
            P.append(rho)
            U.append(u)
            T.append(tmp)
            J.append([j])
            run.append(r)
            tt.append(sim.t - t0)
    samples = ArraySamples(grid=grid, control_names=["outlet_velocity"], control_units=["m/s"], force_names=[],
                           force_units=[], P=np.asarray(P, np.float32), U=np.asarray(U, np.float32),
                           T=np.asarray(T, np.float32), J=np.asarray(J, np.float32),
                           F=np.zeros((len(P), 0), np.float32), run=np.asarray(run, np.int32),
                           t=np.asarray(tt, np.float32), attrs={"scale": scale})
    res = train_model(samples, "pile", alphas=alphas, seed=seed, progress=False,
                      extra_provenance={"quick_pile_model": f"{len(js)} discharges of {duration} s at scale {scale}"})
    return save_model(out, res.model)
