"""What the loop advances each tick: the runtime interface and one tick's outputs.

:class:`Runtime` is the contract between the loop and the simulation. The loop calls
``step(dt, controls, surface)`` once per tick with the latest valid controls and, when a sensor
height map is fresh, the sensed surface; the runtime returns :class:`Outputs`. Implementations:
:class:`granrom.server.runtimes.predict.PredictRuntime` ("predict") and
:class:`granrom.server.runtimes.scene.SceneRuntime` ("reduced", "adaptive").
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from granrom.core.grid import GridSpec


@dataclass
class Outputs:
    """One tick's outputs (flat C order over the grid, see granrom.core.grid).

    Attributes:
        velocity: (nv, 3) float32 voxel velocity, m/s (world frame).
        density: (nv,) float32 mass density, kg/m^3.
        occupancy: (nv,) bool.
        surface: (nx, ny) float32 surface height, m (world z).
        blade_force: (nf,) float32 tool reaction force, N, or None (no force model).
        grid_origin: (3,) world lower corner of the grid this tick, m.
        n_resolved, n_reduced: particle counts (0 in predict mode).
        extrapolating: the predictor was evaluated outside its training envelope.
        sensor_surface: the occupancy came from a sensor height map.
    """

    velocity: np.ndarray
    density: np.ndarray
    occupancy: np.ndarray
    surface: np.ndarray
    blade_force: np.ndarray | None
    grid_origin: np.ndarray
    n_resolved: int = 0
    n_reduced: int = 0
    extrapolating: bool = False
    sensor_surface: bool = False


class Runtime(Protocol):
    """The simulation behind the loop (all calls come from the loop thread)."""

    mode: str
    grid: GridSpec
    control_names: tuple[str, ...]
    force_names: tuple[str, ...]

    def step(self, dt: float, controls: dict[str, float], surface: np.ndarray | None) -> Outputs:
        """Advance by ``dt`` s; ``surface`` (nx, ny) m is a fresh sensed surface or None."""

    def set_predictor(self, predictor, model) -> None:
        """Swap the model (between ticks); raises ValueError if it does not fit."""

    def reset(self) -> None:
        """Back to the initial state."""

    def warmup(self) -> None:
        """Compile/run every kernel on the path once (before the service reports ready)."""
