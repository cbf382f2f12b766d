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


class Outlet:
    """Controlled outlet of the pile.

    Args:
        z_outlet: outlet plane height, m. z_sink: removal plane, m (< z_outlet).
        x_centre, width: the opening in x, m.
        velocity: outlet velocity j >= 0, m/s (particles move at (0, 0, -j)).
        every_steps: act every this many DEM steps.
    """

    def __init__(self, z_outlet: float, z_sink: float, x_centre: float, width: float, velocity: float = 0.0,
                 every_steps: int = 5) -> None:
        if not z_sink < z_outlet:
            raise ValueError(f"sink plane z_sink={z_sink} must be below the outlet plane z_outlet={z_outlet}")
        self.z_outlet, self.z_sink = float(z_outlet), float(z_sink)
        self.x_centre, self.width = float(x_centre), float(width)
        self.velocity = 0.0
        self.set_velocity(velocity)
        self.trigger = Periodic(every_steps)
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
        x = p.x[:n]
        fl = p.flags[:n]
        outlet = (fl & OUTLET) != 0
        new = (~outlet) & (x[:, 2] < self.z_outlet) & (np.abs(x[:, 0] - self.x_centre) < 0.5 * self.width)
        if np.any(new):
            fl[new] |= OUTLET | KINEMATIC
            for i in p.ids[:n][new].tolist():
                self.capture_times[int(i)] = t
            outlet = outlet | new
        if np.any(outlet):
            p.v[:n][outlet] = (0.0, 0.0, -self.velocity)
            p.w[:n][outlet] = 0.0
        gone = outlet & (x[:, 2] < self.z_sink)
        if np.any(gone):
            self.mass_out += float(p.mass[:n][gone].sum())
            self.count_out += int(gone.sum())
            ids = p.remove(gone)
            for i in ids.tolist():
                self.exit_times[int(i)] = t
            self.log_t.append(t)
            self.log_mass.append(self.mass_out)
