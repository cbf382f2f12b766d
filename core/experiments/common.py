"""What every experiment shares: the result row, timing, the model and the grid check."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

EXPERIMENTS = ("pile-discharge", "pile-fill", "blade", "pile-fill-paper", "blade-paper")


@dataclass
class ExperimentResult:
    """One row of the Table-1-style output (see module doc); ``series`` holds time series.

    ``n_particles`` is the resolved run's size (the discharge's initial pile, the fill's final
    pile, the blade's bed); ``mean_particles`` and ``peak_particles`` the resolved particle count
    averaged over the run's samples and its largest (default: ``n_particles``, for runs whose
    count does not change)."""

    name: str
    mode: str
    t_real: float
    t_res: float
    t_red: float
    reduction: float
    error: float
    error_measure: str
    n_particles: int = 0
    mean_particles: float | None = None
    peak_particles: int | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    series: dict[str, list] = field(default_factory=dict)
    extrapolation: dict[str, Any] = field(default_factory=dict)
    """The reduced run's predictions: counts (:func:`extrapolation_since`) and ``fraction``."""

    @property
    def extrapolated_fraction(self) -> float | None:
        """Fraction of the reduced run's predictions that extrapolated (Prediction.extrapolating)."""
        return self.extrapolation.get("fraction")

    @property
    def speedup(self) -> float:
        return self.t_res / self.t_red if self.t_red > 0 else float("inf")

    @property
    def speedup_cpu(self) -> float | None:
        """t_res / t_red in process CPU time (``extra["speedup_cpu"]``, else from
        ``extra["cpu_res_s"]`` / ``extra["cpu_red_s"]``); None when the run did not record it. It
        is the fairer figure on a shared machine, and the one to read when the resolved run was a
        saved reference timed under another load."""
        if self.extra.get("speedup_cpu") is not None:
            return float(self.extra["speedup_cpu"])
        cr, cd = self.extra.get("cpu_res_s"), self.extra.get("cpu_red_s")
        return float(cr) / float(cd) if cr is not None and cd else None

    @property
    def accuracy(self) -> float:
        return 1.0 - self.error

    def row(self) -> dict[str, Any]:
        """The JSON entry of ``granrom bench rom``."""
        return {"name": self.name, "mode": self.mode, "t_res_over_t_real": self.t_res / self.t_real,
                "t_red_over_t_real": self.t_red / self.t_real, "speedup": self.speedup,
                "speedup_cpu": self.speedup_cpu,
                "reduction": self.reduction, "accuracy": self.accuracy, "error_measure": self.error_measure,
                "error": self.error, "t_real": self.t_real, "t_res": self.t_res, "t_red": self.t_red,
                "n_particles": self.n_particles,
                "mean_particles": float(self.n_particles if self.mean_particles is None else self.mean_particles),
                "peak_particles": int(self.n_particles if self.peak_particles is None else self.peak_particles),
                "extrapolated_fraction": self.extrapolated_fraction, "extrapolation": self.extrapolation,
                "settings": self.settings, "extra": self.extra}


def sim_progress(desc: str, total: float, enabled: bool = True):
    """A tqdm bar over simulated time (``total`` s; advance it with ``bar.update(dt)``), on
    stderr; a disabled one when ``enabled`` is false. For the long runs of ``bench rom`` (a
    resolved pile-fill-paper run takes about an hour)."""
    from tqdm.auto import tqdm

    return tqdm(total=float(total), desc=desc, unit="s", unit_scale=False, disable=not enabled,
                bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} s simulated [{elapsed}<{remaining}]",
                mininterval=2.0, leave=False)


class Timer:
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


def coarse_grain_particles(particles, grid, origin=None):
    from granrom.core.cg.fields import coarse_grain

    p = particles
    n = p.n
    return coarse_grain(p.x[:n], p.v[:n], p.mass[:n], p.radius[:n], grid, origin=origin, temperature=True)


def load_predictor(model_path: str | Path):
    from granrom.core.rom.modelfile import load_model
    from granrom.core.rom.predictor import Predictor

    pred = Predictor(load_model(model_path))
    pred.warmup()
    return pred


def check_grid(pred, grid) -> None:
    g = pred.grid
    if tuple(g.shape) != tuple(grid.shape) or not np.allclose(g.extent, grid.extent) \
            or not np.allclose(g.origin, grid.origin):
        raise ValueError(f"the model's grid {g} does not match the scene's grid {grid}; train a model for "
                         "this scene and scale (or pass --synthetic for a machinery check)")


def synthetic_model_for(scene: str, grid, path: str | Path, seed: int = 0) -> Path:
    """A synthetic model on the scene's grid (machinery checks only: its fields are random)."""
    from granrom.core.rom.train import train_synthetic_model

    return train_synthetic_model(path, scene=scene, grid=grid, seed=seed)


def extrapolation_since(pred, start: dict[str, int] | None = None) -> dict[str, Any]:
    """The predictor's extrapolation counts (:attr:`Predictor.extrapolation`) since ``start``
    (a copy taken earlier; None: since the warm-up), with ``fraction`` = extrapolating /
    predictions (None without predictions)."""
    now = dict(getattr(pred, "extrapolation", {}) or {})
    d = {k: int(v - (start or {}).get(k, 0)) for k, v in now.items()}
    n = d.get("predictions", 0)
    d["fraction"] = (d.get("extrapolating", 0) / n) if n else None
    return d


_WARMED: set = set()
"""Keys of the reduced pile scenes already run once in this process (:func:`warm_once`)."""


def warm_once(pred, make_scene, controls: dict[str, float], dt_red: float, key: tuple) -> None:
    """Run a throwaway reduced or adaptive scene (``make_scene()``) for two steps of ``dt_red`` s,
    once per ``key`` and process, so the timed run does not include numba compiling its kernels
    on a cold cache (13 s of a 12 s held-out profile at scale 0.5, 18 s of pile-fill-paper's
    adaptive run, in session 9). Afterwards the predictor forgets its cached occupancy (its next
    prediction rebuilds the sums, as after :meth:`~granrom.core.rom.predictor.Predictor.warmup`)
    and its extrapolation counters are put back as they were."""
    if key in _WARMED:
        return
    counts = dict(getattr(pred, "extrapolation", {}) or {})
    red = make_scene()
    for _ in range(2):
        red.step(dt_red, controls)
    pred.reset()
    for k, v in counts.items():
        pred.extrapolation[k] = v
    _WARMED.add(key)


def check_twin_amplitude(amplitude: float) -> None:
    """A resolved twin's perturbation must be a positive, finite length (m)."""
    if not (np.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"the twin's perturbation must be a positive length in m, got {amplitude}")


def perturb_positions(p, amplitude: float, seed: int = 0) -> None:
    """Move every live row of ``p`` (:class:`~granrom.core.dem.state.Particles`) by a normal
    deviate of standard deviation ``amplitude`` (m) per axis, in place: the resolved twin's
    microscopic change (see ``--noise-floor`` in docs/profiles.md)."""
    p.x[: p.n] += np.random.default_rng(seed).normal(0.0, float(amplitude), (p.n, 3))
