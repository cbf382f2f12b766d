"""Stable time step of the explicit DEM integrator.

Two limits, for the smallest particle (radius ``r_min``, mass ``m_min``):

- Rayleigh time ``T_R = pi r sqrt(rho / G) / (0.1631 nu + 0.8766)`` (surface-wave transit).
- Hertz contact oscillation at a characteristic impact velocity ``v``: the maximum overlap
  ``delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)`` gives the stiffest normal stiffness
  ``k = 2 E* sqrt(R* delta_max)``; with the tangential mode (effective mass 2/7 m, stiffness
  ``8 G* a``) the highest frequency is ``omega = sqrt(k / m*) * max(1, sqrt(3.5 k_t / k))``;
  the velocity-Verlet limit ``2 / omega`` is reduced by damping to
  ``2 / omega * (sqrt(1 + zeta^2) - zeta)``. The pair of two smallest spheres and the smallest
  sphere on a wall are both checked.

``stable_dt`` is the smaller of the two (the hard limit); ``auto_dt = safety * stable_dt``.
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


def stable_dt(r_min: float, material: Material, params: ContactParameters, impact_velocity: float = 1.0) -> float:
    """The hard stability limit, s, for spheres no smaller than ``r_min`` (m)."""
    if r_min <= 0:
        raise ValueError(f"r_min must be > 0, got {r_min}")
    if impact_velocity <= 0:
        raise ValueError(f"impact_velocity must be > 0, got {impact_velocity}")
    m = material.density * 4.0 / 3.0 * np.pi * r_min**3
    t_pp = _contact_limit(0.5 * m, 0.5 * r_min, params, impact_velocity)
    t_pw = _contact_limit(m, r_min, params, impact_velocity)
    return float(min(rayleigh_time(r_min, material), t_pp, t_pw))
