"""The scene runtime: the reduced (and adaptive) DEM of the real pile and blade scenes behind the
loop's :class:`~granrom.server.runtime.Runtime` interface.

What it builds, from the active model's scene spec and scale (``provenance/scene_spec``; see
:func:`resolve_scene_spec` for the fall-backs):

- **pile**: the hopper walls (48-degree sidewalls, plateau, end walls, frictionless front/rear
  walls; :func:`granrom.core.scene.geometry.pile_walls`), the outlet (particles below z = 0 in
  the opening move at (0, 0, -j) and leave below the sink; exit times and mass counted) and the
  emitter box (controls ``emitter_rate`` kg/s, ``emitter_x`` m);
- **blade**: the bed box and the blade body with its two plates
  (:func:`~granrom.core.scene.geometry.blade_bodies_and_walls`), moved by ``blade_velocity``
  (x) and ``blade_vertical_velocity`` (z), with the co-moving grid.

Initial state: a state file (``Settings.initial_state``) or, by default, a packing without any
resolved DEM run (:mod:`granrom.core.scene.packing`): the pile filled from the bottom with
``reduced_particles`` particles, or ``initial_fill`` of the hopper volume; the blade bed a flat
FCC bed of the spec's thickness with the blade's cutting edge ``blade_depth`` below its surface.

Modes:

- ``"reduced"``: fully reduced, no engine (:class:`~granrom.core.rom.reduced.ReducedSimulation`
  with the scene's walls, outlet and bodies). Emitted particles (pile, ``emitter_rate`` > 0) are
  inserted in the emitter box and then *put on the particle surface below the box* (column by
  column, stacked at a solid fraction 0.6, projected out of the walls): without an engine
  nothing would make them fall. Blade: particles outside the co-moving grid stop where they
  are (zero field).
- ``"adaptive"`` (paper 3.5): the scene's resolved engine
  (:class:`granrom.core.dem.simulation.Simulation`, built by :func:`granrom.core.scene.build_scene`
  on the same particles) integrates set A; set B is advected by the field. One tick runs
  ``ceil(dt / engine.dt)`` engine steps; emitted particles fall resolved.

``reset`` rebuilds everything from a copy of the initial particles; a model swap
(``set_predictor``) keeps the particles. ``control_names`` are the model's controls plus the
scene's extra controls (pile ``emitter_rate``, ``emitter_x``; blade ``blade_vertical_velocity``).
:meth:`SceneRuntime.status` gives the scene numbers (exited mass, emitted mass, blade position,
counts, extrapolating).
"""
from __future__ import annotations

import copy
import json
import logging
import math
import time
from typing import Any

import numpy as np

from granrom.core.dem.state import OUTLET, REDUCED
from granrom.core.grid import GridSpec
from granrom.server.modelinfo import control_names_of, force_names_of, grid_of
from granrom.server.runtime import Outputs

log = logging.getLogger("granrom.server")

MODES = ("reduced", "adaptive")
FALLBACK_SCALES = (1.0, 0.5, 0.3, 0.25, 0.2, 0.15, 0.1)
"""Scales tried to match a model's grid when the model carries no usable scene spec."""


def _grid_close(a: GridSpec, b: GridSpec, tol: float = 1e-6) -> bool:
    return (tuple(a.shape) == tuple(b.shape) and a.frame == b.frame
            and np.allclose(a.origin, b.origin, atol=tol) and np.allclose(a.extent, b.extent, atol=tol))


def resolve_scene_spec(model, settings=None, scene: str | None = None):
    """The scene spec to build for ``model``: (spec, source description).

    In order: ``settings.scene_spec`` (a spec file, with ``settings.scene_scale`` if set); the
    model's ``provenance/scene_spec`` JSON (the spec and scale it was trained on); the settings'
    scene (``scene`` or ``settings.scene``, default the model's) at ``settings.scene_scale``; or,
    without a scale, the first of :data:`FALLBACK_SCALES` whose grid equals the model's; else
    scale 1. Raises ValueError if the model's grid box (origin, extent, frame) is not the spec's;
    the voxel counts may differ (the model's grid carries the field).
    """
    from granrom.core.scene.spec import load_scene_spec, spec_from_dict

    grid = grid_of(model)
    prov = getattr(model, "provenance", None) or {}
    name = scene or getattr(settings, "scene", None) or getattr(model, "scene", None) or prov.get("scene") or "pile"
    scale = getattr(settings, "scene_scale", None)
    spec = None
    source = ""
    path = getattr(settings, "scene_spec", None)
    if path is not None:
        spec, source = load_scene_spec(path, scale=scale), f"settings scene_spec {path}"
    if spec is None:
        raw = prov.get("scene_spec")
        if raw:
            try:
                data = json.loads(raw) if isinstance(raw, (str, bytes)) else dict(raw)
                if isinstance(data, dict) and data.get("scene") in ("pile", "blade") and not data.get("synthetic"):
                    spec = spec_from_dict(data)
                    source = f"model provenance (scale {spec.scale:g})"
            except (ValueError, TypeError) as exc:
                log.warning("model's scene_spec does not load (%s); falling back to the settings' scene", exc)
    if spec is None:
        if scale is not None:
            spec, source = load_scene_spec(name, scale=scale), f"settings scene {name!r} at scale {scale:g}"
        else:
            for s in FALLBACK_SCALES:
                cand = load_scene_spec(name, scale=s)
                cg = cand.grid()
                if _grid_close(GridSpec(cg.origin, cg.extent, grid.shape, cg.frame), grid, tol=1e-3):
                    spec, source = cand, f"settings scene {name!r}, scale {s:g} matched to the model's grid"
                    break
            if spec is None:
                spec, source = load_scene_spec(name, scale=1.0), f"settings scene {name!r} at scale 1 (no grid match)"
    g = spec.grid()
    if g.frame != grid.frame or not _grid_close(GridSpec(g.origin, g.extent, grid.shape, g.frame), grid, tol=1e-3):
        raise ValueError(f"model grid {grid.origin}+{grid.extent} ({grid.frame}) is not the {spec.scene} scene's "
                         f"grid box {g.origin}+{g.extent} ({g.frame}) at scale {spec.scale:g} ({source}); set "
                         "scene_scale or scene_spec")
    if tuple(g.shape) != tuple(grid.shape):
        log.info("model grid %s voxels on the scene's box (scene grid %s); the model's is used", grid.shape, g.shape)
    return spec, source


def fit_diameter_scale(model, n: int, solid_fraction: float = 0.2) -> float:
    """1, or the factor by which the scene's particle diameters shrink so ``n`` pile particles
    fit the hopper below the grid top at the packing's solid fraction."""
    from granrom.core.scene.geometry import inside_hopper

    try:
        spec, _ = resolve_scene_spec(model, None)
    except ValueError:
        return 1.0
    if spec.scene != "pile":
        return 1.0
    g = spec.grid()
    rng = np.random.default_rng(0)
    lo, ext = np.asarray(g.origin), np.asarray(g.extent)
    s = lo + rng.random((100_000, 3)) * ext
    vol = float(np.prod(ext)) * float(np.mean(inside_hopper(spec, s, 0.0)))
    d = np.asarray(spec.diameters)
    mean_vol = float(spec.sizes.number_probabilities @ (np.pi / 6 * d**3))
    need = n * mean_vol / solid_fraction
    return 1.0 if need <= vol else float((vol / need) ** (1 / 3))


class _Shim:
    """What a scene operation's ``act(sim)`` needs: particles and the time."""

    def __init__(self, particles, t: float) -> None:
        self.particles = particles
        self.t = t


class SceneRuntime:
    """Reduced / adaptive DEM of the model's scene (see the module docstring).

    Args:
        model, predictor: the loaded model and its :class:`~granrom.core.rom.predictor.Predictor`.
        settings: :class:`granrom.server.settings.Settings` (scene, scene_scale, scene_spec,
            initial_state, initial_fill, reduced_particles, blade_depth, seed), or None.
        mode: "reduced" or "adaptive".
        n_particles: pile particle count (overrides ``settings.reduced_particles``).
        particles: a ready initial :class:`~granrom.core.dem.state.Particles` (overrides the rest).
        spec: a scene spec (overrides :func:`resolve_scene_spec`).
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
        self.mode = mode
        self.settings = settings
        self.grid: GridSpec = grid_of(model)
        self.model_control_names = tuple(control_names_of(model))
        self.force_names = tuple(force_names_of(model))
        self._predictor = predictor
        self.model = model
        if spec is None:
            spec, self.spec_source = resolve_scene_spec(model, settings)
        else:
            self.spec_source = "given"
        if diameter_scale != 1.0:
            from dataclasses import replace

            if not diameter_scale > 0:
                raise ValueError(f"diameter_scale must be > 0, got {diameter_scale}")
            spec = replace(spec, diameters=tuple(float(d) * diameter_scale for d in spec.diameters))
        self.spec = spec
        self.scene_name = spec.scene
        self.seed = int(seed if seed is not None else getattr(settings, "seed", 0) or 0)
        extra = [k for k in spec.all_controls if k not in self.model_control_names]
        self.extra_control_names = tuple(extra)
        self.control_names = self.model_control_names + self.extra_control_names
        self._ranges = {k: (float(v[1]), float(v[2])) for k, v in spec.all_controls.items()}
        t0 = time.perf_counter()
        self.bed_surface = 0.0
        self._edge0 = None
        self._initial = particles if particles is not None else self._initial_particles(n_particles)
        self.initial_seconds = time.perf_counter() - t0
        self.n_initial = int(self._initial.n)
        self.reset()

    # -- initial state ---------------------------------------------------------------------
    def _blade_edge(self, surface: float) -> np.ndarray:
        depth = getattr(self.settings, "blade_depth", None)
        depth = self.spec.push_depth if depth is None else float(depth)
        return np.array([self.spec.start_x, 0.0, surface - depth])

    def _initial_particles(self, n: int | None):
        s = self.settings
        path = getattr(s, "initial_state", None)
        if path is not None:
            from granrom.core.scene.statefile import load_state

            p, _t, extra = load_state(path)
            if self.scene_name == "blade":
                from granrom.core.scene.geometry import bed_surface_height

                self.bed_surface = float(extra.get("bed_surface") or bed_surface_height(p))
                self._edge0 = self._blade_edge(self.bed_surface)
            self.initial_source = f"state file {path}"
            return p
        if self.scene_name == "pile":
            from granrom.core.scene.packing import pack_pile

            n = n if n is not None else getattr(s, "reduced_particles", None)
            if n:
                self.initial_source = f"packed pile, {int(n)} particles"
                return pack_pile(self.spec, n=int(n), seed=self.seed)
            fill = float(getattr(s, "initial_fill", 0.5) or 0.5)
            self.initial_source = f"packed pile, {fill:g} of the hopper volume"
            return pack_pile(self.spec, fill=fill, seed=self.seed)
        from granrom.core.scene.geometry import blade_bodies_and_walls
        from granrom.core.scene.packing import pack_blade_bed

        H = self.spec.bed_thickness
        self._edge0 = self._blade_edge(H)
        _, walls = blade_bodies_and_walls(self.spec, self._edge0)
        p, self.bed_surface = pack_blade_bed(self.spec, walls=walls, seed=self.seed)
        self.initial_source = f"packed bed, {H:g} m thick"
        return p

    # -- building --------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the initial state: a copy of the initial particles, the bodies at their start,
        the outlet/emitter counters at zero, the clock at 0."""
        from granrom.core.rom.reduced import ReducedSimulation

        self.particles = copy.deepcopy(self._initial)
        self.scene = None
        self.outlet = self.emitter = None
        self.bodies = None
        self.emitted_mass = 0.0
        self.emitted_count = 0
        kw: dict[str, Any] = {}
        if self.mode == "adaptive":
            from granrom.core.scene.scene import build_blade, build_pile

            if self.scene_name == "pile":
                self.scene = build_pile(self.spec, seed=self.seed, particles=self.particles)
                self.outlet, self.emitter = self.scene.outlet, self.scene.emitter
            else:
                self.scene = build_blade(self.spec, seed=self.seed, particles=self.particles,
                                         bed_surface=self.bed_surface, trajectory=None)
                self.scene.place_blade(float(self._edge0[0]), float(self.bed_surface - self._edge0[2]))
                self.bodies = self.scene.sim.bodies
            self.scene.sim.t = 0.0
            self.sim = ReducedSimulation(self.particles, self._predictor, self.grid, mode="adaptive",
                                         engine=self.scene.sim, on_controls=self._on_controls, t0=0.0)
        else:
            if self.scene_name == "pile":
                from granrom.core.scene.emitter import Emitter
                from granrom.core.scene.geometry import pile_walls
                from granrom.core.scene.outlet import Outlet

                sp = self.spec
                walls = pile_walls(sp)
                self.outlet = Outlet(0.0, sp.sink_z, 0.0, sp.outlet_width_eff, velocity=0.0, every_steps=1,
                                     keep_order=False)
                box = sp.emitter_box_size
                self.emitter = Emitter(sp.sizes, sp.material.density, box,
                                       centre=(0.0, 0.0, sp.emitter_bottom + 0.5 * box[2]), rate=0.0,
                                       every=sp.emitter_every, speed=0.0, seed=self.seed)
                kw = dict(walls=walls, outlet=self.outlet)
            else:
                from granrom.core.scene.geometry import blade_bodies_and_walls

                self.bodies, walls = blade_bodies_and_walls(self.spec, self._edge0)
                kw = dict(walls=walls, bodies=self.bodies)
            self.sim = ReducedSimulation(self.particles, self._predictor, self.grid, mode="reduced",
                                         on_controls=self._on_controls, t0=0.0, **kw)
        self._steps = 0
        self._surface: np.ndarray | None = None
        self._surface_step = 0  # self._steps at the last surface refresh
        self._cg_seen = 0  # the simulation's coarse-graining count at the end of the last step
        self._last: Outputs | None = None

    # -- controls --------------------------------------------------------------------------
    def _clamp(self, name: str, value: float) -> float:
        lo, hi = self._ranges.get(name, (-math.inf, math.inf))
        if name == "emitter_rate":
            return max(0.0, value)  # any rate >= 0 (the range is the training one)
        if name == "outlet_velocity":
            return max(0.0, value)
        if name in ("emitter_x", "blade_vertical_velocity"):
            return min(max(value, lo), hi)
        return value

    def _full_controls(self, controls: dict[str, float]) -> dict[str, float]:
        return {n: self._clamp(n, float(controls.get(n, 0.0))) for n in self.control_names}

    def _on_controls(self, c: dict[str, float]) -> None:
        """Apply the scene's controls (called by ReducedSimulation at the start of a step)."""
        if self.scene_name == "pile":
            if self.emitter is not None:
                self.emitter.set_rate(c.get("emitter_rate", 0.0))
                self.emitter.set_x(c.get("emitter_x", 0.0))
            if self.outlet is not None and self.scene is not None:
                self.outlet.set_velocity(c.get("outlet_velocity", 0.0))
            return
        b = self.bodies
        if b is None:
            return
        vx = float(c.get("blade_velocity", 0.0))
        vz = float(c.get("blade_vertical_velocity", 0.0))
        pos = b.position[0]
        # keep the cutting edge above the floor and the blade over the bed
        if pos[2] <= 0.5 * self.spec.sizes.d_max and vz < 0:
            vz = 0.0
        if (pos[0] >= self.spec.bed_length and vx > 0) or (pos[0] <= 0.0 and vx < 0):
            vx = 0.0
        b.velocity[0] = (vx, 0.0, vz)

    # -- mode switch -----------------------------------------------------------------------
    def continue_from(self, old: "SceneRuntime") -> None:
        """Take over ``old``'s current state (a mode switch that keeps the material where it is):
        particles, simulated time, blade pose, outlet and emitter counters. Both must run the
        same scene on the same grid; raises ValueError otherwise (and changes nothing then).

        Called in the loop thread at a tick boundary; costs a copy of the particle arrays. The
        adaptive split re-classifies every particle at its first step; going to fully reduced,
        every particle in the grid becomes reduced. ``reset()`` still returns to this runtime's
        own initial state."""
        if not isinstance(old, SceneRuntime) or old.scene_name != self.scene_name or old.grid != self.grid:
            raise ValueError("can only continue from a runtime of the same scene and grid")
        from granrom.core.dem.state import SLEEPING

        self.particles.copy_from(old.particles)
        p = self.particles
        p.flags[: p.n] &= np.uint8(~SLEEPING & 0xFF)  # the engine decides again who sleeps
        t = float(old.sim.t)
        self.sim.t = t
        if self.scene is not None:
            self.scene.sim.t = t
        if self.bodies is not None and old.bodies is not None and self.bodies.count == old.bodies.count:
            self.bodies.position[:] = old.bodies.position
            self.bodies.velocity[:] = old.bodies.velocity
            w = self.sim.walls
            att = w.body >= 0
            if att.any():
                w.point[att] = w.local_point[att] + self.bodies.position[w.body[att]]
        if self.outlet is not None and old.outlet is not None:
            for k in ("count_out", "mass_out", "exit_times", "capture_times"):
                setattr(self.outlet, k, getattr(old.outlet, k))
        self.emitted_mass, self.emitted_count = old.emitted_mass, old.emitted_count
        self._steps = old._steps
        self._surface = None
        self._cg_seen = self.sim.stats.coarse_grains
        self._last = None

    # -- Runtime interface -----------------------------------------------------------------
    def set_predictor(self, predictor, model) -> None:
        g = grid_of(model)
        if g != self.grid:
            raise ValueError(f"model grid {g} does not match the running grid {self.grid}")
        names = tuple(control_names_of(model))
        if names != self.model_control_names:
            raise ValueError(f"model controls {list(names)} differ from the running {list(self.model_control_names)}")
        self.sim.set_predictor(predictor)
        self._predictor = predictor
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
        full = self._full_controls(controls)
        n_before_ids = self.particles.next_id
        f = self.sim.step(dt, full, height_map=surface)
        if self.mode == "reduced" and self.emitter is not None and self.emitter.rate > 0:
            self.emitter.act(_Shim(self.particles, self.sim.t))
            self._settle_new(n_before_ids)
        elif self.emitter is not None:
            self.emitted_mass = self.emitter.mass_inserted
            self.emitted_count = self.emitter.count_inserted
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

    # -- emitter in fully reduced mode -----------------------------------------------------
    def _settle_new(self, first_new_id: int) -> None:
        """Put the particles the emitter just inserted on the particle surface below the box."""
        p = self.particles
        n = p.n
        new = np.flatnonzero(p.ids[:n] >= first_new_id)
        self.emitted_mass = self.emitter.mass_inserted
        self.emitted_count = self.emitter.count_inserted
        if new.size == 0:
            return
        from granrom.core.cg.fields import particle_surface_height
        from granrom.core.scene.geometry import inside_hopper

        g = self.grid
        old = np.ones(n, dtype=bool)
        old[new] = False
        h = particle_surface_height(p.x[:n][old], p.radius[:n][old], g)
        o = np.asarray(g.origin)
        vs = np.asarray(g.voxel_size)
        area = float(vs[0] * vs[1])
        for i in new.tolist():
            x = p.x[i]
            r = float(p.radius[i])
            ci = min(max(int((x[0] - o[0]) / vs[0]), 0), g.shape[0] - 1)
            cj = min(max(int((x[1] - o[1]) / vs[1]), 0), g.shape[1] - 1)
            z = float(h[ci, cj]) + r
            # empty column over the funnel: start from the sidewall (found by stepping up)
            for _ in range(400):
                if inside_hopper(self.spec, np.array([[x[0], x[1], z]]), r)[0]:
                    break
                z += 0.5 * r
            p.x[i, 2] = z
            p.v[i] = 0.0
            h[ci, cj] = max(h[ci, cj], z - r) + (4.0 / 3.0 * math.pi * r**3) / (0.6 * area)
        p.version += 1

    # -- status ----------------------------------------------------------------------------
    def status(self) -> dict:
        """JSON-ready scene numbers (for the service's status)."""
        p = self.particles
        fl = p.flags[: p.n]
        d: dict[str, Any] = {
            "scene": self.scene_name, "scale": float(self.spec.scale), "spec_source": self.spec_source,
            "initial": self.initial_source, "initial_seconds": self.initial_seconds, "mode": self.mode,
            "t": float(self.sim.t), "particles": int(p.n),
            "resolved": int(self.sim.n_resolved), "reduced": int(np.count_nonzero(fl & REDUCED)),
            "in_outlet": int(np.count_nonzero(fl & OUTLET)),
            "extrapolating": bool(self._last.extrapolating) if self._last is not None else False,
            "substeps": int(self.sim.last_substeps),
        }
        if self.outlet is not None:
            d.update(exited_count=int(self.outlet.count_out), exited_mass=float(self.outlet.mass_out))
        if self.emitter is not None:
            d.update(emitted_count=int(self.emitted_count), emitted_mass=float(self.emitted_mass))
        if self.bodies is not None and self.bodies.count:
            d["blade_position"] = [float(v) for v in self.bodies.position[0]]
        if self.mode == "adaptive":
            d["engine_dt"] = float(self.scene.sim.dt)
            d["reduction_factor"] = float(self.sim.reduction_factor())
        return d

    @property
    def exit_times(self) -> dict[int, float]:
        return self.outlet.exit_times if self.outlet is not None else {}
