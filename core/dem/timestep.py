"""Stable time step of the explicit DEM integrator.

The integrator is velocity Verlet with every dashpot evaluated at the half-step velocity (as in
LAMMPS ``fix nve/sphere``). For one linear mode of frequency omega and damping rate c (the
eigenvalues of ``M^-1 K`` and ``M^-1 C``) the one-step map is stable when

    omega^2 h^2 + 2 c h <= 4,   i.e.   h <= 4 / (c + sqrt(c^2 + 4 omega^2))

(= ``2/omega (sqrt(1 + zeta^2) - zeta)`` with ``zeta = c / (2 omega)``; for a heavily damped
mode ``h <= 2 / c``: the explicit dashpot overshoots and flips sign every step). Three limits,
all for the smallest sphere (radius ``r``, mass ``m``, ``I = 2/5 m r^2``) at the overlap of an
impact at ``impact_velocity`` on a wall-like partner (``R* = r``, ``m* = m``, the heavier of
any partner), ``a = sqrt(r delta)``:

- Rayleigh time ``T_R = pi r sqrt(rho / G) / (0.1631 nu + 0.8766)`` (surface-wave transit).
- The elastic impact limit of earlier versions (:func:`impact_limit`): one contact, normal
  stiffness ``2 E* a``, the tangential mode as ``sqrt(3.5 k_t / k_n)`` times faster and the
  normal damping ratio. ``auto_dt = dt_safety * min(T_R, impact limit)``, as before.
- **The damped rotational modes** (:func:`rotational_limit`), new in 2026-12 (issue 19). A small
  sphere's rotation is the stiffest and most damped mode of a bed: the contact point moves by
  ``r theta`` at an inertia ``I = 2/5 m r^2``, so a tangential spring acts on the rotation as
  ``k_t r^2 / I = 2.5 k_t / m`` (and its dashpot as ``2.5 gamma_t / m``), the rolling spring
  adds ``2.5 k_r (R*/r)^2 / m``, and the ``Z`` contacts of a resting sphere add up. The
  dashpots do not weaken with the overlap as the springs do (``gamma ~ delta^(1/4)``,
  ``k ~ delta^(1/2)``), and at a low restitution they are strong (granrom's calibrated
  ``c(0.1) = 2.78``: normal damping ratio 1.13), so the damping term binds: ``h <= 2 / c``.
  Two configurations are checked, and ``stable_dt`` is the smallest of all limits:
  (1) one contact with translation and rotation coupled (the exact largest eigenvalues of the
  6 x 6 system with normal, tangential and rolling springs and dashpots); (2) a cage of
  ``coordination`` contacts spread isotropically, each at the impact overlap but at most
  ``REST_OVERLAP = 5 %`` of the radius (a resting sphere is not caged by impact-deep contacts;
  the deepest resting contacts of small spheres in the settled bench bed reach 5 %), where
  translation and rotation decouple (
  ``c_rot = Z 2/3 (gamma_t + gamma_r) r^2 / I``, ``omega_rot^2 = Z 2/3 (k_t + k_r) r^2 / I``,
  ``c_tr = Z (gamma_n + 2 gamma_t) / (3 m)``, ``omega_tr^2 = Z (k_n + 2 k_t) / (3 m)``).
  ``coordination = 4`` covers the measured contact spectrum of settled polydisperse beds
  (:mod:`granrom.core.dem.stability`; small spheres of the bench bed have 2.7 contacts on
  average and 5 at most, partners lighter and smaller than the wall-like worst case).
  These limits enter ``auto_dt`` as they are (they are bounds of a multi-contact mode already,
  not a single-contact estimate that needs a safety factor).

Hertz contact duration (for reference and validation): ``t_c = 2.9432 delta_max / v``.
"""
from __future__ import annotations

import numpy as np

from granrom.core.dem.contact_law import ContactParameters
from granrom.core.dem.state import Material


class UnstableTimeStepError(ValueError):
    """The time step is above the stable limit, or a particle moved too far in one step."""


def rayleigh_time(radius: float, material: Material) -> float:
    """Rayleigh time, s, of a sphere of ``radius`` (m)."""
    nu = material.poisson_ratio
    return float(np.pi * radius * np.sqrt(material.density / material.G) / (0.1631 * nu + 0.8766))


def hertz_overlap(m_eff: float, r_eff: float, e_star: float, v: float) -> float:
    """Maximum elastic Hertz overlap, m, at impact speed v (m/s)."""
    return float((15.0 * m_eff * v * v / (16.0 * e_star * np.sqrt(r_eff))) ** 0.4)


def hertz_contact_time(m_eff: float, r_eff: float, e_star: float, v: float) -> float:
    """Elastic Hertz contact duration, s, at impact speed v (m/s)."""
    return 2.9432 * hertz_overlap(m_eff, r_eff, e_star, v) / v


def hertz_peak_force(m_eff: float, r_eff: float, e_star: float, v: float) -> float:
    """Peak elastic Hertz force, N, at impact speed v (m/s)."""
    d = hertz_overlap(m_eff, r_eff, e_star, v)
    return float(4.0 / 3.0 * e_star * np.sqrt(r_eff) * d**1.5)


def _contact_limit(m_eff: float, r_eff: float, p: ContactParameters, v: float) -> float:
    d = hertz_overlap(m_eff, r_eff, p.e_star, v)
    a = np.sqrt(r_eff * d)
    k = 2.0 * p.e_star * a
    kt = 8.0 * p.g_star * a
    omega = np.sqrt(k / m_eff) * max(1.0, np.sqrt(3.5 * kt / k))
    gamma = p.damp * np.sqrt(m_eff * a)
    zeta = gamma / (2.0 * np.sqrt(k * m_eff)) * max(1.0, p.tangential_damping)
    return float(2.0 / omega * (np.sqrt(1.0 + zeta * zeta) - zeta))


def mode_limit(omega2: float, c: float) -> float:
    """Largest stable step, s, for a mode of ``omega^2`` (1/s^2) and damping rate ``c`` (1/s):
    ``4 / (c + sqrt(c^2 + 4 omega^2))``."""
    if omega2 <= 0.0 and c <= 0.0:
        return float("inf")
    return float(4.0 / (c + np.sqrt(c * c + 4.0 * omega2)))


DEFAULT_COORDINATION = 4
"""Contacts of the caged smallest sphere in :func:`rotational_limit` (see the module docstring)."""


REST_OVERLAP = 0.05
"""Largest overlap / radius of the caged sphere's contacts in :func:`rotational_limit` (the
deepest resting contacts of small spheres in the settled benchmark bed reach 5 %)."""


def _contact_constants(r: float, material: Material, p: ContactParameters, v: float, cap: float = np.inf):
    """(m, I, k_n, k_t, k_r, gamma_n, gamma_t, gamma_r) of a sphere of radius r (m) on a wall-like
    partner at the overlap of an impact at v (m/s), at most ``cap * r``."""
    m = material.density * 4.0 / 3.0 * np.pi * r**3
    d = min(hertz_overlap(m, r, p.e_star, v), cap * r)
    a = np.sqrt(r * d)
    kn, kt = 2.0 * p.e_star * a, 8.0 * p.g_star * a
    gn = p.damp * np.sqrt(m * a)
    roll = p.rolling_friction > 0.0
    kr = float(p.rolling_k(kt)) if roll else 0.0
    gr = float(p.rolling_gamma(gn)) if roll else 0.0
    return m, 0.4 * m * r * r, kn, kt, kr, gn, p.tangential_damping * gn, gr


def single_contact_limit(r: float, material: Material, p: ContactParameters, v: float) -> float:
    """Stable step, s, of one sphere (radius r, m) on one wall-like contact at the overlap of an
    impact at v (m/s), translation and rotation coupled: the largest eigenvalues of the 6 x 6
    ``M^-1/2 K M^-1/2`` and ``M^-1/2 C M^-1/2`` (normal, tangential and rolling springs/dashpots)."""
    m, inertia, kn, kt, kr, gn, gt, gr = _contact_constants(r, material, p, v)
    n = np.array([0.0, 0.0, 1.0])
    P = np.eye(3) - np.outer(n, n)
    S = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # [n]x for n = z
    Jn = np.concatenate([n[None, :], np.zeros((1, 3))], 1)
    Jt = np.concatenate([P, r * S], 1)
    Jr = np.concatenate([np.zeros((3, 3)), r * S], 1)
    s = 1.0 / np.sqrt(np.array([m, m, m, inertia, inertia, inertia]))
    K = (kn * Jn.T @ Jn + kt * Jt.T @ Jt + kr * Jr.T @ Jr) * np.outer(s, s)
    C = (gn * Jn.T @ Jn + gt * Jt.T @ Jt + gr * Jr.T @ Jr) * np.outer(s, s)
    return mode_limit(float(np.linalg.eigvalsh(K).max()), float(np.linalg.eigvalsh(C).max()))


def rotational_limit(r: float, material: Material, p: ContactParameters, v: float,
                     coordination: float = DEFAULT_COORDINATION) -> float:
    """Stable step, s, of the damped modes of a sphere of radius r (m) caged by ``coordination``
    isotropic wall-like contacts at the overlap of an impact at v (m/s), and of the same sphere on
    one contact (:func:`single_contact_limit`); the smaller of the two (module docstring)."""
    if coordination < 1:
        raise ValueError(f"coordination must be >= 1, got {coordination}")
    m, inertia, kn, kt, kr, gn, gt, gr = _contact_constants(r, material, p, v, REST_OVERLAP)
    z = float(coordination)
    rot = mode_limit(z * 2.0 / 3.0 * (kt + kr) * r * r / inertia, z * 2.0 / 3.0 * (gt + gr) * r * r / inertia)
    tr = mode_limit(z * (kn + 2.0 * kt) / (3.0 * m), z * (gn + 2.0 * gt) / (3.0 * m))
    return float(min(rot, tr, single_contact_limit(r, material, p, v)))


def impact_limit(r_min: float, material: Material, params: ContactParameters, impact_velocity: float = 1.0) -> float:
    """The elastic limit of earlier versions, s: ``min(T_R, one-contact Hertz limit)`` for
    spheres no smaller than ``r_min`` (m) (pair of two smallest and smallest on a wall)."""
    if r_min <= 0:
        raise ValueError(f"r_min must be > 0, got {r_min}")
    if impact_velocity <= 0:
        raise ValueError(f"impact_velocity must be > 0, got {impact_velocity}")
    m = material.density * 4.0 / 3.0 * np.pi * r_min**3
    t_pp = _contact_limit(0.5 * m, 0.5 * r_min, params, impact_velocity)
    t_pw = _contact_limit(m, r_min, params, impact_velocity)
    return float(min(rayleigh_time(r_min, material), t_pp, t_pw))


def stable_dt(r_min: float, material: Material, params: ContactParameters, impact_velocity: float = 1.0,
              coordination: float = DEFAULT_COORDINATION) -> float:
    """The hard stability limit, s, for spheres no smaller than ``r_min`` (m): the smallest of
    :func:`impact_limit` and :func:`rotational_limit`."""
    return float(min(impact_limit(r_min, material, params, impact_velocity),
                     rotational_limit(r_min, material, params, impact_velocity, coordination)))


def auto_dt(r_min: float, material: Material, params: ContactParameters, impact_velocity: float = 1.0,
            safety: float = 0.2, coordination: float = DEFAULT_COORDINATION) -> float:
    """The automatic step, s: ``min(safety * impact_limit, rotational_limit)`` (module docstring)."""
    return float(min(safety * impact_limit(r_min, material, params, impact_velocity),
                     rotational_limit(r_min, material, params, impact_velocity, coordination)))
