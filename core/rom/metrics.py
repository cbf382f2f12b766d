"""Error and performance measures of the reduced-order DEM (paper section 3.3 and 5.3).

All functions take plain numpy arrays on the flat voxel order of :class:`granrom.core.grid.GridSpec`
(``nv`` voxels) and return floats or small dataclasses; nothing here depends on the engine.

Discretisation of the volume integrals (eqs. 11, 12): the integral over ``V_B`` becomes a sum
over the voxels in ``V_B`` (a boolean mask, by default the voxels that hold material in the
reference field), divided by their count, because all voxels have the same volume::

    E_v = sqrt( sum_{i in B} w_i |u_i - u'_i|^2 / (N_B v0^2) )
    E_T = sqrt( sum_{i in B} w_i T_i          / (N_B v0^2) )

with ``w_i = 1`` (unweighted) or ``w_i = rho_i / rho_0`` (mass-weighted). ``T_i`` is the
granular temperature as the mean squared velocity deviation ``<|v_a - u|^2>`` in m^2/s^2 (the
paper's definition, without a 1/3).

Surface height error (eq. 13): read literally, ``[1/V int (h - h')^2 dA]^(1/2)`` has units of
m^(1/2); the paper treats it as a relative error ("since it is a relative error..."). We use the
dimensionless form that matches that reading: the root-mean-square height difference divided
by the mean material height above the reference surface,

    E_h = sqrt( (1/A) int (h - h')^2 dA ) / (V / A),   V = int (h - h0) dA,

and return the literal value too (:func:`surface_height_error` with ``form="literal"``).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


def _weights(rho: np.ndarray | None, rho0: float | None, n: int) -> np.ndarray:
    if rho is None:
        return np.ones(n)
    if rho0 is None or not rho0 > 0:
        raise ValueError(f"mass-weighted errors need a positive nominal density rho0, got {rho0}")
    rho = np.asarray(rho, dtype=np.float64).reshape(-1)
    if rho.shape != (n,):
        raise ValueError(f"rho must have shape ({n},), got {rho.shape}")
    return rho / float(rho0)


def _mask(mask: np.ndarray | None, default: np.ndarray, n: int) -> np.ndarray:
    m = default if mask is None else np.asarray(mask, dtype=bool).reshape(-1)
    if m.shape != (n,):
        raise ValueError(f"mask must have shape ({n},), got {m.shape}")
    return m


def velocity_error(u_ref: np.ndarray, u_model: np.ndarray, v0: float, mask: np.ndarray | None = None,
                   rho: np.ndarray | None = None, rho0: float | None = None) -> float:
    """Model-reduction velocity error E_v (paper eq. 12), dimensionless.

    Args:
        u_ref: (nv, 3) reference (resolved, coarse-grained) velocity field u, m/s.
        u_model: (nv, 3) model (predicted or reduced) velocity field u', m/s.
        v0: characteristic speed, m/s (> 0).
        mask: (nv,) bool, the voxels of V_B; default: voxels with ``rho > 0`` if ``rho`` is
            given, else every voxel where either field is nonzero.
        rho: (nv,) reference mass density, kg/m^3, for the weight w = rho / rho0 (None: w = 1).
        rho0: nominal bulk density, kg/m^3 (needed with ``rho``).

    Returns 0.0 when V_B is empty.
    """
    u = np.asarray(u_ref, dtype=np.float64).reshape(-1, 3)
    up = np.asarray(u_model, dtype=np.float64).reshape(-1, 3)
    if u.shape != up.shape:
        raise ValueError(f"u_ref and u_model shapes differ: {u.shape} vs {up.shape}")
    if not v0 > 0:
        raise ValueError(f"v0 must be positive, got {v0}")
    n = len(u)
    w = _weights(rho, rho0, n)
    default = (np.asarray(rho).reshape(-1) > 0) if rho is not None else (
        np.any(u != 0, axis=1) | np.any(up != 0, axis=1))
    m = _mask(mask, default, n)
    nb = int(m.sum())
    if nb == 0:
        return 0.0
    d2 = np.sum((u[m] - up[m]) ** 2, axis=1)
    return float(np.sqrt(np.sum(w[m] * d2) / (nb * v0 * v0)))


def temperature_error(T: np.ndarray, v0: float, mask: np.ndarray | None = None,
                      rho: np.ndarray | None = None, rho0: float | None = None) -> float:
    """Granular temperature error E_T (paper eq. 11), dimensionless.

    Args:
        T: (nv,) granular temperature <|v_a - u|^2>, m^2/s^2.
        v0, mask, rho, rho0: as in :func:`velocity_error` (default mask: ``rho > 0`` if given,
            else ``T > 0``).
    """
    T = np.asarray(T, dtype=np.float64).reshape(-1)
    if not v0 > 0:
        raise ValueError(f"v0 must be positive, got {v0}")
    if np.any(T < 0):
        raise ValueError("granular temperature must be non-negative")
    n = len(T)
    w = _weights(rho, rho0, n)
    default = (np.asarray(rho).reshape(-1) > 0) if rho is not None else (T > 0)
    m = _mask(mask, default, n)
    nb = int(m.sum())
    if nb == 0:
        return 0.0
    return float(np.sqrt(np.sum(w[m] * T[m]) / (nb * v0 * v0)))


def surface_height_error(h_ref: np.ndarray, h_model: np.ndarray, cell_area: float,
                         h0: np.ndarray | float = 0.0, form: str = "relative") -> float:
    """Surface height error E_h (paper eq. 13).

    Args:
        h_ref: (nx, ny) or (nc,) reference surface height h(x, y), m.
        h_model: same shape, reduced-model surface height h'(x, y), m.
        cell_area: area of one height-map cell dA, m^2.
        h0: reference surface h0(x, y) (scalar or same shape), m; V = sum (h - h0) dA.
        form: ``"relative"`` (default, dimensionless: RMS(h - h') / mean(h - h0)) or
            ``"literal"`` (``sqrt(sum (h - h')^2 dA / V)``, units m^(1/2), as printed).

    Returns 0.0 when both surfaces coincide; ``inf`` when V <= 0 but they differ.
    """
    h = np.asarray(h_ref, dtype=np.float64).reshape(-1)
    hp = np.asarray(h_model, dtype=np.float64).reshape(-1)
    if h.shape != hp.shape:
        raise ValueError(f"h_ref and h_model shapes differ: {h.shape} vs {hp.shape}")
    if not cell_area > 0:
        raise ValueError(f"cell_area must be positive, got {cell_area}")
    base = np.broadcast_to(np.asarray(h0, dtype=np.float64).reshape(-1) if np.ndim(h0) else float(h0), h.shape)
    sq = float(np.sum((h - hp) ** 2) * cell_area)
    V = float(np.sum(h - base) * cell_area)
    if sq == 0.0:
        return 0.0
    if V <= 0.0:
        return float("inf")
    if form == "literal":
        return float(np.sqrt(sq / V))
    if form != "relative":
        raise ValueError(f"form must be 'relative' or 'literal', got {form!r}")
    A = cell_area * h.size
    return float(np.sqrt(sq / A) / (V / A))


@dataclass
class ExitTimeComparison:
    """Reduced vs resolved exit times per particle id.

    Attributes:
        n_common: particles that left in both runs.
        n_only_resolved / n_only_reduced: left in one run only (still inside in the other).
        bias: mean of (t_red - t_res), s.
        std: standard deviation of (t_red - t_res) about its mean, s.
        rms: root mean square of (t_red - t_res) (spread about the identity line), s.
        mad: mean absolute deviation mean |t_red - t_res| (about the identity line), s.
        mean_exit_time: mean resolved exit time of the common particles, s (relative scale).
        relative_mad: mad / mean_exit_time.
        discharge_duration: last minus first resolved exit time of the common particles, s.
        duration_relative_mad: mad / discharge_duration. This is the base of the paper's "relative
            error around 10%" (section 4.1): its MAD 2.1 s and std 3.4 s are 7-11% of its 30 s
            discharge, while against its mean exit time (about half of that) they would be 14-23%.
        bins: (nb + 1,) histogram bin edges, s.
        rate_resolved / rate_reduced: (nb,) outflow rate, particles per second per bin.
    """

    n_common: int
    n_only_resolved: int
    n_only_reduced: int
    bias: float
    std: float
    rms: float
    mad: float
    mean_exit_time: float
    relative_mad: float
    discharge_duration: float
    duration_relative_mad: float
    bins: np.ndarray
    rate_resolved: np.ndarray
    rate_reduced: np.ndarray

    def summary(self) -> dict:
        d = asdict(self)
        for k in ("bins", "rate_resolved", "rate_reduced"):
            d[k] = np.asarray(d[k]).tolist()
        return d


def compare_exit_times(resolved: dict[int, float], reduced: dict[int, float], bin_width: float = 1.0,
                       t_max: float | None = None) -> ExitTimeComparison:
    """Compare exit times (dict particle id -> exit time, s) of a resolved and a reduced run.

    The statistics use the particles that left in both runs; the outflow-rate histograms use
    every exit in each run, in bins of ``bin_width`` seconds from 0 to ``t_max`` (default: the
    latest exit).
    """
    if not bin_width > 0:
        raise ValueError(f"bin_width must be positive, got {bin_width}")
    common = sorted(set(resolved) & set(reduced))
    tr = np.array([resolved[i] for i in common], dtype=np.float64)
    tm = np.array([reduced[i] for i in common], dtype=np.float64)
    d = tm - tr
    if len(d):
        bias, std = float(d.mean()), float(d.std())
        rms, mad = float(np.sqrt(np.mean(d * d))), float(np.mean(np.abs(d)))
        mean_t = float(tr.mean())
        span = float(tr.max() - tr.min())
    else:
        bias = std = rms = mad = mean_t = span = float("nan")
    all_t = list(resolved.values()) + list(reduced.values())
    top = t_max if t_max is not None else (max(all_t) if all_t else bin_width)
    nb = max(1, int(np.ceil(top / bin_width)))
    bins = np.arange(nb + 1) * bin_width
    rres = np.histogram(np.fromiter(resolved.values(), float, len(resolved)), bins=bins)[0] / bin_width
    rred = np.histogram(np.fromiter(reduced.values(), float, len(reduced)), bins=bins)[0] / bin_width
    return ExitTimeComparison(
        n_common=len(common), n_only_resolved=len(set(resolved) - set(reduced)),
        n_only_reduced=len(set(reduced) - set(resolved)), bias=bias, std=std, rms=rms, mad=mad,
        mean_exit_time=mean_t, relative_mad=(mad / mean_t if mean_t and np.isfinite(mean_t) else float("nan")),
        discharge_duration=span, duration_relative_mad=(mad / span if span and np.isfinite(span) else float("nan")),
        bins=bins, rate_resolved=rres, rate_reduced=rred)


def reduction_factor(n_resolved: np.ndarray, n_total: np.ndarray | float) -> float:
    """R = mean N_A / N (paper section 3.2): the mean fraction of particles kept resolved.

    Args:
        n_resolved: (k,) number of resolved (dynamic) particles N_A at k sample times.
        n_total: (k,) or scalar number of particles N at those times (times with N = 0 skipped).
    """
    a = np.asarray(n_resolved, dtype=np.float64).reshape(-1)
    n = np.broadcast_to(np.asarray(n_total, dtype=np.float64), a.shape)
    if np.any(a < 0) or np.any(a > n):
        raise ValueError("need 0 <= n_resolved <= n_total")
    ok = n > 0
    if not ok.any():
        return 0.0
    return float(np.mean(a[ok] / n[ok]))


@dataclass
class SpeedReport:
    """Wall-clock cost of the same scenario resolved and reduced (paper Table 1).

    Attributes:
        t_real: simulated duration, s. t_res / t_red: wall time of the resolved / reduced run, s.
    """

    t_real: float
    t_res: float
    t_red: float

    @property
    def t_res_over_t_real(self) -> float:
        return self.t_res / self.t_real

    @property
    def t_red_over_t_real(self) -> float:
        return self.t_red / self.t_real

    @property
    def speedup(self) -> float:
        return self.t_res / self.t_red if self.t_red > 0 else float("inf")

    def summary(self) -> dict:
        return {"t_real": self.t_real, "t_res": self.t_res, "t_red": self.t_red,
                "t_res_over_t_real": self.t_res_over_t_real, "t_red_over_t_real": self.t_red_over_t_real,
                "speedup": self.speedup}


def speed_report(t_real: float, t_res: float, t_red: float) -> SpeedReport:
    """Build a :class:`SpeedReport`; all times in seconds, ``t_real > 0``."""
    if not t_real > 0:
        raise ValueError(f"t_real must be positive, got {t_real}")
    if t_res < 0 or t_red < 0:
        raise ValueError("wall times must be non-negative")
    return SpeedReport(float(t_real), float(t_res), float(t_red))
