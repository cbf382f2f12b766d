"""Discharge-rate analysis of the pile (the Beverloo check).

From the outlet's log of cumulative removed mass (kg) against time (s): the rate per time bin,
a linear fit over a window, and a constancy measure (the coefficient of variation of the
binned rates about the fitted slope). Also two reference rates: the piston rate set by the
outlet velocity, rho_bulk * W * D * j, and the 2D (slot) Beverloo law for free gravity
discharge, W_b = C rho_bulk sqrt(g) (W - k d)^(3/2) D with C = 1.03 (slot) and k = 1.5.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DischargeReport:
    """Binned discharge rate.

    Attributes:
        t: (k,) bin centres, s. rate: (k,) mass rate per bin, kg/s.
        mean_rate: slope of cumulative mass over the analysed window, kg/s.
        cv: std of the binned rates / mean rate over the window (0 = perfectly constant).
        window: (t_start, t_end) analysed, s.
    """

    t: np.ndarray
    rate: np.ndarray
    mean_rate: float
    cv: float
    window: tuple[float, float]


def binned_rate(log_t, log_mass, t_start: float, t_end: float, bin_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Mass rate (kg/s) in bins of ``bin_s`` s between t_start and t_end from a cumulative log."""
    t = np.asarray(log_t, dtype=np.float64)
    m = np.asarray(log_mass, dtype=np.float64)
    if bin_s <= 0 or t_end <= t_start:
        raise ValueError(f"need bin_s > 0 and t_end > t_start, got {bin_s}, ({t_start}, {t_end})")
    edges = np.arange(t_start, t_end + 1e-9, bin_s)
    if len(edges) < 2:
        edges = np.array([t_start, t_end])
    # cumulative mass is a step function: the last logged value at or before each edge
    idx = np.searchsorted(t, edges, side="right") - 1
    cum = np.where(idx >= 0, m[np.clip(idx, 0, None)], 0.0) if len(t) else np.zeros(len(edges))
    return 0.5 * (edges[1:] + edges[:-1]), np.diff(cum) / np.diff(edges)


def analyse_discharge(log_t, log_mass, t_start: float, t_end: float, bin_s: float = 1.0) -> DischargeReport:
    """Binned rates and their constancy over [t_start, t_end]."""
    tc, rate = binned_rate(log_t, log_mass, t_start, t_end, bin_s)
    mean = float(np.mean(rate)) if len(rate) else 0.0
    cv = float(np.std(rate) / mean) if mean > 0 and len(rate) > 1 else float("nan")
    return DischargeReport(t=tc, rate=rate, mean_rate=mean, cv=cv, window=(float(t_start), float(t_end)))


def piston_rate(bulk_density: float, width: float, depth: float, velocity: float) -> float:
    """kg/s carried by the outlet moving at ``velocity`` (m/s) through width x depth (m)."""
    return float(bulk_density * width * depth * velocity)


def beverloo_slot_rate(bulk_density: float, width: float, depth: float, d_mean: float, g: float = 9.81,
                       C: float = 1.03, k: float = 1.5) -> float:
    """Free gravity discharge (kg/s) of a slot of ``width`` x ``depth`` (m), 2D Beverloo law."""
    w_eff = max(width - k * d_mean, 0.0)
    return float(C * bulk_density * np.sqrt(g) * w_eff**1.5 * depth)
