"""``pile-fill`` (paper Fig. 8/9): the pile filled from empty and discharged, resolved and
adaptive (see :mod:`granrom.core.experiments`)."""
from __future__ import annotations

import dataclasses

import math
from pathlib import Path
from typing import Callable

import numpy as np

from granrom.core.experiments.common import (ExperimentResult, Timer, check_grid, extrapolation_since, load_predictor,
                                             sim_progress, warm_once)
from granrom.core.rom import metrics as M


def fill_schedule(spec, duration: float, rate_fraction: float = 0.6) -> Callable[[float], dict[str, float]]:
    """Controls over time for the fill-and-discharge experiment (a shortened Fig. 8b): inflow at
    ``rate_fraction`` of the emitter's largest rate for the first 45 %, outflow at 0.3 m/s from
    30 %, then 0.5 m/s, then 1 m/s for the last 20 %."""
    rate = float(rate_fraction) * spec.emitter_rate_max_eff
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
              progress: bool = False, rate_fraction: float = 0.6, name: str = "pile-fill",
              policy: dict | None = None, reuse_resolved: bool = False,
              reference_dir: str | Path | None = None, field_correction: str | None = "auto",
              twin_seed: int | None = None, interleave: bool = True,
              outlet_boundary: bool | None = None, packing: str | None = None) -> ExperimentResult:
    """Paper Fig. 8/9 (see module doc). ``surface_depth`` d_s, m: the paper's 0.5 m is for its
    scale-1 hopper (8.4 m deep); the scale-0.25 hopper is 2.1 m deep with the same particles, and
    0.25 m kept the accuracy of 0.5 m at a smaller resolved fraction (docs/reduced.md).
    ``policy``: further :class:`~granrom.core.rom.adaptive.AdaptivePolicy` fields (e.g.
    ``{"kinematic_overlap_speed": None}``); the policy used is in ``settings["policy"]``.
    ``field_correction``: of the adaptive run's field (:class:`~granrom.core.rom.reduced.ReducedSimulation`).
    ``progress``: a bar over simulated time for each run (stderr).
    ``interleave`` (default): the resolved and the adaptive run advance in turns, a sample (1 s)
    at a time, so both are timed under the same machine conditions (on a shared virtual machine
    the same adaptive run took 104 and 148 CPU-s an hour apart); their trajectories are the same
    as run one after the other (``settings["interleaved"]``). Not with a reused resolved run.
    ``outlet_boundary``: the adaptive run's field takes the outlet's piston as its boundary value
    over the opening (:class:`~granrom.core.rom.scene.ReducedScene`; None: its default, on).
    ``packing``: the adaptive run's packing correction of its reduced rows (None, ``"relax"``,
    ``"settle"``: :class:`~granrom.core.rom.reduced.ReducedSimulation`).

    The resolved run is saved as a reference (:mod:`granrom.core.experiments.reference`, in
    ``reference_dir``, default the cache); with ``reuse_resolved`` a saved reference of the same
    scene, schedule, seed and engine code is used instead of running it again
    (``settings["resolved_reference"]["reused"]``; the speed-up then compares with that run's
    timing). ``twin_seed``: also take (or run and save) the resolved run of another scene seed,
    the same schedule with another emitter stream, and report the same E_h between the two resolved
    runs (``extra["floor"]``, ``extra["accuracy_floor"]``): the flow's own run-to-run scatter."""
    if twin_seed is not None and int(twin_seed) == int(seed):
        raise ValueError(f"the resolved twin needs another seed than the run's ({seed})")
    from granrom.core.rom.adaptive import AdaptivePolicy
    from granrom.core.rom.scene import ReducedScene
    from granrom.core.rom.scene_setup import empty_state
    from granrom.core.scene.scene import build_scene
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("pile", scale=scale)
    res_scene = build_scene(spec, seed=seed)
    grid = res_scene.grid
    pred = load_predictor(model_path)
    check_grid(pred, grid)
    sched = fill_schedule(spec, duration, rate_fraction)
    h0 = hopper_floor(spec, grid)
    cell = float(grid.voxel_size[0] * grid.voxel_size[1])
    v0 = float(getattr(pred.model, "v0", 0.0) or 1.0)
    # resolved, in the chunks of the adaptive run's steps (ceil(dt_red / dt) DEM steps), sampled
    # at the same instants (the first chunk end at or after each sample time) with the same
    # control values: the surfaces change fast while filling (the stream), so surfaces a
    # fraction of a step apart differ by more than the model error

    from granrom.core.experiments import reference as R

    class Resolved:
        """The resolved run of scene seed ``seed_r``, stepped on demand: :meth:`advance` to a
        sample count (so it can run interleaved with the adaptive one), :meth:`result` runs it to
        the end and saves it as a reference. ``reuse``: taken from a saved reference instead when
        one matches (then it is complete from the start)."""

        def __init__(self, scene, seed_r: int, reuse: bool, label: str) -> None:
            self.scene, self.sim = scene, scene.sim
            self.key = R.reference_key(spec, duration=duration, dt_red=dt_red, sample_dt=sample_dt, seed=seed_r,
                                       rate_fraction=rate_fraction, dt=self.sim.dt, experiment="pile-fill")
            self.timer, self.h, self.ns = Timer(), [], []
            self.t0 = self.sim.t
            self.ref = R.load(name, self.key, reference_dir) if reuse else None
            self.bar = None
            if self.ref is not None:
                print(f"{name}: resolved run (seed {seed_r}) taken from {self.ref.path} (saved {self.ref.created}; "
                      "its timing, not this run's)", flush=True)
                self.h, self.ns = list(self.ref.h), [int(k) for k in self.ref.n]
            else:
                self.bar = sim_progress(f"{name} {label} (seed {seed_r})", duration, progress)

        @property
        def done(self) -> bool:
            return self.ref is not None or self.sim.t - self.t0 >= duration - 1e-9

        def advance(self, samples: float = np.inf) -> None:
            """Step until ``samples`` surfaces are taken or the run is over."""
            sim, scene = self.sim, self.scene
            while not self.done and len(self.h) < samples:
                tt = sim.t - self.t0
                scene.set_controls(sched(np.floor(tt / sample_dt + 1e-9) * sample_dt))
                self.timer(sim.step, max(1, int(math.ceil(dt_red / sim.dt - 1e-9))))
                self.bar.update(sim.t - self.t0 - self.bar.n)
                while sim.t - self.t0 >= (len(self.h) + 1) * sample_dt - 1e-9:
                    self.h.append(_fill_surface(sim.particles, grid, h0))
                    self.ns.append(int(sim.particles.n))
                    self.bar.set_postfix(N=self.ns[-1], refresh=False)

        def result(self):
            """(surfaces, N per sample, wall s, CPU s, final N, info) of the whole run."""
            ref = self.ref
            if ref is not None:
                return (self.h, self.ns, ref.t_res, ref.cpu_res, ref.n_final,
                        {"reused": True, "file": str(ref.path), "created": ref.created})
            self.advance()
            self.bar.close()
            t, cpu, n = self.timer.total, self.timer.cpu, self.sim.particles.n
            try:
                info = {"reused": False, "file": str(R.save(name, self.key, self.h, self.ns, t, cpu, n, reference_dir))}
            except OSError as e:  # a full or read-only cache must not cost the run
                print(f"{name}: could not save the resolved reference ({e})", flush=True)
                info = {"reused": False, "file": None, "error": str(e)}
            return self.h, self.ns, t, cpu, n, info

    res = Resolved(res_scene, seed, reuse_resolved, "resolved")
    if not interleave:
        res.advance()
    h_res = res.h
    # adaptive, from the empty hopper (the service's adaptive scene)
    pol = AdaptivePolicy(**{"eps": eps, "v0": 1.0, "surface_depth": surface_depth, **(policy or {})})

    def make_scene():
        return ReducedScene(spec, pred, "adaptive", initial=empty_state(), grid=grid, policy=pol,
                            predict_period=dt_red, v0=v0, record_counts=True, seed=seed,
                            field_correction=field_correction, outlet_boundary=outlet_boundary, packing=packing)

    c0 = sched(0.0)
    warm_once(pred, make_scene, {**c0, **{n: c0.get(n, 0.0) for n in pred.control_names}}, dt_red,
              ("fill", spec.scale, grid.shape, field_correction, outlet_boundary, packing))
    red = make_scene()
    rs, sim2 = red.sim, red.scene.sim
    ex0 = dict(getattr(pred, "extrapolation", {}) or {})
    timer = Timer()
    eh, ts = [], []
    k = 0
    t0 = sim2.t
    with sim_progress(f"{name} adaptive", duration, progress) as bar:
        while sim2.t - t0 < duration - 1e-9:
            tt = sim2.t - t0
            names = pred.control_names
            c = sched(np.floor(tt / sample_dt + 1e-9) * sample_dt)  # the resolved run's control values
            timer(red.step, dt_red, {**c, **{n: c.get(n, 0.0) for n in names}})
            bar.update(sim2.t - t0 - bar.n)
            res.advance(int(np.floor((sim2.t - t0) / sample_dt + 1e-9)))  # interleaved: up to the samples reached
            while k < len(h_res) and sim2.t - t0 >= (k + 1) * sample_dt - 1e-9:
                eh.append(M.surface_height_error(h_res[k], _fill_surface(sim2.particles, grid, h0), cell, h0=h0))
                ts.append((k + 1) * sample_dt)
                k += 1
                bar.set_postfix(E_h=f"{eh[-1]:.3f}", refresh=False)
    t_red, cpu_red = timer.total, timer.cpu
    extrap = extrapolation_since(pred, ex0)
    h_res, n_samples, t_res, cpu_res, n_res, ref_info = res.result()
    twin = None
    if twin_seed is not None:
        # always reused when saved: the twin is a reference, not the run being timed
        twin = Resolved(build_scene(spec, seed=int(twin_seed)), int(twin_seed), True, "resolved twin").result()
    # E_h is relative to the material volume: it diverges as the hopper empties (paper: "increases
    # towards the end when there is less remaining material"); the accuracy uses the samples with
    # at least 20 % of the largest resolved volume
    vol = np.array([float(np.sum(h - h0)) for h in h_res[: len(eh)]])
    keep = (vol >= 0.2 * vol.max()) if vol.size and vol.max() > 0 else np.zeros(len(eh), bool)
    finite = [e for e, k in zip(eh, keep) if k and np.isfinite(e)]
    err = float(np.mean(finite)) if finite else 1.0
    floor = None
    if twin is not None:
        m = min(len(h_res), len(twin[0]))
        eh_twin = [M.surface_height_error(h_res[i], twin[0][i], cell, h0=h0) for i in range(m)]
        used = [e for e, k in zip(eh_twin, keep[:m]) if k and np.isfinite(e)]
        floor = {"twin_seed": int(twin_seed), "E_h_mean": float(np.mean(used)) if used else None,
                 "E_h_median": float(np.median(used)) if used else None, "samples_used": len(used),
                 "reference": twin[5], "E_h": [float(e) for e in eh_twin]}
    return ExperimentResult(
        name=name, mode="adaptive", t_real=duration, t_res=t_res, t_red=t_red,
        reduction=rs.reduction_factor(), error=err,
        error_measure="mean relative E_h (eq. 13) while >= 20% of the peak volume",
        n_particles=n_res, mean_particles=float(np.mean(n_samples)) if n_samples else float(n_res),
        peak_particles=int(max(n_samples)) if n_samples else int(n_res),
        settings={"scale": scale, "dt_red": dt_red, "eps": eps, "surface_depth": surface_depth, "seed": seed,
                  "field_correction": red.field_correction, "outlet_boundary": bool(red.outlet_boundary),
                  "packing": packing, "model": str(model_path), "rate_fraction": rate_fraction, "duration": duration,
                  "policy": dataclasses.asdict(pol), "resolved_reference": ref_info,
                  "interleaved": bool(interleave and not ref_info.get("reused"))},
        extra={"E_h_median": float(np.median(finite)) if finite else None,
               "E_h_fraction_below_10pct": float(np.mean(np.asarray(finite) < 0.1)) if finite else None,
               "samples_used": int(np.count_nonzero(keep)),
               "cpu_res_s": cpu_res, "cpu_red_s": cpu_red, "speedup_cpu": cpu_res / cpu_red if cpu_red > 0 else None,
               "engine_s": rs.stats.t_engine, "classify_s": rs.stats.t_classify, "advect_s": rs.stats.t_advect,
               "cg_s": rs.stats.t_cg, "predict_s": rs.stats.t_predict, "engine_skipped": rs.stats.engine_skipped,
               "reduced_steps": rs.stats.steps, "engine_steps": int(sim2.step_count),
               "reduction_particle_weighted": (float(np.sum(rs.stats.n_resolved_samples))
                                               / max(float(np.sum(rs.stats.n_total_samples)), 1.0)),
               "parking": rs.split.parking_stats(), "release": rs.split.release_stats(),
               **({} if floor is None else {"floor": {k: v for k, v in floor.items() if k != "E_h"},
                                           "accuracy_floor": (None if floor["E_h_mean"] is None
                                                              else 1.0 - floor["E_h_mean"])})},
        extrapolation=extrap,
        series={"t": ts, "E_h": eh, "N_resolved": n_samples, "N_A": list(map(int, rs.stats.n_resolved_samples)),
                "N": list(map(int, rs.stats.n_total_samples)),
                **({} if floor is None else {"E_h_floor": floor["E_h"][: len(eh)]})})


def _fill_surface(p, grid, h0: np.ndarray) -> np.ndarray:
    """Surface height (nx, ny), m, of the pile-fill experiment: per column the top of the
    particles, not below the empty hopper's floor ``h0`` (an empty column: the floor)."""
    from granrom.core.cg.fields import particle_surface_height

    n = p.n
    return np.maximum(particle_surface_height(p.x[:n], p.radius[:n], grid), h0)


def hopper_floor(spec, grid) -> np.ndarray:
    """(nx, ny) height of the empty hopper's floor under each grid column (reference h0), m."""
    c = grid.centres().reshape(*grid.shape, 3)[:, :, 0, :]
    ax = np.abs(c[..., 0])
    z = (ax - 0.5 * spec.outlet_width_eff) * math.tan(math.radians(spec.wall_angle_deg))
    return np.clip(z, 0.0, spec.hopper_height)


