"""Emitter: inserts particles without overlap at a controlled mass rate in a movable box.

An operation in the engine's sense (``trigger(sim) -> bool``, ``act(sim)``). Each time it acts
it adds ``rate * (t - t_last)`` kg to a mass budget and places particles while the budget
covers the next particle's mass. Diameters are drawn ahead into a queue (by mass fraction,
:class:`SizeDistribution`) and placed in that order, so a placement that fails (box crowded)
does not bias the size distribution: the particle is retried the next time. A candidate
position is accepted only if it overlaps neither an existing particle nor one placed in the
same call. The budget is capped at ``rate * max_backlog`` kg so a blocked box does not cause
a burst later.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from granrom.core.dem.operations import EveryTime
from granrom.core.scene.sizes import SizeDistribution


class Emitter:
    """Mass-rate controlled particle source.

    Args:
        sizes: diameter classes and mass fractions.
        density: particle density, kg/m^3.
        box_size: (3,) box side lengths (x, y, z), m.
        centre: (3,) box centre, m (move it with :attr:`centre` or :meth:`set_x`).
        rate: mass rate, kg/s (0 = off).
        every: seconds between insertions.
        speed: initial downward speed of inserted particles, m/s.
        seed: random seed for sizes and positions.
    """

    def __init__(self, sizes: SizeDistribution, density: float, box_size, centre, rate: float = 0.0,
                 every: float = 0.02, speed: float = 0.0, seed: int = 0, attempts: int = 40,
                 max_backlog: float = 1.0) -> None:
        self.sizes = sizes
        self.density = float(density)
        self.box_size = np.asarray(box_size, dtype=np.float64)
        if self.box_size.shape != (3,) or np.any(self.box_size < sizes.d_max):
            raise ValueError(f"emitter box_size must be 3 lengths >= the largest diameter {sizes.d_max} m, got {box_size}")
        self.centre = np.asarray(centre, dtype=np.float64).copy()
        self.rate = 0.0
        self.set_rate(rate)
        self.speed = float(speed)
        self.trigger = EveryTime(every)
        self.rng = np.random.default_rng(seed)
        self.attempts = int(attempts)
        self.max_backlog = float(max_backlog)
        self.budget = 0.0
        self.mass_inserted = 0.0
        self.count_inserted = 0
        self.entry_times: dict[int, float] = {}
        self._queue: deque[float] = deque()
        self._t_last: float | None = None

    def set_rate(self, rate: float) -> None:
        if not (rate >= 0 and np.isfinite(rate)):
            raise ValueError(f"emitter rate must be >= 0 kg/s, got {rate}")
        self.rate = float(rate)

    def set_x(self, x: float) -> None:
        self.centre[0] = float(x)

    def _next_diameter(self) -> float:
        if not self._queue:
            self._queue.extend(self.sizes.sample(64, self.rng).tolist())
        return self._queue[0]

    def act(self, sim) -> None:
        t = float(sim.t)
        if self._t_last is None:
            self._t_last = t
        self.budget = min(self.budget + self.rate * (t - self._t_last), self.rate * self.max_backlog + 1e-300)
        self._t_last = t
        if self.rate <= 0:
            self.budget = 0.0
            return
        p = sim.particles
        lo = self.centre - 0.5 * self.box_size
        hi = self.centre + 0.5 * self.box_size
        x = p.x[: p.n]
        r = p.radius[: p.n]
        pad = self.sizes.d_max
        near = np.all((x >= lo - pad - r[:, None]) & (x <= hi + pad + r[:, None]), axis=1)
        ox = x[near].copy()
        orad = r[near].copy()
        new_x: list[np.ndarray] = []
        new_r: list[float] = []
        while True:
            d = self._next_diameter()
            rad = 0.5 * d
            m = self.density * np.pi / 6.0 * d**3
            if self.budget < m:
                break
            pos = self._place(rad, lo, hi, ox, orad)
            if pos is None:
                break
            self._queue.popleft()
            self.budget -= m
            new_x.append(pos)
            new_r.append(rad)
            ox = np.vstack([ox, pos[None, :]])
            orad = np.append(orad, rad)
        if new_x:
            xs = np.asarray(new_x)
            rs = np.asarray(new_r)
            v = np.zeros_like(xs)
            v[:, 2] = -self.speed
            ids = p.add(xs, rs, self.density, v=v)
            self.mass_inserted += float(np.sum(self.density * 4.0 / 3.0 * np.pi * rs**3))
            self.count_inserted += len(rs)
            for i in ids.tolist():
                self.entry_times[int(i)] = t

    def _place(self, rad: float, lo: np.ndarray, hi: np.ndarray, ox: np.ndarray, orad: np.ndarray) -> np.ndarray | None:
        a = lo + rad
        b = hi - rad
        # small clearance so an inserted particle is never in contact
        gap = 1e-6 + 1e-3 * rad
        for _ in range(self.attempts):
            c = a + (b - a) * self.rng.random(3)
            if len(ox) == 0:
                return c
            dist = np.sqrt(np.sum((ox - c) ** 2, axis=1))
            if np.all(dist >= orad + rad + gap):
                return c
        return None
