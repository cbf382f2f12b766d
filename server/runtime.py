"""What the loop advances each tick: a small runtime interface and its implementations.

:class:`Runtime` is the contract between the loop and the simulation. The loop calls
``step(dt, controls, surface)`` once per tick with the latest valid controls and, when a sensor
height map is fresh, the sensed surface; the runtime returns :class:`Outputs`.

:class:`PredictRuntime` ("predict" mode) is the sensor-driven prediction of the paper's pile
section, used for hardware-in-the-loop with a range sensor: the occupancy is the set of voxels
under the surface (the sensed one while fresh, else the scene's default surface), and the
predictor gives the velocity field (and the tool force) for that occupancy and the controls.
The reduced-particle runtime (issue 5's ReducedSimulation) plugs in behind the same interface.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from granrom.core.grid import GridSpec
from granrom.server.heightmap import occupancy_under
from granrom.server.modelinfo import control_names_of, force_names_of, grid_of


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


def controls_vector(names: Sequence[str], controls: dict[str, float]) -> np.ndarray:
    """(nj,) float64 in the model's control order; missing names are 0."""
    return np.array([float(controls.get(n, 0.0)) for n in names], dtype=np.float64)


class PredictRuntime:
    """Sensor-driven prediction: occupancy under the surface -> predictor -> fields.

    Args:
        model: a loaded model (granrom.core.rom.modelfile.load_model).
        predictor: ``Predictor(model)``; ``predict(occupancy (nv,) bool, controls (nj,))``.
        bulk_density: kg/m^3 assigned to occupied voxels for ``Outputs.density``.
        default_fill: default surface height as a fraction of the grid height (used while no
            sensor map is fresh).
        predict_every: evaluate the predictor every N steps (and whenever the surface or
            controls change).
    """

    mode = "predict"

    def __init__(self, model, predictor, *, bulk_density: float = 1500.0, default_fill: float = 0.5,
                 predict_every: int = 1) -> None:
        if bulk_density <= 0:
            raise ValueError(f"bulk_density must be > 0 kg/m^3, got {bulk_density}")
        if not 0 <= default_fill <= 1:
            raise ValueError(f"default_fill must be in [0, 1], got {default_fill}")
        if predict_every < 1:
            raise ValueError(f"predict_every must be >= 1, got {predict_every}")
        self.bulk_density = float(bulk_density)
        self.default_fill = float(default_fill)
        self.predict_every = int(predict_every)
        self._bind(model, predictor)

    def _bind(self, model, predictor) -> None:
        self.model = model
        self.predictor = predictor
        self.grid: GridSpec = grid_of(model)
        self.control_names = tuple(control_names_of(model))
        self.force_names = tuple(force_names_of(model))
        # a body-frame (co-moving) grid is taken at body position 0: sensed maps and outputs are
        # then in the body's frame (a tool-mounted sensor)
        self.origin = self.grid.world_origin(np.zeros(3)) if self.grid.body else np.asarray(self.grid.origin)
        self.reset()

    def default_surface(self) -> np.ndarray:
        """(nx, ny) flat surface at ``default_fill`` of the grid height, m."""
        z = float(self.origin[2]) + self.default_fill * self.grid.extent[2]
        return np.full(self.grid.shape[:2], z, dtype=np.float32)

    def reset(self) -> None:
        self._steps = 0
        self._last_key: tuple | None = None
        self._last: Outputs | None = None

    def set_predictor(self, predictor, model) -> None:
        g = grid_of(model)
        if g != self.grid:
            raise ValueError(f"model grid {g} does not match the running grid {self.grid}")
        self._bind(model, predictor)

    def warmup(self) -> None:
        self.step(0.0, {}, None)
        self.reset()

    def step(self, dt: float, controls: dict[str, float], surface: np.ndarray | None) -> Outputs:
        sensed = surface is not None
        surf = np.asarray(surface, dtype=np.float32) if sensed else self.default_surface()
        J = controls_vector(self.control_names, controls)
        key = (surf.tobytes(), J.tobytes())
        due = self._steps % self.predict_every == 0
        self._steps += 1
        if self._last is not None and not due and key == self._last_key:
            return self._last
        occ = occupancy_under(surf, self.grid, self.origin)
        pred = self.predictor.predict(occ, J)
        vel = np.ascontiguousarray(pred.velocity, dtype=np.float32).reshape(self.grid.n_voxels, 3)
        force = None if getattr(pred, "force", None) is None else np.asarray(pred.force, dtype=np.float32)
        out = Outputs(velocity=vel, density=(occ * np.float32(self.bulk_density)).astype(np.float32),
                      occupancy=occ, surface=surf,
                      blade_force=force, grid_origin=np.asarray(self.origin, dtype=np.float64),
                      extrapolating=bool(getattr(pred, "extrapolating", False)), sensor_surface=sensed)
        self._last, self._last_key = out, key
        return out
