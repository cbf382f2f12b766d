"""The paper's own sizes (issue 14): ``pile-fill-paper`` and ``blade-paper``.

``pile-fill-paper``: the fill-and-discharge schedule (:func:`fill_schedule`) over 120 s in the
scale-0.5 hopper (9.95 m plateau, 4.9 m deep), adaptive, inflow at 0.75 of the emitter's
largest rate (so the resolved pile averages more than 3,000 particles over the run; the paper's
averages 3,600), d_s = 0.15 m with the settle packing correction of the reduced rows (session 15:
the accuracy of d_s = 0.25 m without it at about 11 % more speed; docs/results/README.md, "The
settle correction").

``blade-paper``: the standard trajectory with the full-width blade (scale 1: 1.6 m blade, 3.0 m
wide bed, 2.5 m front margin so the 6 m push's heap stays clear of the end wall, about 12,500
spheres), reduced, on several settled beds (default seeds 0, 1, 2: no campaign uses them). Per
bed one :func:`granrom.core.experiments.blade.blade` run (resolved and reduced from the same bed
with the same trajectory); the result sums the wall times (speed-up = sum t_res / sum t_red),
averages the final-surface error, and reports ``force_rel_error``: the reduced run's push-phase
mean fx relative to the resolved one, averaged over the beds (the model's force on the resolved
occupancy beside it).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from granrom.core.experiments.common import ExperimentResult

#: scene overrides of the full-width blade runs (the paper-exact campaign uses the same)
BLADE_PAPER_OVERRIDES: dict[str, Any] = {"bed_front_margin": 2.5}
#: the pile-fill-paper settings
PILE_FILL_PAPER = {"scale": 0.5, "duration": 120.0, "rate_fraction": 0.75, "surface_depth": 0.15,
                   "packing": "settle"}


def pile_fill_paper(model_path: str | Path, duration: float | None = None, dt_red: float = 0.17,
                    eps: float = 0.01, seed: int = 0, reuse_resolved: bool = False,
                    field_correction: str | None = "auto", surface_depth: float | None = None,
                    twin_seed: int | None = None, progress: bool = False,
                    interleave: bool = True, outlet_boundary: bool | None = None,
                    packing: str | None = "auto") -> ExperimentResult:
    """``pile-fill-paper`` (module doc); ``duration`` default 120 s; ``surface_depth`` d_s, m
    (default 0.15 m); ``packing``: ``"auto"`` (default) the experiment's ``"settle"``, or None,
    ``"relax"``, ``"settle"``; ``eps``, ``reuse_resolved``, ``field_correction``, ``twin_seed``,
    ``progress``, ``interleave``, ``outlet_boundary``: see
    :func:`~granrom.core.experiments.pile_fill.pile_fill` (the saved resolved run does not depend
    on ``eps`` or ``surface_depth``, so points of either reuse it)."""
    from granrom.core.experiments.pile_fill import pile_fill

    cfg = dict(PILE_FILL_PAPER)
    if duration is not None:
        cfg["duration"] = float(duration)
    if surface_depth is not None:
        cfg["surface_depth"] = float(surface_depth)
    if packing != "auto":
        cfg["packing"] = packing
    return pile_fill(model_path, scale=cfg["scale"], duration=cfg["duration"], dt_red=dt_red, eps=eps,
                     surface_depth=cfg["surface_depth"], seed=seed, rate_fraction=cfg["rate_fraction"],
                     name="pile-fill-paper", reuse_resolved=reuse_resolved, field_correction=field_correction,
                     twin_seed=twin_seed, progress=progress, interleave=interleave,
                     outlet_boundary=outlet_boundary, packing=cfg["packing"])


def _sum(values: Sequence[float | None]) -> float | None:
    """The sum, or None when any value is missing."""
    return None if any(v is None for v in values) else float(sum(values))


def _mean(values: Sequence[float | None]) -> float | None:
    v = [float(x) for x in values if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def blade_paper(model_path: str | Path, beds: Sequence[int] = (0, 1, 2), duration: float | None = None,
                scale: float = 1.0, overrides: dict[str, Any] | None = None,
                progress: bool = False) -> ExperimentResult:
    """``blade-paper`` (module doc) over the bed seeds ``beds`` (at least one); ``progress``: a
    bar over simulated time for each run (stderr)."""
    from granrom.core.experiments.blade import blade

    if not beds:
        raise ValueError("blade-paper needs at least one bed seed")
    ov = dict(BLADE_PAPER_OVERRIDES if overrides is None else overrides)
    runs = [blade(model_path, scale=scale, duration=duration, seed=int(s), overrides=ov, name="blade-paper",
                  progress=progress) for s in beds]
    per_bed = []
    for s, r in zip(beds, runs):
        f = r.extra.get("force", {})
        red, mor = f.get("reduced", {}), f.get("model_on_resolved", {})
        per_bed.append({"seed": int(s), "n_particles": r.n_particles, "t_res": r.t_res, "t_red": r.t_red,
                        "speedup": r.speedup, "accuracy": r.accuracy, "E_v_mean": r.extra.get("E_v_mean"),
                        "fx_mean_resolved": red.get("fx_mean_resolved"), "fx_mean_reduced": red.get("fx_mean_model"),
                        "force_rel_error": red.get("fx_mean_relative_error"),
                        "force_rel_error_model_on_resolved": mor.get("fx_mean_relative_error"),
                        "extrapolated_fraction": r.extra.get("extrapolated_fraction")})
    t_real = float(sum(r.t_real for r in runs))
    t_res, t_red = float(sum(r.t_res for r in runs)), float(sum(r.t_red for r in runs))
    err = float(np.mean([r.error for r in runs]))
    n = [r.n_particles for r in runs]
    fre = _mean([b["force_rel_error"] for b in per_bed])
    return ExperimentResult(
        name="blade-paper", mode=runs[0].mode, t_real=t_real, t_res=t_res, t_red=t_red,
        reduction=float(np.mean([r.reduction for r in runs])), error=err,
        error_measure=f"final-surface relative E_h (eq. 13), mean over {len(runs)} beds",
        n_particles=int(round(np.mean(n))), mean_particles=float(np.mean(n)), peak_particles=int(max(n)),
        settings={"scale": scale, "beds": [int(s) for s in beds], "overrides": ov, "model": str(model_path),
                  "dt": runs[0].settings.get("dt"), "duration_per_bed": runs[0].t_real},
        extra={"force_rel_error": fre,
               "cpu_res_s": _sum([r.extra.get("cpu_res_s") for r in runs]),
               "cpu_red_s": _sum([r.extra.get("cpu_red_s") for r in runs]),
               "force_rel_error_abs_mean": _mean([abs(b["force_rel_error"]) for b in per_bed
                                                  if b["force_rel_error"] is not None]),
               "force_rel_error_model_on_resolved": _mean([b["force_rel_error_model_on_resolved"] for b in per_bed]),
               "E_v_mean": _mean([b["E_v_mean"] for b in per_bed]),
               "speedup_median_over_beds": float(np.median([b["speedup"] for b in per_bed])),
               "per_bed": per_bed},
        series={f"bed{int(s)}": r.series for s, r in zip(beds, runs)})


def plot_blade_paper(series: dict[str, dict], path: str | Path, dt_red: float = 1 / 60) -> Path:
    """One column per bed of a ``blade-paper`` result's ``series`` (``bed<seed>`` -> the blade
    experiment's series): E_v over time (top) and the horizontal blade force (bottom): resolved
    (weight - contact, 1/6 s averages), the model on the resolved occupancy, and the reduced run's
    own force (1/6 s averages of its ``dt_red`` steps). Writes a PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    beds = sorted(series, key=lambda k: int(k[3:]) if k[3:].isdigit() else 0)
    fig, axes = plt.subplots(2, max(1, len(beds)), figsize=(4.2 * max(1, len(beds)), 6.0), squeeze=False,
                             sharex=True)
    for j, key in enumerate(beds):
        s = series[key]
        t = np.asarray(s.get("t", []), float)
        ax = axes[0, j]
        if s.get("E_v"):
            ax.plot(t[: len(s["E_v"])], s["E_v"], color="C0")
        ax.set_title(f"{key}: E_v (eq. 12)")
        ax.set_ylim(bottom=0)
        ax = axes[1, j]
        fq = np.asarray(s.get("force_resolved_quasi_static") or np.zeros((0, 3)), float)
        if fq.size:
            ax.plot(t[: len(fq)], fq[:, 0] / 1e3, color="k", label="resolved")
        fp = [x for x in s.get("force_model_on_resolved", []) if x is not None]
        if fp:
            ax.plot(t[: len(fp)], np.asarray(fp, float)[:, 0] / 1e3, color="C1", label="model on resolved occupancy")
        fr = [x for x in s.get("force_reduced", []) if x is not None]
        if fr and t.size:
            fr = np.asarray(fr, float)[:, 0]
            tr = (np.arange(fr.size) + 1) * dt_red
            w = float(t[0]) if t.size else 1 / 6
            avg = [fr[(tr > te - w + 1e-9) & (tr <= te + 1e-9)].mean() if np.any((tr > te - w + 1e-9) & (tr <= te + 1e-9))
                   else np.nan for te in t]
            ax.plot(t, np.asarray(avg) / 1e3, color="C2", label="reduced run")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("fx (kN)")
        if j == 0:
            ax.legend(fontsize=8)
    fig.suptitle("blade-paper: full-width blade, standard trajectory")
    from granrom.core.plotting import save_figure

    return save_figure(fig, path)
