"""Outlet: particles entering the outlet region turn kinematic and leave below a sink plane.

An operation (``trigger(sim) -> bool``, ``act(sim)``). A particle whose centre is below the
outlet plane ``z < z_outlet`` (inside the opening |x - x_c| < width/2) is *captured*: flags
``OUTLET | KINEMATIC``, velocity (0, 0, -j(t)) and no spin, so it moves as a piston that
sets the discharge rate (j = 0 closes the outlet: the captured particles hold the pile).
Below ``z_sink`` it is removed, and its exit time (the removal time, s) is recorded by id.
"""
from __future__ import annotations

import numpy as np

from granrom.core.dem.state import KINEMATIC, OUTLET
from granrom.core.dem.operations import Periodic
from granrom.core.dem.simulation import Simulation
from granrom.core.scene.kernels import capture


class Outlet:
    """Controlled outlet of the pile.

    Args:
        z_outlet: outlet plane height, m. z_sink: removal plane, m (< z_outlet).
        x_centre, width: the opening in x, m.
        velocity: outlet velocity j >= 0, m/s (particles move at (0, 0, -j)).
        every_steps: act every this many DEM steps.
        keep_order: removal keeps the order of the remaining rows (default). ``False`` fills
            the holes with rows from the end instead, O(removed) rather than O(n): the fully
            reduced service loop at 1e5 particles uses it (no engine there relies on row
            order; an engine re-sorts by cell anyway).
    """

    def __init__(self, z_outlet: float, z_sink: float, x_centre: float, width: float, velocity: float = 0.0,
                 every_steps: int = 5, keep_order: bool = True) -> None:
        if not z_sink < z_outlet:
            raise ValueError(f"sink plane z_sink={z_sink} must be below the outlet plane z_outlet={z_outlet}")
        self.z_outlet, self.z_sink = float(z_outlet), float(z_sink)
        self.x_centre, self.width = float(x_centre), float(width)
        self.velocity = 0.0
        self.set_velocity(velocity)
        self.trigger = Periodic(every_steps)
        self.keep_order = bool(keep_order)
        self._captured = np.zeros(0, dtype=np.int64)
        self._gone = np.zeros(0, dtype=bool)
        self.exit_times: dict[int, float] = {}
        self.capture_times: dict[int, float] = {}
        self.mass_out = 0.0
        self.count_out = 0
        self.log_t: list[float] = []
        self.log_mass: list[float] = []

    def set_velocity(self, j: float) -> None:
        if not (j >= 0 and np.isfinite(j)):
            raise ValueError(f"outlet velocity must be >= 0 m/s, got {j}")
        self.velocity = float(j)

    def act(self, sim) -> None:
        p = sim.particles
        n = p.n
        t = float(sim.t)
        if self._gone.shape[0] < p.capacity:
            self._captured = np.zeros(p.capacity, dtype=np.int64)
            self._gone = np.zeros(p.capacity, dtype=bool)
        nc, ng, mg = capture(p.x, p.v, p.w, p.flags, p.mass, n, self.z_outlet, self.x_centre, 0.5 * self.width,
                             self.z_sink, self.velocity, int(OUTLET | KINEMATIC), int(OUTLET), self._captured,
                             self._gone)
        if nc:
            for i in p.ids[self._captured[:nc]].tolist():
                self.capture_times[int(i)] = t
        if ng:
            self.mass_out += float(mg)
            self.count_out += int(ng)
            if self.keep_order and isinstance(sim, Simulation):
                ids = sim.remove(self._gone[:n])  # the engine's lists follow (no rebuild)
            else:
                ids = p.remove(self._gone[:n], keep_order=self.keep_order)
            for i in ids.tolist():
                self.exit_times[int(i)] = t
            self.log_t.append(t)
            self.log_mass.append(self.mass_out)
