"""Prescribed velocity profiles: piecewise-constant phases (the blade's standard trajectory).

A profile is a list of phases ``(duration s, vx m/s, vz m/s)``; before the first phase and after
the last the velocity is zero. :class:`VelocityDriver` is an operation that sets a kinematic
body's velocity from a profile every step.
"""
from __future__ import annotations

import numpy as np


class PiecewiseVelocity:
    """Velocity (vx, vz) as a function of time from phases (duration, vx, vz)."""

    def __init__(self, phases: list[tuple[float, float, float]], t0: float = 0.0) -> None:
        ph = np.asarray(phases, dtype=np.float64).reshape(-1, 3)
        if np.any(ph[:, 0] < 0):
            raise ValueError("phase durations must be >= 0 s")
        self.phases = ph
        self.t0 = float(t0)
        self.ends = self.t0 + np.cumsum(ph[:, 0])

    @property
    def duration(self) -> float:
        return float(self.ends[-1] - self.t0) if len(self.ends) else 0.0

    def velocity(self, t: float) -> tuple[float, float]:
        """(vx, vz) m/s at time t (s)."""
        if t < self.t0 or len(self.ends) == 0 or t >= self.ends[-1]:
            return 0.0, 0.0
        i = int(np.searchsorted(self.ends, t, side="right"))
        return float(self.phases[i, 1]), float(self.phases[i, 2])

    def velocities(self, times: np.ndarray) -> np.ndarray:
        """(vx, vz) at many times (k,) s: (k, 2) m/s, the values of :meth:`velocity`."""
        t = np.asarray(times, dtype=np.float64)
        out = np.zeros((t.shape[0], 2))
        if len(self.ends) == 0:
            return out
        on = (t >= self.t0) & (t < self.ends[-1])
        i = np.searchsorted(self.ends, t[on], side="right")
        out[on] = self.phases[i, 1:3]
        return out

    def displacement(self, t: float) -> tuple[float, float]:
        """(dx, dz) m travelled from t0 to t."""
        dx = dz = 0.0
        start = self.t0
        for (dur, vx, vz), end in zip(self.phases, self.ends):
            seg = max(0.0, min(t, end) - start)
            dx += vx * seg
            dz += vz * seg
            start = end
            if t <= end:
                break
        return dx, dz


class VelocityDriver:
    """Operation: sets body ``body`` velocity to (vx(t), 0, vz(t)) every step.

    It acts after each step (so the velocity for the next step follows the profile at the
    time reached); call :meth:`act` once before running to set the first step's velocity.
    """

    def __init__(self, profile: PiecewiseVelocity, body: int = 0, every_steps: int = 1) -> None:
        from granrom.core.dem.operations import Periodic

        self.profile = profile
        self.body = int(body)
        self.trigger = Periodic(every_steps)
        self.last = (0.0, 0.0)

    def act(self, sim) -> None:
        vx, vz = self.profile.velocity(float(sim.t))
        sim.bodies.velocity[self.body] = (vx, 0.0, vz)
        self.last = (vx, vz)

    def velocity_table(self, times: np.ndarray) -> np.ndarray | None:
        """The body velocities (k, 3) m/s that :meth:`act` would set at each of ``times`` (k,) s
        (the engine's fused steps set them in the kernel), or None when it acts less often than
        every step or its profile has no vectorised form."""
        f = getattr(self.profile, "velocities", None)
        if f is None or getattr(self.trigger, "every_steps", None) != 1:
            return None
        vz = f(times)
        out = np.zeros((vz.shape[0], 3))
        out[:, 0] = vz[:, 0]
        out[:, 2] = vz[:, 1]
        return out


class ProfileVelocity:
    """Velocity (vx, vz) as a function of time from a control profile
    (:class:`granrom.core.profiles.Profile` with ``blade_velocity`` and/or
    ``blade_vertical_velocity``; a missing column is 0), starting at ``t0``: zero before ``t0``
    and after the profile's last knot (as :class:`PiecewiseVelocity`)."""

    def __init__(self, profile, t0: float = 0.0) -> None:
        bad = [k for k in profile.names if k not in ("blade_velocity", "blade_vertical_velocity")]
        if bad:
            raise ValueError(f"a blade trajectory profile has blade_velocity and blade_vertical_velocity, "
                             f"not {bad}")
        self.profile = profile
        self.t0 = float(t0)

    @property
    def duration(self) -> float:
        return self.profile.duration

    def velocity(self, t: float) -> tuple[float, float]:
        s = float(t) - self.t0
        if s < 0 or s >= self.profile.duration:
            return 0.0, 0.0
        c = self.profile.at(s)
        return float(c.get("blade_velocity", 0.0)), float(c.get("blade_vertical_velocity", 0.0))

    def velocities(self, times: np.ndarray) -> np.ndarray:
        """(vx, vz) at many times (k,) s: (k, 2) m/s, the values of :meth:`velocity`."""
        s = np.asarray(times, dtype=np.float64) - self.t0
        out = np.zeros((s.shape[0], 2))
        on = (s >= 0) & (s < self.profile.duration)
        if on.any():
            c = self.profile.sample(s[on])
            for j, k in enumerate(("blade_velocity", "blade_vertical_velocity")):
                if k in c:
                    out[on, j] = c[k]
        return out


def trajectory_velocity(trajectory, spec, t0: float = 0.0):
    """The velocity profile of a blade trajectory: ``"standard"`` (the spec's phases), a control
    profile (:class:`ProfileVelocity`), phases ``[(duration, vx, vz), ...]`` or an object with
    ``velocity(t)`` (returned as is); None for None."""
    if trajectory is None:
        return None
    if isinstance(trajectory, str):
        if trajectory != "standard":
            raise ValueError(f"trajectory must be 'standard', a profile or None, got {trajectory!r}")
        return PiecewiseVelocity(spec.trajectory_phases(), t0=float(t0))
    if hasattr(trajectory, "velocity"):
        return trajectory
    if hasattr(trajectory, "at") and hasattr(trajectory, "names"):
        return ProfileVelocity(trajectory, t0=float(t0))
    return PiecewiseVelocity(list(trajectory), t0=float(t0))
