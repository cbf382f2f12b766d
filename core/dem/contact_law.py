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

With ``Material.restitution_model == "lammps"`` the constant is LAMMPS's closed form
``c = sqrt(5) (-ln e) / sqrt(pi^2 + ln^2 e)`` instead (``damping coeff_restitution`` with a Hertz
normal model; its measured restitution is higher than the set one: 0.25 for 0.1, 0.55 for 0.5).

Tangential (Mindlin, no-slip stiffness as LAMMPS ``tangential mindlin``): ``k_t = 8 G* a`` with
``G* = G / (2 (2 - nu))``, damping ``gamma_t = tangential_damping * gamma``, Coulomb limit
``|F_t| <= mu F_n``. Rolling (spring-dashpot-slider as LAMMPS ``rolling sds``), limit
``mu_r F_n``: ``rolling_model "relative"`` (default) ``k_r = rolling_stiffness * k_t``,
``gamma_r = rolling_damping * gamma_t`` (1 when None); ``"sds"``: absolute ``k_r`` (N/m) and
``gamma_r`` (N s/m) as LAMMPS. ``limit_damping`` (default True): total normal force clipped at
zero; False allows the dashpot to pull and the sliders use ``|F_n|`` (LAMMPS's default).

The kernels take all of it as one float64 array :attr:`ContactParameters.law` (fields
:data:`LAW_FIELDS`).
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


LAW_FIELDS = ("e_star", "g_star", "damp", "tdamp", "kr_rel", "ikr_rel", "kr_abs", "ikr_abs", "gr_rel", "gr_abs",
              "clip", "kin_cap")
"""Order of the scalars in :attr:`ContactParameters.law` (the kernels' ``law`` array): E* (Pa),
G* (Pa), D (sqrt(Pa)), gamma_t / gamma, k_r / k_t and its inverse (0 for "sds"), absolute k_r
(N/m) and its inverse (0 for "relative"), gamma_r / gamma and absolute gamma_r (N s/m), and
1.0 when the normal force is clipped at zero (``limit_damping``), else 0.0. The rolling
stiffness is ``kr_rel k_t + kr_abs`` and its inverse ``ikr_rel / k_t + ikr_abs`` (one of the two
parts is zero), the rolling damping ``gr_rel gamma + gr_abs``. ``kin_cap``: the largest overlap,
as a multiple of R*, that a pair with a kinematic row counts (``inf``: no cap; see
:meth:`granrom.core.dem.simulation.Simulation.set_kinematic_overlap_cap`)."""

RESTITUTION_MODELS = ("calibrated", "lammps")
ROLLING_MODELS = ("relative", "sds")


def lammps_damping_constant(e: float) -> float:
    """LAMMPS ``damping coeff_restitution`` (Hertz normal) constant: ``sqrt(5) (-ln e) /
    sqrt(pi^2 + ln^2 e)``, dimensionless, the same role as :func:`damping_constant`."""
    if not (0.0 < e <= 1.0):
        raise ValueError(f"restitution must be in (0, 1], got {e}")
    le = np.log(float(e))
    return float(-np.sqrt(5.0) * le / np.sqrt(np.pi**2 + le * le))


@dataclass(frozen=True)
class ContactParameters:
    """Scalars the contact kernels need (SI units).

    Attributes:
        e_star: effective Young's modulus E*, Pa.
        g_star: effective shear modulus G*, Pa.
        damp: D in gamma = D sqrt(m* a), sqrt(Pa).
        tangential_damping: gamma_t / gamma.
        rolling_stiffness: k_r / k_t ("relative"; 0 for "sds").
        friction: particle-particle mu.
        rolling_friction: particle-particle mu_r.
        restitution: e actually used (after clamping to E_MIN).
        rolling_stiffness_abs: absolute k_r, N/m ("sds"; 0 for "relative").
        rolling_damping: gamma_r / gamma ("relative"; 0 for "sds").
        rolling_damping_abs: absolute gamma_r, N s/m ("sds"; 0 for "relative").
        limit_damping: normal force clipped at zero.
        damping_constant: the dimensionless c of D = c sqrt(4/3 E*).
    """

    e_star: float
    g_star: float
    damp: float
    tangential_damping: float
    rolling_stiffness: float
    friction: float
    rolling_friction: float
    restitution: float
    rolling_stiffness_abs: float = 0.0
    rolling_damping: float = 1.0
    rolling_damping_abs: float = 0.0
    limit_damping: bool = True
    damping_constant: float = 0.0

    @property
    def law(self) -> np.ndarray:
        """The kernels' ``law`` array (float64, fields :data:`LAW_FIELDS`)."""
        kr, ka = self.rolling_stiffness, self.rolling_stiffness_abs
        return np.array([self.e_star, self.g_star, self.damp, self.tangential_damping, kr,
                         1.0 / kr if kr > 0 else 0.0, ka, 1.0 / ka if ka > 0 else 0.0, self.rolling_damping,
                         self.rolling_damping_abs, 1.0 if self.limit_damping else 0.0, np.inf], dtype=np.float64)

    def rolling_k(self, kt):
        """Rolling stiffness, N/m, at a contact of tangential stiffness ``kt`` (N/m; array ok)."""
        return self.rolling_stiffness * kt + self.rolling_stiffness_abs

    def rolling_gamma(self, gamma):
        """Rolling damping, N s/m, at a contact of normal damping ``gamma`` (N s/m; array ok)."""
        return self.rolling_damping * gamma + self.rolling_damping_abs


def contact_parameters(material: Material, tangential_damping: float | None = None,
                       rolling_stiffness: float | None = None) -> ContactParameters:
    """Derive the kernel scalars from a material (see module docstring). ``tangential_damping``
    and ``rolling_stiffness`` (relative rolling only) override the material's when given."""
    E, nu = float(material.youngs_modulus), float(material.poisson_ratio)
    if E <= 0 or not (-1.0 < nu < 0.5):
        raise ValueError(f"need E > 0 and -1 < nu < 0.5, got E={E}, nu={nu}")
    if material.friction < 0 or material.rolling_friction < 0:
        raise ValueError("friction coefficients must be >= 0")
    e = float(material.restitution)
    if not (0.0 <= e <= 1.0):
        raise ValueError(f"restitution must be in [0, 1], got {e}")
    if material.restitution_model not in RESTITUTION_MODELS:
        raise ValueError(f"restitution_model must be one of {RESTITUTION_MODELS}, got {material.restitution_model!r}")
    if material.rolling_model not in ROLLING_MODELS:
        raise ValueError(f"rolling_model must be one of {ROLLING_MODELS}, got {material.rolling_model!r}")
    e = max(e, E_MIN)
    e_star = E / (2.0 * (1.0 - nu * nu))
    g_star = material.G / (2.0 * (2.0 - nu))
    c = damping_constant(e) if material.restitution_model == "calibrated" else lammps_damping_constant(e)
    damp = c * np.sqrt(4.0 / 3.0 * e_star)
    td = float(material.tangential_damping if tangential_damping is None else tangential_damping)
    if td < 0:
        raise ValueError(f"tangential_damping must be >= 0, got {td}")
    ks = float(material.rolling_stiffness if rolling_stiffness is None else rolling_stiffness)
    if not ks > 0:
        raise ValueError(f"rolling_stiffness must be > 0, got {ks}")
    if material.rolling_model == "relative":
        rd = 1.0 if material.rolling_damping is None else float(material.rolling_damping)
        kr_rel, kr_abs, gr_rel, gr_abs = ks, 0.0, rd * td, 0.0
    else:
        rd = 0.0 if material.rolling_damping is None else float(material.rolling_damping)
        kr_rel, kr_abs, gr_rel, gr_abs = 0.0, ks, 0.0, rd
    if rd < 0:
        raise ValueError(f"rolling_damping must be >= 0, got {rd}")
    return ContactParameters(e_star=e_star, g_star=g_star, damp=float(damp), tangential_damping=td,
                             rolling_stiffness=kr_rel, friction=float(material.friction),
                             rolling_friction=float(material.rolling_friction), restitution=e,
                             rolling_stiffness_abs=kr_abs, rolling_damping=gr_rel, rolling_damping_abs=gr_abs,
                             limit_damping=bool(material.limit_damping), damping_constant=float(c))
