"""The "predict" runtime: the sensor-driven prediction of the paper's pile section.

Used for hardware-in-the-loop with a range sensor: the occupancy is the set of voxels under the
surface (the sensed one while fresh, else the scene's default surface), and the predictor gives
the velocity field (and the tool force) for that occupancy and the controls.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from granrom.core.grid import GridSpec
from granrom.server.modelinfo import control_names_of, force_names_of, grid_of
from granrom.server.runtimes.base import Outputs
from granrom.server.runtimes.heightmap import occupancy_under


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
        if getattr(self.predictor, "needs_fill", False):  # fill features: each voxel's height fraction under the surface
            from granrom.core.cg.fields import occupancy_from_height

            fill = occupancy_from_height(np.asarray(surf, dtype=np.float64), self.grid, origin=self.origin,
                                         mode="fraction")
            pred = self.predictor.predict(occ, J, fill=fill)
        else:
            pred = self.predictor.predict(occ, J)
        vel = np.ascontiguousarray(pred.velocity, dtype=np.float32).reshape(self.grid.n_voxels, 3)
        force = None if getattr(pred, "force", None) is None else np.asarray(pred.force, dtype=np.float32)
        out = Outputs(velocity=vel, density=(occ * np.float32(self.bulk_density)).astype(np.float32),
                      occupancy=occ, surface=surf,
                      blade_force=force, grid_origin=np.asarray(self.origin, dtype=np.float64),
                      extrapolating=bool(getattr(pred, "extrapolating", False)), sensor_surface=sensed)
        self._last, self._last_key = out, key
        return out
