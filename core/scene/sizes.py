"""Polydisperse particle sizes drawn by mass fraction.

The paper's pile uses diameters 0.1/0.16/0.22/0.3 m at mass fractions 0.3/0.5/0.15/0.05 of the
total mass. A mass fraction f_i of class i with particle volume V_i corresponds to a number
probability p_i proportional to f_i / V_i; drawing classes with p_i makes the generated mass
fractions converge to f_i (law of large numbers).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SizeDistribution:
    """Discrete size classes with target mass fractions.

    Attributes:
        diameters: (k,) class diameters, m.
        mass_fractions: (k,) target fraction of the total mass in each class (sums to 1).
    """

    diameters: tuple[float, ...]
    mass_fractions: tuple[float, ...]

    def __post_init__(self) -> None:
        d = tuple(float(x) for x in np.atleast_1d(self.diameters))
        f = tuple(float(x) for x in np.atleast_1d(self.mass_fractions))
        if len(d) == 0 or len(d) != len(f):
            raise ValueError(f"need as many mass fractions as diameters, got {len(d)} diameters and {len(f)} fractions")
        if min(d) <= 0 or not np.all(np.isfinite(d)):
            raise ValueError(f"diameters must be positive and finite, got {d}")
        if min(f) < 0 or not np.isclose(sum(f), 1.0, atol=1e-6):
            raise ValueError(f"mass fractions must be >= 0 and sum to 1, got {f} (sum {sum(f)})")
        object.__setattr__(self, "diameters", d)
        object.__setattr__(self, "mass_fractions", f)

    @property
    def d_max(self) -> float:
        """Largest diameter, m."""
        return max(self.diameters)

    @property
    def d_min(self) -> float:
        """Smallest diameter, m."""
        return min(self.diameters)

    @property
    def number_probabilities(self) -> np.ndarray:
        """(k,) probability of drawing each class so that mass fractions match the target."""
        d = np.asarray(self.diameters)
        w = np.asarray(self.mass_fractions) / d**3
        return w / w.sum()

    def mean_particle_mass(self, density: float) -> float:
        """Expected mass of one drawn particle, kg (density in kg/m^3)."""
        d = np.asarray(self.diameters)
        return float(self.number_probabilities @ (density * np.pi / 6.0 * d**3))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n,) diameters, m, drawn by number probability."""
        idx = rng.choice(len(self.diameters), size=int(n), p=self.number_probabilities)
        return np.asarray(self.diameters)[idx]

    def sample_mass(self, total_mass: float, density: float, rng: np.random.Generator) -> np.ndarray:
        """Diameters (k,), m, drawn until their total mass reaches ``total_mass`` (kg)."""
        if total_mass <= 0:
            return np.zeros(0)
        n_guess = int(np.ceil(total_mass / self.mean_particle_mass(density) * 1.2)) + 8
        d = self.sample(n_guess, rng)
        m = np.cumsum(density * np.pi / 6.0 * d**3)
        while m[-1] < total_mass:
            d = np.concatenate([d, self.sample(n_guess, rng)])
            m = np.cumsum(density * np.pi / 6.0 * d**3)
        k = int(np.searchsorted(m, total_mass)) + 1
        return d[:k]


def mass_fractions_of(diameters: np.ndarray, classes: tuple[float, ...]) -> np.ndarray:
    """(k,) measured mass fraction of each diameter class in ``diameters`` (n,), m."""
    d = np.asarray(diameters, dtype=np.float64)
    c = np.asarray(classes, dtype=np.float64)
    idx = np.argmin(np.abs(d[:, None] - c[None, :]), axis=1)
    m = np.bincount(idx, weights=d**3, minlength=len(c))
    return m / m.sum() if m.sum() > 0 else m
