"""The reduced-particle runtime: issue 5's ReducedSimulation behind the loop's Runtime interface.

"reduced" mode: every particle inside the model's grid is advected by the predicted field
(trilinear, CFL sub-steps; see granrom.core.rom.reduced). The particles start as a random
packing filling the grid up to ``default_fill`` of its height (``reduced_particles`` of them),
unless a ``particles`` set is given (e.g. a scene state). The sensor height map, when fresh,
replaces the particles' occupancy as the predictor's input (the paper's pile HIL case).

"adaptive" mode needs the scene's resolved DEM engine and is not wired into the service yet.
"""
from __future__ import annotations

import numpy as np

from granrom.core.grid import GridSpec
from granrom.server.modelinfo import control_names_of, force_names_of, grid_of
from granrom.server.runtime import Outputs

DENSITY = 2500.0  # kg/m^3, the paper's particle material


def random_fill(grid: GridSpec, n: int, fill: float = 0.5, seed: int = 0):
    """``n`` spheres at uniform random positions in the grid below ``fill`` of its height.

    The radius is chosen so the spheres' volume is ~60 % of the filled volume (m).
    """
    from granrom.core.dem.state import Particles

    if n < 1:
        raise ValueError(f"need at least one particle, got {n}")
    rng = np.random.default_rng(seed)
    lo = np.asarray(grid.origin, dtype=np.float64)
    ext = np.asarray(grid.extent, dtype=np.float64) * np.array([1.0, 1.0, max(fill, 1e-3)])
    x = lo + rng.random((n, 3)) * ext
    vol = float(np.prod(ext)) * 0.6 / n
    r = min((3 * vol / (4 * np.pi)) ** (1 / 3), 0.5 * float(grid.voxel_size.min()))
    return Particles.from_arrays(x, np.full(n, r), DENSITY)


class ReducedRuntime:
    """Runtime wrapper of :class:`granrom.core.rom.reduced.ReducedSimulation` (mode "reduced")."""

    SURFACE_EVERY = 6
    """The particle surface (a pass over all particles) is recomputed every 6 steps (10 Hz at
    60 Hz); out/surface repeats the last one in between."""

    def __init__(self, model, predictor, settings=None, mode: str = "reduced", particles=None,
                 n_particles: int | None = None, seed: int = 0) -> None:
        if mode != "reduced":
            from granrom.server.service import ServiceError

            raise ServiceError("mode 'adaptive' needs the scene's resolved DEM engine, which the service "
                               "does not build yet; use 'reduced' or 'predict'")
        self.mode = mode
        self.grid: GridSpec = grid_of(model)
        if self.grid.body is not None and particles is None:
            from granrom.server.service import ServiceError

            raise ServiceError("the reduced runtime for a co-moving (body-frame) grid needs the scene's "
                               "bodies; use 'predict' mode for the blade")
        self.control_names = tuple(control_names_of(model))
        self.force_names = tuple(force_names_of(model))
        fill = getattr(settings, "default_fill", 0.5)
        n = n_particles or int(getattr(settings, "reduced_particles", 10_000))
        self._initial = particles if particles is not None else random_fill(self.grid, n, fill, seed)
        self._predictor = predictor
        self.reset()

    def _copy_initial(self):
        import copy

        return copy.deepcopy(self._initial)

    def reset(self) -> None:
        from granrom.core.rom.reduced import ReducedSimulation

        self.particles = self._copy_initial()
        self.sim = ReducedSimulation(self.particles, self._predictor, self.grid, mode="reduced", outside="clamp")
        self._steps = 0
        self._surface: np.ndarray | None = None

    def set_predictor(self, predictor, model) -> None:
        g = grid_of(model)
        if g != self.grid:
            raise ValueError(f"model grid {g} does not match the running grid {self.grid}")
        self.sim.set_predictor(predictor)
        self._predictor = predictor

    def warmup(self) -> None:
        self.step(1.0 / 60.0, {}, None)
        self.reset()

    def step(self, dt: float, controls: dict[str, float], surface: np.ndarray | None) -> Outputs:
        full = {n: float(controls.get(n, 0.0)) for n in self.control_names}
        f = self.sim.step(dt, full, height_map=surface)
        force = None if f.force is None else np.asarray(f.force, dtype=np.float32)
        if self._surface is None or self._steps % self.SURFACE_EVERY == 0:
            self._surface = np.asarray(f.surface, dtype=np.float32)
        self._steps += 1
        return Outputs(velocity=np.asarray(f.velocity, dtype=np.float32), density=np.asarray(f.density, dtype=np.float32),
                       occupancy=f.occupancy, surface=self._surface, blade_force=force,
                       grid_origin=np.asarray(f.grid_origin, dtype=np.float64), n_resolved=f.n_resolved,
                       n_reduced=f.n_reduced if f.n_reduced else f.n_total - f.n_resolved,
                       extrapolating=f.extrapolating, sensor_surface=surface is not None)
