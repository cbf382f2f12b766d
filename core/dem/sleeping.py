"""Optional sleeping of particles at rest far from activity, so a scene computes only what it
needs: sleeping rows are not integrated and stay static contact partners (pairs of two sleeping
rows are skipped by the contact kernel).

Usage: ``Simulation(..., sleeping=SleepPolicy())``; the policy runs every ``every`` steps.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from granrom.core.dem.kernels.sleeping import update_sleep


@dataclass
class SleepPolicy:
    """Thresholds (SI units) for putting particles to sleep and waking them.

    Attributes:
        v_sleep: speed (and spin x radius) below which a particle is still, m/s.
        a_sleep: net acceleration |f/m + g| below which it is in equilibrium, m/s^2.
        t_sleep: time it must stay still (and away from fast neighbours) before sleeping, s.
        v_wake: a touching neighbour faster than this wakes a sleeper / keeps it awake, m/s.
        every: run the update every this many steps.
        n_sleeping: number of sleeping rows after the last update.
    """

    v_sleep: float = 1e-3
    a_sleep: float = 0.05
    t_sleep: float = 0.2
    v_wake: float = 0.01
    every: int = 10
    n_sleeping: int = 0
    _quiet: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    _version: int = -1
    _ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)

    def prepare(self, sim) -> np.ndarray:
        """The quiet timers (n,) s for the current rows: after rows were added, removed or
        reordered, those of the surviving particles are kept (matched by id), new rows start at 0."""
        p = sim.particles
        n = p.n
        if self._version != p.version or self._quiet.shape[0] != n:
            q = np.zeros(n)
            if self._quiet.shape[0]:
                common, a, c = np.intersect1d(p.ids[:n], self._ids, return_indices=True)
                q[a] = self._quiet[c]
            self._quiet, self._ids, self._version = q, p.ids[:n].copy(), p.version
        return self._quiet

    def update(self, sim, step: int) -> None:
        """Called by the simulation at the end of step number ``step``."""
        if step % self.every:
            return
        p, nl, b = sim.particles, sim.nlist, sim.bodies
        n = p.n
        self.prepare(sim)
        speed = np.linalg.norm(b.velocity, axis=1) if b.count else np.zeros(0)
        g = sim.gravity
        self.n_sleeping = int(update_sleep(n, p.x, p.v, p.w, p.f, p.mass, p.radius, p.flags, self._quiet,
                                           nl.start, nl.nbr, nl.wstart, nl.widx, sim.walls.body, speed,
                                           g[0], g[1], g[2], self.every * sim.dt, self.v_sleep, self.a_sleep,
                                           self.t_sleep, self.v_wake, sim.skin))
