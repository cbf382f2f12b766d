"""``blade`` (paper Fig. 12-14): the standard blade trajectory, resolved and reduced (see
:mod:`granrom.core.experiments`)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from granrom.core.experiments.common import (ExperimentResult, Timer, check_grid, check_twin_amplitude,
                                             coarse_grain_particles, extrapolation_since, load_predictor,
                                             perturb_positions, sim_progress)
from granrom.core.rom import metrics as M

_RESOLVED_CACHE: dict = {}
"""Resolved blade runs of this process, for ``blade(reuse_resolved=True)``."""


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


def push_window(profile) -> tuple[float, float]:
    """(start, end) of the push phase of a blade trajectory profile, s: from the end of the
    initial lowering (the first knot with vz >= 0) to the next knot where the blade stops moving
    forward (vx <= 0: the raise or the reverse); a profile's ``meta["t_push"]`` wins."""
    tp = (profile.meta or {}).get("t_push")
    if tp and tp[0] is not None and tp[1] is not None:
        return float(tp[0]), float(tp[1])
    t = profile.t
    vx = profile.values.get("blade_velocity", np.zeros_like(t))
    vz = profile.values.get("blade_vertical_velocity", np.zeros_like(t))
    i0 = next((i for i in range(len(t)) if vz[i] >= 0), len(t) - 1)
    i1 = next((i for i in range(i0, len(t)) if vx[i] <= 0), len(t) - 1)
    return float(t[i0]), float(t[i1])


def blade(model_path: str | Path, scale: float = 0.5, duration: float | None = None, dt_red: float = 1 / 60,
          cfl: float = 0.3, sample_dt: float = 1 / 6, seed: int = 0, progress: bool = False,
          overrides: dict[str, Any] | None = None, name: str = "blade", trajectory=None,
          pred=None, twin: float | None = None, packing: str | None = None,
          exits: str = "freeze", reuse_resolved: bool = False) -> ExperimentResult:
    """Paper Fig. 12-14 (see module doc).

    ``trajectory``: the blade's prescribed motion, ``"standard"`` (default) or a control profile
    of ``blade_velocity`` and ``blade_vertical_velocity`` (:class:`~granrom.core.profiles.Profile`,
    e.g. a held-out one); both runs follow it (default duration: the profile's). ``pred``: a
    loaded predictor to use instead of loading ``model_path`` again. ``packing``: the reduced
    run's packing correction (None, ``"relax"``, ``"settle"``:
    :class:`~granrom.core.rom.reduced.ReducedSimulation`); ``exits``: what the reduced run's
    particles leaving the co-moving grid do (``"freeze"``, ``"release"``: the same).

    The model's controls come from the blade's velocity (``blade_velocity`` = vx and, for a model
    that has it, ``blade_vertical_velocity`` = vz). Forces: ``force_resolved`` is the resolved
    reaction averaged over every engine step of a sample (it includes the inertial impulses
    ``m dv / T`` of the trajectory's velocity steps); ``force_resolved_quasi_static`` the same
    without the inertial term (weight and contact forces: what the model is trained on). The
    push-phase errors of fx (:func:`push_force_errors`) are in ``extra["force"]``: of the model
    on the resolved occupancy, and of the reduced run's force averaged over the same windows.
    ``overrides``: scene spec fields (e.g. ``{"bed_front_margin": 2.5}``). ``twin`` (m): also run
    a resolved twin from the bed with every particle moved by about this much
    (:func:`~granrom.core.experiments.common.perturb_positions`) and report the final-surface E_h
    and the push-phase fx error between the two resolved runs (``extra["floor"]``). ``progress``: a bar
    over simulated time for each run (stderr). ``reuse_resolved``: take the resolved run (and its
    timing) from an earlier call in this process with the same scene, bed, trajectory, duration,
    sampling and model (``bench rom --sweep``: one resolved run per profile for every setting)."""
    from granrom.core.cg.fields import particle_surface_height
    from granrom.core.grid import GridSpec
    from granrom.core.rom.scene import ReducedScene
    from granrom.core.rom.scene_setup import settled_state
    from granrom.core.scene.scene import build_scene
    from granrom.core.scene.spec import load_scene_spec

    if twin is not None:
        check_twin_amplitude(twin)
    spec = load_scene_spec("blade", scale=scale, **(overrides or {}))
    traj = "standard" if trajectory is None else trajectory
    custom = not isinstance(traj, str)
    res_scene = build_scene(spec, seed=seed, trajectory=traj)
    grid = res_scene.grid
    pred = pred if pred is not None else load_predictor(model_path)
    check_grid(pred, grid)
    names = list(pred.control_names)
    if duration is None and custom:
        duration = float(traj.duration)
    if duration is None:
        duration = float(sum(ph[0] for ph in spec.trajectory_phases())) if hasattr(spec, "trajectory_phases") else 9.0
    v0 = float(getattr(pred.model, "v0", 0.0) or 1.0)
    L, W = spec.bed_length, spec.bed_width_eff
    bed_grid = GridSpec((0.0, -0.5 * W, -0.5), (L, W, 3.0), (max(1, int(L / 0.1)), max(1, int(W / 0.1)), 1))

    def resolved(scene, label: str = "resolved"):
        """One resolved run: E_v of the model on the resolved state, measured force, final surface."""
        sim = scene.sim
        b = scene.body
        weight = float(sim.bodies.mass[b]) * (-np.asarray(sim.gravity, dtype=np.float64))
        timer = Timer()
        ts, ev, f_res, f_qs, f_pred = [], [], [], [], []
        t0 = sim.t
        with sim_progress(f"{name} {label} (bed {seed})", duration, progress) as bar:
            while sim.t - t0 < duration - 1e-9:
                nsteps = max(1, int(round(sample_dt / sim.dt)))
                # force time-averaged over the sample's steps (paper: 1/6 s), summed by the engine
                sim.reset_body_force_sums()
                timer(sim.step, nsteps)
                rsum, csum, k = sim.body_force_sums()
                f_res.append((rsum[b] / k).tolist())
                f_qs.append(((k * weight - csum[b]) / k).tolist())
                org = grid.world_origin(sim.bodies.position[b])
                f = coarse_grain_particles(sim.particles, grid, origin=org)
                c = _blade_controls(names, sim.bodies.velocity[b])
                out = pred.predict(f.occupancy, [c[n] for n in names], fill=pred.fill_of(f.mass_density))
                ts.append(sim.t - t0)
                ev.append(M.velocity_error(f.velocity, out.velocity, v0, mask=f.mass_density > 0))
                f_pred.append(None if out.force is None else np.asarray(out.force, float).tolist())
                bar.update(sim.t - t0 - bar.n)
        # the final surface on a world grid over the bed
        p = sim.particles
        h = particle_surface_height(p.x[: p.n], p.radius[: p.n], bed_grid)
        return timer, ts, ev, f_res, f_qs, f_pred, h

    sim = res_scene.sim
    p = sim.particles
    key = None
    if reuse_resolved:
        tk = (traj.name, tuple(np.asarray(traj.t).tolist()),
              tuple((k, tuple(np.asarray(v).tolist())) for k, v in sorted(traj.values.items()))) if custom else traj
        key = (float(scale), tuple(sorted((overrides or {}).items())), int(seed), tk, float(duration),
               float(sample_dt), str(model_path))
    if key is not None and key in _RESOLVED_CACHE:
        t_res, cpu_res, ts, ev, f_res, f_qs, f_pred, h_res = _RESOLVED_CACHE[key]
    else:
        timer, ts, ev, f_res, f_qs, f_pred, h_res = resolved(res_scene)
        t_res, cpu_res = timer.total, timer.cpu
        if key is not None:
            _RESOLVED_CACHE[key] = (t_res, cpu_res, ts, ev, f_res, f_qs, f_pred, h_res)
    # reduced (engine resolves particles outside the co-moving grid until at rest), on the same
    # settled bed with the same trajectory (the service's reduced scene, with the engine)
    red = ReducedScene(spec, pred, "reduced", initial=settled_state(spec, seed=seed), grid=grid, engine=True,
                       trajectory=traj, cfl=cfl, predict_period=1 / 6, v0=v0, seed=seed, packing=packing,
                       exits=exits)
    rs, sim2 = red.sim, red.scene.sim
    ex0 = dict(getattr(pred, "extrapolation", {}) or {})
    timer = Timer()
    t1 = sim2.t
    f_red, t_red_series = [], []
    with sim_progress(f"{name} reduced (bed {seed})", duration, progress) as bar:
        while sim2.t - t1 < duration - 1e-9:
            c = _blade_controls(names, sim2.bodies.velocity[red.scene.body])
            fl = timer(red.step, dt_red, c)
            f_red.append(None if fl.force is None else np.asarray(fl.force, float).tolist())
            t_red_series.append(sim2.t - t1)
            bar.update(sim2.t - t1 - bar.n)
    t_red, cpu_red = timer.total, timer.cpu
    extrap = extrapolation_since(pred, ex0)
    p2 = sim2.particles
    h_red = particle_surface_height(p2.x[: p2.n], p2.radius[: p2.n], bed_grid)
    e_h = M.surface_height_error(h_res, h_red, float(bed_grid.voxel_size[0] * bed_grid.voxel_size[1]),
                                 h0=-0.0)
    force_err: dict[str, Any] = {}
    t_push = None
    if f_pred and f_pred[0] is not None and hasattr(spec, "trajectory_phases"):
        if custom:
            t_push = push_window(traj)
        else:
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
    floor = None
    if twin is not None:
        tw_scene = build_scene(spec, seed=seed, trajectory=traj)
        perturb_positions(tw_scene.sim.particles, twin)
        tw_scene.sim.invalidate()
        _, ts_tw, _, _, fqs_tw, _, h_tw = resolved(tw_scene, "resolved twin")
        e_tw = M.surface_height_error(h_res, h_tw, float(bed_grid.voxel_size[0] * bed_grid.voxel_size[1]), h0=-0.0)
        floor = {"perturbation_m": float(twin), "E_h_final": float(e_tw) if np.isfinite(e_tw) else None}
        if t_push is not None:
            fe = push_force_errors(ts, f_qs, fqs_tw[: len(ts)], t_push, sample_dt)
            floor["force_rel_error"] = fe.get("fx_mean_relative_error")
    return ExperimentResult(
        name=name, mode="reduced", t_real=duration, t_res=t_res, t_red=t_red, reduction=rs.reduction_factor(),
        error=float(e_h if np.isfinite(e_h) else 1.0), error_measure="final-surface relative E_h (eq. 13)",
        n_particles=int(p.n),
        settings={"scale": scale, "dt_red": dt_red, "cfl": cfl, "seed": seed, "model": str(model_path),
                  "packing": packing, "exits": exits,
                  "controls": names, "dt": float(sim.dt), "overrides": dict(overrides or {}),
                  "trajectory": traj.name if custom else traj, "t_push": list(t_push) if t_push else None},
        extra={"E_v_mean": float(np.mean(ev)) if ev else None, "force": force_err,
               "cpu_res_s": cpu_res, "cpu_red_s": cpu_red, **({} if floor is None else {"floor": floor})},
        extrapolation=extrap,
        series={"t": ts, "E_v": ev, "force_resolved": f_res, "force_resolved_quasi_static": f_qs,
                "force_model_on_resolved": f_pred, "force_reduced": f_red})
