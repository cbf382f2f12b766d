"""Held-out experiments: resolved against reduced from the same state under control profiles no
campaign trained on (issue 15).

``heldout-pile`` (fully reduced, as ``pile-discharge``): for each profile (the seeded generator
:mod:`granrom.core.profiles.heldout`, or the user's files), the filled pile run resolved and
reduced from the same state with the same controls (:func:`pile_discharge.pile_profile_run`).
Per profile: the surface height error E_h (eq. 13, relative form, against the empty hopper's
floor) at every ``sample_dt``, and its time mean over the samples while at least 30 % of the
initial material volume remains in the resolved run; the exit times of the initial particles
(MAD against the mean resolved exit time and against the discharge duration); E_v of the model
on the resolved occupancy (eq. 12, unweighted and mass-weighted, means over the samples with
material); the wall times and the fraction of the reduced run's predictions that extrapolated.
Over the profiles: ``accuracy`` = 1 - median time-mean E_h, ``speedup`` = median speed-up
(wall time of the stepping; ``speedup_cpu`` the same in process CPU time, the fairer number on
a loaded machine),
``exit_mad_over_mean_exit`` = median, and the medians of the rest.

``heldout-blade`` (reduced with the engine for the particles outside the grid, as ``blade``):
each profile is a blade trajectory, prescribed in both runs (:func:`blade.blade` with
``trajectory=``). ``accuracy`` = 1 - median final-surface E_h; ``force_rel_error`` = median of
the push-phase mean fx relative error of the model on the resolved occupancy (the built-in blade
experiment's headline force number), beside it the reduced run's own
(``force_rel_error_reduced``); E_v over time.

The result is an :class:`ExperimentResult` whose ``row()`` carries these fields and the list of
per-profile rows (``per_profile``); ``speedup`` is the median over the profiles.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from granrom.core.experiments.common import ExperimentResult, check_twin_amplitude, load_predictor
from granrom.core.rom import metrics as M

HELDOUT_EXPERIMENTS = ("heldout-pile", "heldout-blade")
REMAINING_FRACTION = 0.3
"""heldout-pile: E_h is averaged over the samples with at least this fraction of the initial volume."""


def _median(xs) -> float | None:
    a = np.asarray([x for x in xs if x is not None and np.isfinite(x)], dtype=np.float64)
    return float(np.median(a)) if a.size else None


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


@dataclass
class ProfilesResult(ExperimentResult):
    """An experiment over several profiles: ``summary`` (the medians) and ``per_profile`` rows."""

    summary: dict[str, Any] = field(default_factory=dict)
    per_profile: list[dict[str, Any]] = field(default_factory=list)

    @property
    def speedup(self) -> float:
        s = self.summary.get("speedup")
        return float(s) if s is not None else super().speedup

    @property
    def speedup_cpu(self) -> float | None:
        s = self.summary.get("speedup_cpu")
        return float(s) if s is not None else super().speedup_cpu

    def row(self) -> dict[str, Any]:
        r = super().row()
        r["speedup"] = self.speedup
        r.update(self.summary)
        r["profiles"] = len(self.per_profile)
        r["per_profile"] = self.per_profile
        return r


def model_scale(model_path) -> float | None:
    """The scene scale a model file was trained at: its scene spec's (provenance ``scene_spec``)
    or provenance ``scale``, if the built-in scene at that scale has the model's grid; else None
    (e.g. a synthetic model, whose provenance records no scene scale)."""
    import json

    from granrom.core.rom.modelfile import load_model
    from granrom.core.scene.spec import load_scene_spec

    m = load_model(model_path)
    prov = m.provenance
    cands = []
    try:
        cands.append(float(json.loads(str(prov.get("scene_spec", "{}"))).get("scale")))
    except (TypeError, ValueError, AttributeError):
        pass
    try:
        cands.append(float(prov["scale"]))
    except (KeyError, TypeError, ValueError):
        pass
    for sc in cands:
        try:
            if load_scene_spec(m.scene, scale=sc).grid() == m.grid:
                return sc
        except (ValueError, FileNotFoundError):
            continue
    return None


def _extrap_total(rows, key="extrapolation") -> dict[str, Any]:
    tot: dict[str, Any] = {}
    for r in rows:
        for k, v in (r.get(key) or {}).items():
            if k != "fraction" and v is not None:
                tot[k] = tot.get(k, 0) + int(v)
    n = tot.get("predictions", 0)
    tot["fraction"] = tot.get("extrapolating", 0) / n if n else None
    return tot


# -- pile ------------------------------------------------------------------------------------
def pile_profile_metrics(run: dict, remaining: float = REMAINING_FRACTION) -> dict[str, Any]:
    """The per-profile numbers of heldout-pile from :func:`pile_discharge.pile_profile_run`."""
    h0, cell = run["h0"], run["cell_area"]
    v_init = float(np.sum(run["h_init"] - h0)) * cell
    n = min(len(run["h_res"]), len(run["h_red"]))
    eh, v_res, v_red = [], [], []
    for a, b in zip(run["h_res"][:n], run["h_red"][:n]):
        eh.append(M.surface_height_error(a, b, cell, h0=h0))
        v_res.append(float(np.sum(a - h0)) * cell)
        v_red.append(float(np.sum(b - h0)) * cell)
    keep = np.asarray(v_res) >= remaining * v_init if v_init > 0 else np.zeros(n, bool)
    used = [e for e, k in zip(eh, keep) if k and np.isfinite(e)]
    ids0 = run["ids0"]
    res_exit = {i: t for i, t in run["res_exit"].items() if i in ids0}
    red_exit = {i: t for i, t in run["red_exit"].items() if i in ids0}
    cmp_ = M.compare_exit_times(res_exit, red_exit, bin_width=1.0, t_max=run["t"][-1] if run["t"] else None)
    occ = np.asarray(run["occupied"]) > 0

    def live_mean(key):
        a = np.asarray(run[key], dtype=np.float64)[occ] if len(run[key]) else np.zeros(0)
        return float(np.mean(a)) if a.size else None

    return {"t_res": run["t_res"], "t_red": run["t_red"],
            "speedup": run["t_res"] / run["t_red"] if run["t_red"] > 0 else None,
            "cpu_res": run["cpu_res"], "cpu_red": run["cpu_red"],
            "speedup_cpu": run["cpu_res"] / run["cpu_red"] if run["cpu_red"] > 0 else None,
            "E_h_mean": float(np.mean(used)) if used else None, "E_h_samples": len(used),
            "E_h_final": _num(eh[-1]) if eh else None,
            "volume_initial_m3": v_init, "volume_final_resolved_m3": v_res[-1] if v_res else None,
            "volume_final_reduced_m3": v_red[-1] if v_red else None,
            "exit_n_common": cmp_.n_common, "exit_only_resolved": cmp_.n_only_resolved,
            "exit_only_reduced": cmp_.n_only_reduced, "exit_bias_s": _num(cmp_.bias), "exit_mad_s": _num(cmp_.mad),
            "exit_mean_s": _num(cmp_.mean_exit_time), "exit_mad_over_mean_exit": _num(cmp_.relative_mad),
            "discharge_duration_s": _num(cmp_.discharge_duration),
            "exit_mad_over_discharge_duration": _num(cmp_.duration_relative_mad),
            "E_v": live_mean("E_v"), "E_v_weighted": live_mean("E_v_weighted"), "E_T": live_mean("E_T"),
            "n_particles": run["n0"], "predictions": run["predictions"],
            "extrapolated_fraction": run["extrapolation"]["fraction"], "extrapolation": run["extrapolation"],
            "extrapolation_model_on_resolved": run["extrapolation_resolved"],
            "_series": {"t": list(run["t"]), "E_h": [_num(e) for e in eh],
                        "volume_resolved": [v / v_init if v_init > 0 else None for v in v_res],
                        "volume_reduced": [v / v_init if v_init > 0 else None for v in v_red]}}


def heldout_pile(model_path: str | Path, profiles=None, k: int = 5, profile_seed: int = 0, scale: float = 0.25,
                 duration: float = 20.0, dt_red: float = 0.17, cfl: float = 0.3, sample_dt: float = 0.5,
                 seed: int = 0, state: str | Path | None = None, beyond: float = 0.2,
                 name: str = "heldout-pile", progress: bool = False,
                 field_correction: str | None = "auto", packing: str | None = None,
                 noise_floor: float | None = None, outlet_boundary: bool | None = None) -> ProfilesResult:
    """``heldout-pile`` (see module doc). ``profiles``: a list of
    :class:`~granrom.core.profiles.Profile` (default: ``k`` held-out profiles of generator seed
    ``profile_seed`` over the model's outlet-velocity envelope, ``beyond`` above its top);
    ``duration``: s per profile (default 20; a user's profile: its own duration if longer than 0);
    ``seed``/``state``: the initial state (default the cached filled pile of ``seed``, as
    ``pile-discharge``); ``field_correction``, ``packing``, ``outlet_boundary``: of the reduced runs (see
    :class:`~granrom.core.rom.reduced.ReducedSimulation`). ``noise_floor`` (m): also run a resolved
    twin of each profile from the state with every position moved by about this much
    (:func:`~granrom.core.experiments.pile_discharge.pile_twin_run`) and report the same measures
    between the two resolved runs (per profile ``floor``; ``summary["accuracy_floor"]`` = 1 -
    their median E_h): the run-to-run scatter of the flow itself, beside the model's error."""
    from granrom.core.experiments.pile_discharge import pile_profile_run
    from granrom.core.profiles import check_scene_controls

    if noise_floor is not None:
        check_twin_amplitude(noise_floor)
    from granrom.core.profiles.heldout import heldout_profiles
    from granrom.core.scene.pile_state import pile_state
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("pile", scale=scale)
    pred = load_predictor(model_path)
    env = pred.model.envelope
    names = list(pred.control_names)
    j_range = None
    if "outlet_velocity" in names:
        i = names.index("outlet_velocity")
        j_range = (float(env.control_min[i]), float(env.control_max[i]))
    generated = profiles is None
    if generated:
        profiles = heldout_profiles("pile", k, seed=profile_seed, scale=scale, duration=duration, j_range=j_range,
                                    beyond=beyond)
    for p in profiles:
        check_scene_controls(p, spec)
    state = state or pile_state(spec, seed=seed, progress=progress)
    rows, series = [], []
    used_correction = used_boundary = None
    for p in profiles:
        dur = duration if generated else float(p.duration if p.duration > 0 else duration)
        run = pile_profile_run(pred, spec, state, p, dur, dt_red=dt_red, cfl=cfl, sample_dt=sample_dt, seed=seed,
                               field_correction=field_correction, packing=packing, outlet_boundary=outlet_boundary)
        used_correction, used_boundary = run["field_correction"], run["outlet_boundary"]
        m = pile_profile_metrics(run)
        s = m.pop("_series")
        if noise_floor is not None:
            from granrom.core.experiments.pile_discharge import pile_twin_run

            twin = pile_twin_run(pred, spec, state, p, dur, amplitude=noise_floor, sample_dt=sample_dt, seed=seed)
            fm = pile_profile_metrics({**run, "h_red": twin["h"], "red_exit": twin["exit"], "t_red": twin["t_res"],
                                       "cpu_red": run["cpu_res"]})
            m["floor"] = {k: fm[k] for k in ("E_h_mean", "E_h_samples", "exit_mad_over_mean_exit",
                                              "exit_mad_over_discharge_duration", "exit_bias_s")}
            s["E_h_floor"] = fm["_series"]["E_h"]
        j_lo, j_hi = p.range("outlet_velocity") if "outlet_velocity" in p.names else (0.0, 0.0)
        row = {"profile": p.name, "kind": p.meta.get("kind", "file"), "beyond": p.meta.get("beyond"),
               "duration_s": dur, "j_min": j_lo, "j_max": j_hi,
               "emitter": bool("emitter_rate" in p.names and p.range("emitter_rate")[1] > 0), **m}
        rows.append(row)
        series.append({"profile": p.name, **s, "controls_t": p.t.tolist(),
                       "controls": {c: v.tolist() for c, v in p.values.items()}, "interp": p.interp})
        if progress:
            fl = row.get("floor")
            print(f"  {p.name}: E_h {row['E_h_mean']}, exit MAD/mean {row['exit_mad_over_mean_exit']}, "
                  f"speed-up {row['speedup']:.3g}"
                  + (f"; resolved twin: E_h {fl['E_h_mean']}, exit MAD/mean {fl['exit_mad_over_mean_exit']}"
                     if fl else ""), flush=True)
    eh = _median(r["E_h_mean"] for r in rows)
    ex = _extrap_total(rows)
    summary = {"speedup": _median(r["speedup"] for r in rows),
               "speedup_cpu": _median(r["speedup_cpu"] for r in rows),
               "exit_mad_over_mean_exit": _median(r["exit_mad_over_mean_exit"] for r in rows),
               "exit_mad_over_discharge_duration": _median(r["exit_mad_over_discharge_duration"] for r in rows),
               "E_v": _median(r["E_v"] for r in rows), "E_v_weighted": _median(r["E_v_weighted"] for r in rows),
               "E_h_median": eh, "extrapolated_fraction": ex["fraction"]}
    if noise_floor is not None:
        fe = _median(r["floor"]["E_h_mean"] for r in rows)
        summary.update({"noise_floor_perturbation_m": float(noise_floor), "E_h_floor_median": fe,
                        "accuracy_floor": None if fe is None else 1.0 - fe,
                        "exit_mad_over_mean_exit_floor": _median(r["floor"]["exit_mad_over_mean_exit"] for r in rows),
                        "exit_mad_over_discharge_duration_floor": _median(
                            r["floor"]["exit_mad_over_discharge_duration"] for r in rows)})
    t_real = float(sum(r["duration_s"] for r in rows))
    return ProfilesResult(
        name=name, mode="reduced", t_real=t_real, t_res=float(sum(r["t_res"] for r in rows)),
        t_red=float(sum(r["t_red"] for r in rows)), reduction=0.0, error=float(eh if eh is not None else 1.0),
        error_measure=f"median over profiles of the time-mean relative E_h (eq. 13) while >= "
                      f"{100 * REMAINING_FRACTION:.0f}% of the initial volume remains",
        n_particles=int(rows[0]["n_particles"]) if rows else 0,
        settings={"field_correction": used_correction, "packing": packing, "outlet_boundary": used_boundary,
                  "scale": scale, "dt_red": dt_red, "cfl": cfl, "sample_dt": sample_dt, "seed": seed,
                  "state": str(state), "model": str(model_path), "profile_seed": profile_seed if generated else None,
                  "duration": duration, "beyond": beyond, "j_range": j_range, "generated": generated},
        extrapolation=ex, summary=summary, per_profile=rows, series={"profiles": series})


# -- blade -----------------------------------------------------------------------------------
def heldout_blade(model_path: str | Path, profiles=None, k: int = 5, profile_seed: int = 0, scale: float = 0.25,
                  dt_red: float = 1 / 60, cfl: float = 0.3, sample_dt: float = 1 / 6, seed: int = 0,
                  beyond: float = 0.2, name: str = "heldout-blade", progress: bool = False,
                  noise_floor: float | None = None, packing: str | None = None,
                  exits: str = "freeze", reuse_resolved: bool = False) -> ProfilesResult:
    """``heldout-blade`` (see module doc): ``profiles`` (blade trajectory profiles; default ``k``
    held-out ones of generator seed ``profile_seed``) on the settled bed of ``seed``.
    ``packing``, ``exits``, ``reuse_resolved``: the reduced runs' packing correction and grid
    exits, and the reuse of resolved runs within the process
    (:func:`~granrom.core.experiments.blade.blade`).
    ``noise_floor`` (m): a resolved twin per profile from the bed with the particles moved by
    about this much; the final-surface E_h and the push fx error between the two resolved runs
    per profile (``floor``) and their medians (``summary["accuracy_floor"]``,
    ``summary["force_rel_error_floor"]``)."""
    from granrom.core.experiments.blade import blade
    from granrom.core.profiles import check_scene_controls

    if noise_floor is not None:
        check_twin_amplitude(noise_floor)
    from granrom.core.profiles.heldout import heldout_profiles
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("blade", scale=scale)
    generated = profiles is None
    if generated:
        profiles = heldout_profiles("blade", k, seed=profile_seed, scale=scale, beyond=beyond)
    for p in profiles:
        check_scene_controls(p, spec)
    pred = load_predictor(model_path)
    rows, series = [], []
    for p in profiles:
        r = blade(model_path, scale=scale, dt_red=dt_red, cfl=cfl, sample_dt=sample_dt, seed=seed, trajectory=p,
                  pred=pred, name=name, twin=noise_floor, packing=packing, exits=exits,
                  reuse_resolved=reuse_resolved)
        fm = (r.extra.get("force") or {}).get("model_on_resolved") or {}
        fr = (r.extra.get("force") or {}).get("reduced") or {}
        vx_lo, vx_hi = p.range("blade_velocity") if "blade_velocity" in p.names else (0.0, 0.0)
        row = {"profile": p.name, "kind": p.meta.get("kind", "file"), "beyond": p.meta.get("beyond"),
               "duration_s": r.t_real, "push_speed": p.meta.get("push_speed"), "push_depth": p.meta.get("push_depth"),
               "vx_min": vx_lo, "vx_max": vx_hi, "t_res": r.t_res, "t_red": r.t_red, "speedup": r.speedup,
               "cpu_res": r.extra.get("cpu_res_s"), "cpu_red": r.extra.get("cpu_red_s"),
               "speedup_cpu": (r.extra["cpu_res_s"] / r.extra["cpu_red_s"]) if r.extra.get("cpu_red_s") else None,
               "E_h_final": r.error, "accuracy": r.accuracy, "E_v": r.extra.get("E_v_mean"),
               "t_push": r.settings.get("t_push"), "push_samples": fm.get("push_samples"),
               "fx_mean_resolved": fm.get("fx_mean_resolved"), "fx_mean_model": fm.get("fx_mean_model"),
               "force_rel_error": _num(fm.get("fx_mean_relative_error")),
               "force_rms_rel_error": _num(fm.get("fx_rms_relative_error")),
               "force_rel_error_reduced": _num(fr.get("fx_mean_relative_error")),
               "n_particles": r.n_particles, "reduction": r.reduction,
               "extrapolated_fraction": r.extrapolated_fraction, "extrapolation": r.extrapolation,
               **({"floor": r.extra["floor"]} if "floor" in r.extra else {})}
        rows.append(row)
        series.append({"profile": p.name, **r.series, "controls_t": p.t.tolist(),
                       "controls": {c: v.tolist() for c, v in p.values.items()}})
        if progress:
            fl = row.get("floor")
            print(f"  {p.name}: final E_h {row['E_h_final']:.3f}, fx error {row['force_rel_error']}, "
                  f"speed-up {row['speedup']:.3g}"
                  + (f"; resolved twin: final E_h {fl['E_h_final']}, fx error {fl.get('force_rel_error')}"
                     if fl else ""), flush=True)
    eh = _median(r["E_h_final"] for r in rows)
    ex = _extrap_total(rows)
    summary = {"speedup": _median(r["speedup"] for r in rows),
               "speedup_cpu": _median(r["speedup_cpu"] for r in rows),
               "force_rel_error": _median(r["force_rel_error"] for r in rows),
               "force_rel_error_abs_max": max((abs(r["force_rel_error"]) for r in rows
                                               if r["force_rel_error"] is not None), default=None),
               "force_rel_error_reduced": _median(r["force_rel_error_reduced"] for r in rows),
               "E_v": _median(r["E_v"] for r in rows), "E_h_median": eh, "extrapolated_fraction": ex["fraction"]}
    if noise_floor is not None:
        fe = _median(r["floor"]["E_h_final"] for r in rows)
        summary.update({"noise_floor_perturbation_m": float(noise_floor), "E_h_floor_median": fe,
                        "accuracy_floor": None if fe is None else 1.0 - fe,
                        "force_rel_error_floor": _median(r["floor"].get("force_rel_error") for r in rows),
                        "force_rel_error_floor_abs_max": max(
                            (abs(r["floor"]["force_rel_error"]) for r in rows
                             if r["floor"].get("force_rel_error") is not None), default=None)})
    return ProfilesResult(
        name=name, mode="reduced", t_real=float(sum(r["duration_s"] for r in rows)),
        t_res=float(sum(r["t_res"] for r in rows)), t_red=float(sum(r["t_red"] for r in rows)),
        reduction=float(np.mean([r["reduction"] for r in rows])) if rows else 0.0,
        error=float(eh if eh is not None else 1.0),
        error_measure="median over profiles of the final-surface relative E_h (eq. 13)",
        n_particles=int(rows[0]["n_particles"]) if rows else 0,
        settings={"scale": scale, "dt_red": dt_red, "cfl": cfl, "sample_dt": sample_dt, "seed": seed,
                  "model": str(model_path), "profile_seed": profile_seed if generated else None, "beyond": beyond,
                  "generated": generated, "packing": packing, "exits": exits,
                  "resolved_reused": bool(reuse_resolved)},
        extrapolation=ex, summary=summary, per_profile=rows, series={"profiles": series})


# -- plots -----------------------------------------------------------------------------------
def plot_profiles_result(r: ProfilesResult, out_dir: str | Path) -> list[Path]:
    """One PNG per experiment: pile: E_h(t) and the remaining volume per profile, and the outlet
    velocity; blade: per profile fx (and fz) resolved, model on the resolved occupancy, reduced,
    and E_v(t)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from granrom.core.plotting import save_figure

    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    prof = r.series.get("profiles", [])
    out = []
    if not prof:
        return out
    if "E_h" in prof[0]:
        fig, axes = plt.subplots(1, 3, figsize=(15, 4))
        for s in prof:
            t = s["t"][: len(s["E_h"])]
            ln = axes[0].plot(t, [np.nan if e is None else e for e in s["E_h"]], label=s["profile"])[0]
            if s.get("E_h_floor"):
                axes[0].plot(t[: len(s["E_h_floor"])], [np.nan if e is None else e for e in s["E_h_floor"]], ":",
                             color=ln.get_color())
            axes[1].plot(t, [np.nan if v is None else v for v in s["volume_resolved"]], "-", color=ln.get_color())
            axes[1].plot(t, [np.nan if v is None else v for v in s["volume_reduced"]], "--", color=ln.get_color())
            tc, j = s["controls_t"], s["controls"].get("outlet_velocity")
            if j is not None:
                axes[2].plot(tc, j, drawstyle="steps-post" if s.get("interp") == "previous" else "default",
                             color=ln.get_color())
        # E_h is relative to the remaining volume and diverges as the hopper empties: scale the
        # axis to the samples the accuracy uses (resolved volume >= REMAINING_FRACTION)
        used = [e for s in prof for key in ("E_h", "E_h_floor")
                for e, v in zip(s.get(key) or [], s["volume_resolved"])
                if e is not None and v is not None and v >= REMAINING_FRACTION and np.isfinite(e)]
        if used:
            axes[0].set_ylim(0, 1.25 * max(used))
        else:
            axes[0].set_ylim(bottom=0)
        axes[0].set_xlabel(f"t (s)  (axis: samples with >= {100 * REMAINING_FRACTION:.0f}% of the volume)")
        axes[0].set_ylabel("E_h (eq. 13, relative)" + ("; dotted: resolved twin"
                                                       if any(x.get("E_h_floor") for x in prof) else ""))
        axes[0].set_title(f"{r.name}: accuracy {100 * r.accuracy:.1f}%")
        axes[0].legend(fontsize=7)
        axes[1].axhline(REMAINING_FRACTION, color="grey", lw=0.8, ls=":")
        axes[1].set_xlabel("t (s)")
        axes[1].set_ylabel("volume / initial (solid resolved, dashed reduced)")
        axes[2].set_xlabel("t (s)")
        axes[2].set_ylabel("outlet velocity (m/s)")
        out.append(save_figure(fig, d / f"{r.name}.png", dpi=100))
        return out
    n = len(prof)
    fig, axes = plt.subplots(2, n, figsize=(4 * n, 6.5), squeeze=False)
    for i, (s, row) in enumerate(zip(prof, r.per_profile)):
        ax = axes[0, i]
        t = s["t"]
        fq = np.asarray(s.get("force_resolved_quasi_static") or [[np.nan] * 3] * len(t))
        ax.plot(t, fq[:, 0], "-", color="k", label="fx resolved")
        ax.plot(t, fq[:, 2], "-", color="grey", label="fz resolved")
        fp = [x for x in s.get("force_model_on_resolved", []) if x is not None]
        if fp:
            fp = np.asarray(fp)
            ax.plot(t[: len(fp)], fp[:, 0], "--", color="C0", label="fx model")
            ax.plot(t[: len(fp)], fp[:, -1], "--", color="C1", label="fz model")
        tp = row.get("t_push")
        if tp:
            ax.axvspan(tp[0], tp[1], color="C2", alpha=0.1, label="push")
        fe = row.get("force_rel_error")
        ax.set_title(f"{s['profile']}\nfx err {fe:+.2f}" if fe is not None else s["profile"], fontsize=8)
        ax.set_xlabel("t (s)")
        if i == 0:
            ax.set_ylabel("force (N)")
            ax.legend(fontsize=6)
        ax = axes[1, i]
        ax.plot(t[: len(s.get("E_v", []))], s.get("E_v", []), label="E_v")
        ax.set_xlabel("t (s)")
        ax.set_title(f"final E_h {row['E_h_final']:.3f}", fontsize=8)
        if i == 0:
            ax.set_ylabel("E_v (eq. 12)")
    out.append(save_figure(fig, d / f"{r.name}.png", dpi=90))
    return out
