"""A scene's resolved DEM engine: the :class:`~granrom.core.dem.simulation.Simulation` with the
spec's material, time step, skin, threads and sleeping policy."""
from __future__ import annotations

from typing import Any

from granrom.core.scene.spec import SceneSpec

G = 9.81
"""Gravity, m/s^2 (downward, -z)."""


def make_sim(spec: SceneSpec, particles, walls, bodies, impact_velocity: float):
    """The engine's Simulation with the spec's material; dt from the engine's stable limit for
    the smallest particle of the spec at ``impact_velocity`` (m/s) unless ``spec.dt`` is set."""
    from granrom.core.dem.simulation import Simulation

    kw: dict[str, Any] = {"dt": spec.dt, "impact_velocity": float(impact_velocity),
                          "min_radius": 0.5 * spec.sizes.d_min, "threads": spec.threads}
    if spec.skin is not None:
        kw["skin"] = spec.skin
    if spec.sleeping:
        from granrom.core.dem.sleeping import SleepPolicy

        kw["sleeping"] = SleepPolicy()
    return Simulation(particles, spec.material.to_material(), walls, bodies=bodies, gravity=(0.0, 0.0, -G), **kw)
