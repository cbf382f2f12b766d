"""Contact-law parameters derived from a :class:`~granrom.core.dem.state.Material`.

Normal: Hertz, ``F_e = 4/3 E* sqrt(R*) delta^(3/2)`` with the effective modulus
``E* = E / (2 (1 - nu^2))`` (same material on both sides; walls count as the same material
with ``R* = r``, ``m* = m``). Damping: ``F_d = -gamma v_n`` with
``gamma = D sqrt(m* a)``, ``a = sqrt(R* delta)`` (the Tsuji / LAMMPS ``coeff_restitution`` form,
which makes the restitution independent of impact velocity). Instead of the usual closed-form
approximation ``D = 2 sqrt(5/6) beta sqrt(2 E*)`` with ``beta = -ln e / sqrt(ln^2 e + pi^2)`` (a few
per cent off the set ``e`` for Hertz), ``D = c(e) sqrt(4/3 E*)`` where ``c(e)`` is calibrated
once by integrating the dimensionless contact ``x'' = -max(0, x^1.5 + c x^0.25 x')`` so that the
measured restitution equals ``e`` (total normal force clipped at zero: no attraction).

e -> 0: ``c(e)`` grows without bound (an overdamped contact that never separates on its own, and
a stiff damping term that would need an ever smaller time step), so ``e`` is clamped to
``E_MIN = 0.01``; values below are raised to it (``ContactParameters.restitution`` tells).

Tangential (Mindlin, no-slip stiffness as LAMMPS ``tangential mindlin``): ``k_t = 8 G* a`` with
``G* = G / (2 (2 - nu))``, damping ``gamma_t = tangential_damping * gamma``, Coulomb limit
``|F_t| <= mu F_n``. Rolling (spring-dashpot-slider as LAMMPS ``rolling sds``): stiffness
``k_r = rolling_stiffness * k_t``, damping ``gamma_r = gamma_t``, limit ``mu_r F_n``.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from granrom.core.dem.state import Material

E_MIN = 0.01
"""Smallest supported coefficient of restitution (smaller values are clamped to it)."""


def _restitution_of(c: float) -> float:
    """Restitution of the dimensionless Hertz contact with damping constant ``c`` (>= 0)."""
    if c <= 0.0:
        return 1.0

    def rhs(_t, y):
        x, u = y
        xp = max(x, 0.0)
        f = xp**1.5 + c * xp**0.25 * u
        return [u, -max(f, 0.0)]

    def back(_t, y):
        return y[0]

    back.terminal = True
    back.direction = -1
    sol = solve_ivp(rhs, (0.0, 200.0), [1e-12, 1.0], events=back, rtol=1e-10, atol=1e-13, max_step=0.01)
    if sol.t_events[0].size == 0:
        return 0.0
    return float(-sol.y_events[0][0][1])


@lru_cache(maxsize=256)
def damping_constant(e: float) -> float:
    """Dimensionless damping constant c(e) with restitution exactly e (E_MIN <= e <= 1)."""
    if not (0.0 < e <= 1.0):
        raise ValueError(f"restitution must be in (0, 1], got {e}")
    e = max(float(e), E_MIN)
    if e >= 1.0:
        return 0.0
    hi = 1.0
    while _restitution_of(hi) > e:
        hi *= 2.0
        if hi > 1e4:  # pragma: no cover - E_MIN keeps us far from this
            raise ValueError(f"cannot calibrate damping for restitution {e}")
    return float(brentq(lambda c: _restitution_of(c) - e, 0.0, hi, xtol=1e-12, rtol=1e-10))


@dataclass(frozen=True)
class ContactParameters:
    """Scalars the contact kernels need (SI units).

    Attributes:
        e_star: effective Young's modulus E*, Pa.
        g_star: effective shear modulus G*, Pa.
        damp: D in gamma = D sqrt(m* a), sqrt(Pa).
        tangential_damping: gamma_t / gamma.
        rolling_stiffness: k_r / k_t.
        friction: particle-particle mu.
        rolling_friction: particle-particle mu_r.
        restitution: e actually used (after clamping to E_MIN).
    """

    e_star: float
    g_star: float
    damp: float
    tangential_damping: float
    rolling_stiffness: float
    friction: float
    rolling_friction: float
    restitution: float


def contact_parameters(material: Material, tangential_damping: float = 1.0,
                       rolling_stiffness: float = 1.0) -> ContactParameters:
    """Derive the kernel scalars from a material (see module docstring)."""
    E, nu = float(material.youngs_modulus), float(material.poisson_ratio)
    if E <= 0 or not (-1.0 < nu < 0.5):
        raise ValueError(f"need E > 0 and -1 < nu < 0.5, got E={E}, nu={nu}")
    if material.friction < 0 or material.rolling_friction < 0:
        raise ValueError("friction coefficients must be >= 0")
    e = float(material.restitution)
    if not (0.0 <= e <= 1.0):
        raise ValueError(f"restitution must be in [0, 1], got {e}")
    e = max(e, E_MIN)
    e_star = E / (2.0 * (1.0 - nu * nu))
    g_star = material.G / (2.0 * (2.0 - nu))
    damp = damping_constant(e) * np.sqrt(4.0 / 3.0 * e_star)
    return ContactParameters(e_star=e_star, g_star=g_star, damp=float(damp),
                             tangential_damping=float(tangential_damping),
                             rolling_stiffness=float(rolling_stiffness), friction=float(material.friction),
                             rolling_friction=float(material.rolling_friction), restitution=e)
