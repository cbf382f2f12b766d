"""The scene runtime: the core's reduced scene behind the loop's
:class:`~granrom.server.runtimes.base.Runtime` interface.

The scene itself -- walls, outlet, emitter, blade body, co-moving grid, initial packing, the
reduced or adaptive DEM -- is :class:`granrom.core.rom.scene.ReducedScene`, the one the
experiments of ``granrom bench rom`` run. This runtime adds only what the service needs:

- the scene spec and initial state from the model and the settings
  (:func:`~granrom.core.rom.scene_setup.resolve_scene_spec`,
  :func:`~granrom.core.rom.scene_setup.initial_state`: a state file, ``reduced_particles`` or
  ``initial_fill`` of the pile, the blade bed with the cutting edge ``blade_depth`` below it);
- clamping of the controls (``emitter_rate`` and ``outlet_velocity`` at >= 0, ``emitter_x`` and
  ``blade_vertical_velocity`` to the scene's range; the loop already enforced the allowed ranges);
- the :class:`~granrom.server.runtimes.base.Outputs` of each tick (float32 fields; the particle
  surface refreshed every :attr:`SceneRuntime.SURFACE_EVERY` ticks);
- status (the scene's numbers, the spec's source, extrapolation) and the model swap checks.

``reset`` rebuilds the scene from a copy of the initial particles; a model swap
(``set_predictor``) keeps the particles; ``continue_from`` takes over another runtime's state
(a mode switch).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from granrom.core.grid import GridSpec
from granrom.core.rom.reduced import MODES
from granrom.core.rom.scene import ReducedScene
from granrom.core.rom.scene_setup import (InitialState, blade_edge, fit_diameter_scale, initial_state,
                                          resolve_scene_spec, scale_diameters)
from granrom.server.modelinfo import control_names_of, force_names_of, grid_of
from granrom.server.runtimes.base import Outputs


def spec_for(model, settings=None):
    """The scene spec for ``model`` under the service ``settings`` (scene, scene_scale,
    scene_spec): (spec, source). See :func:`granrom.core.rom.scene_setup.resolve_scene_spec`."""
    return resolve_scene_spec(model, scene=getattr(settings, "scene", None), scale=getattr(settings, "scene_scale", None),
                              spec_path=getattr(settings, "scene_spec", None))


EXTRA_INPUT_FACTOR = 10.0
"""The loop refuses a scene control (not a model input) beyond this many times its limits."""


def input_limits(limits: dict[str, tuple[float, float]], model_controls) -> dict[str, tuple[float, float]]:
    """The loop's accepted ranges: ``limits`` for the model's controls, ``EXTRA_INPUT_FACTOR``
    times wider (about the same centre) for the others."""
    out = {}
    for k, (lo, hi) in limits.items():
        if k in model_controls:
            out[k] = (lo, hi)
        else:
            c, h = 0.5 * (lo + hi), 0.5 * (hi - lo) * EXTRA_INPUT_FACTOR
            out[k] = (c - h, c + h)
    return out


class SceneRuntime:
    """Reduced / adaptive DEM of the model's scene (see the module docstring).

    Args:
        model, predictor: the loaded model and its :class:`~granrom.core.rom.predictor.Predictor`.
        settings: :class:`granrom.server.settings.Settings` (scene, scene_scale, scene_spec,
            initial_state, initial_fill, reduced_particles, blade_depth, seed), or None.
        mode: "reduced" or "adaptive".
        n_particles: pile particle count (overrides ``settings.reduced_particles``).
        particles: a ready initial :class:`~granrom.core.dem.state.Particles` (overrides the rest).
        spec: a scene spec (overrides the model's and the settings').
        diameter_scale: multiply the spec's particle diameters (bench: 1e6 particles in the hopper).
    """

    SURFACE_EVERY = 6
    """The particle surface (a pass over all particles) is recomputed every 6 ticks (10 Hz at
    60 Hz); ``Outputs.surface`` repeats the last one in between. A refresh that falls on a tick
    whose step coarse-grained (the predictor period's other pass over all particles) waits one
    tick, so the two never add up in one tick (at 1e5 particles about 1.5 ms and 2 ms)."""

    def __init__(self, model, predictor, settings=None, mode: str = "reduced", *, n_particles: int | None = None,
                 particles=None, spec=None, seed: int | None = None, diameter_scale: float = 1.0) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.settings = settings
        self.model = model
        self.force_names = tuple(force_names_of(model))
        if spec is None:
            spec, self.spec_source = spec_for(model, settings)
        else:
            self.spec_source = "given"
        spec = scale_diameters(spec, diameter_scale)
        seed = int(seed if seed is not None else getattr(settings, "seed", 0) or 0)
        s = settings
        if particles is not None:
            from granrom.core.scene.geometry import bed_surface_height

            surface = bed_surface_height(particles) if spec.scene == "blade" else 0.0
            edge = blade_edge(spec, surface, getattr(s, "blade_depth", None)) if spec.scene == "blade" else None
            initial = InitialState(particles, "given particles", surface, edge)
        else:
            n = n_particles if n_particles is not None else getattr(s, "reduced_particles", None)
            initial = initial_state(spec, state=getattr(s, "initial_state", None), n=n,
                                    fill=getattr(s, "initial_fill", None), blade_depth=getattr(s, "blade_depth", None),
                                    seed=seed)
        self.scene = ReducedScene(spec, predictor, mode, initial=initial, grid=grid_of(model), seed=seed)
        self.model_control_names = self.scene.model_control_names
        self.extra_control_names = self.scene.extra_control_names
        self.control_names = self.scene.control_names
        self._ranges = self.scene.control_ranges
        self.control_limits = dict(self.scene.control_limits)
        """Hard limits of every control (``ReducedScene.control_limits``): :meth:`_clamp` clamps
        whatever arrives into them, so the work per step stays bounded."""
        self.input_limits = input_limits(self.control_limits, self.model_control_names)
        """What the service's loop accepts (rejects or clamps beyond, by its policy): the hard
        limits for the model's controls; for the scene's extra controls (emitter rate and
        position, ...) ten times their span, so a profile written for another scale still
        plays (clamped here) while absurd values (an emitter rate of 1e9 kg/s) are refused."""
        self.n_initial = int(initial.particles.n)
        self._reset_outputs()

    @classmethod
    def from_settings(cls, model, predictor, settings, mode: str = "reduced") -> "SceneRuntime":
        """The service's runtime: ``settings.diameter_scale`` applied (0: shrink the diameters
        just enough that ``reduced_particles`` fit the pile's hopper)."""
        ds = getattr(settings, "diameter_scale", 1.0)
        if ds == 0:
            n = getattr(settings, "reduced_particles", None)
            ds = fit_diameter_scale(model, int(n)) if n else 1.0
        return cls(model, predictor, settings, mode=mode, diameter_scale=float(ds))

    # -- the scene's parts -------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self.scene.mode

    @property
    def grid(self) -> GridSpec:
        return self.scene.grid

    @property
    def spec(self):
        return self.scene.spec

    @property
    def scene_name(self) -> str:
        return self.scene.name

    @property
    def particles(self):
        return self.scene.particles

    @property
    def sim(self):
        """The :class:`~granrom.core.rom.reduced.ReducedSimulation`."""
        return self.scene.sim

    @property
    def outlet(self):
        return self.scene.outlet

    @property
    def bodies(self):
        return self.scene.bodies

    @property
    def initial_source(self) -> str:
        return self.scene.initial.source

    @property
    def initial_seconds(self) -> float:
        return self.scene.initial.seconds

    @property
    def exit_times(self) -> dict[int, float]:
        return self.scene.exit_times

    # -- state ---------------------------------------------------------------------------------
    def _reset_outputs(self) -> None:
        self._steps = 0
        self._surface: np.ndarray | None = None
        self._surface_step = 0  # self._steps at the last surface refresh
        self._cg_seen = 0  # the simulation's coarse-graining count at the end of the last step
        self._last: Outputs | None = None

    def reset(self) -> None:
        """Back to the initial state (see :meth:`granrom.core.rom.scene.ReducedScene.reset`)."""
        self.scene.reset()
        self._reset_outputs()

    def continue_from(self, old: "SceneRuntime") -> None:
        """Take over ``old``'s current state (a mode switch that keeps the material where it is;
        see :meth:`granrom.core.rom.scene.ReducedScene.continue_from`). Called in the loop thread
        at a tick boundary; raises ValueError for another scene or grid (and changes nothing)."""
        if not isinstance(old, SceneRuntime):
            raise ValueError("can only continue from a runtime of the same scene and grid")
        self.scene.continue_from(old.scene)
        self._steps = old._steps
        self._surface = None
        self._cg_seen = self.sim.stats.coarse_grains
        self._last = None

    # -- controls ------------------------------------------------------------------------------
    def _clamp(self, name: str, value: float) -> float:
        lo, hi = self.control_limits.get(name, (-math.inf, math.inf))
        if not math.isfinite(value):
            return 0.0
        return min(max(value, lo), hi)

    def _full_controls(self, controls: dict[str, float]) -> dict[str, float]:
        return {n: self._clamp(n, float(controls.get(n, 0.0))) for n in self.control_names}

    # -- Runtime interface -----------------------------------------------------------------------
    def set_predictor(self, predictor, model) -> None:
        g = grid_of(model)
        if g != self.grid:
            raise ValueError(f"model grid {g} does not match the running grid {self.grid}")
        names = tuple(control_names_of(model))
        if names != self.model_control_names:
            raise ValueError(f"model controls {list(names)} differ from the running {list(self.model_control_names)}")
        self.scene.set_predictor(predictor)
        self.model = model
        self.force_names = tuple(force_names_of(model))

    def warmup(self) -> None:
        c = {n: 0.0 for n in self.control_names}
        if "outlet_velocity" in c:
            c["outlet_velocity"] = 0.1
        if "blade_velocity" in c:
            c["blade_velocity"] = 0.1
        self.step(1.0 / 60.0, c, None)
        self.reset()

    def step(self, dt: float, controls: dict[str, float], surface: np.ndarray | None) -> Outputs:
        f = self.scene.step(dt, self._full_controls(controls), height_map=surface)
        force = None if f.force is None else np.asarray(f.force, dtype=np.float32)
        cg_now = self.sim.stats.coarse_grains != self._cg_seen
        self._cg_seen = self.sim.stats.coarse_grains
        since = self._steps - self._surface_step
        if self._surface is None or (since >= self.SURFACE_EVERY and not cg_now) or since > self.SURFACE_EVERY:
            self._surface = np.asarray(f.surface, dtype=np.float32)
            self._surface_step = self._steps
        self._steps += 1
        out = Outputs(velocity=np.asarray(f.velocity, dtype=np.float32),
                      density=np.asarray(f.density, dtype=np.float32), occupancy=f.occupancy,
                      surface=self._surface, blade_force=force, grid_origin=np.asarray(f.grid_origin, dtype=np.float64),
                      n_resolved=f.n_resolved, n_reduced=f.n_reduced if f.n_reduced else f.n_total - f.n_resolved,
                      extrapolating=f.extrapolating,
                      sensor_surface=surface is not None)
        self._last = out
        return out

    # -- status --------------------------------------------------------------------------------
    def status(self) -> dict:
        """JSON-ready scene numbers (for the service's status)."""
        d: dict[str, Any] = self.scene.status()
        d["spec_source"] = self.spec_source
        d["extrapolating"] = bool(self._last.extrapolating) if self._last is not None else False
        return d
