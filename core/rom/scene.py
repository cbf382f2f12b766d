"""The reduced scene: one reduced (or adaptive) DEM of a pile or blade scene, for the service
and the experiments alike.

:class:`ReducedScene` (spec, predictor, mode, initial state) owns what the reduced DEM runs in:

- **pile**: the hopper walls (48-degree sidewalls, plateau, end walls, frictionless front/rear
  walls; :func:`granrom.core.scene.geometry.pile_walls`), the outlet (particles below z = 0 in
  the opening move at (0, 0, -j) and leave below the sink; exit times and mass counted) and the
  emitter box (controls ``emitter_rate`` kg/s, ``emitter_x`` m);
- **blade**: the bed box and the blade body with its two plates
  (:func:`~granrom.core.scene.geometry.blade_bodies_and_walls`), moved by ``blade_velocity``
  (x) and ``blade_vertical_velocity`` (z), or by the standard trajectory
  (``trajectory="standard"``), with the co-moving grid;
- the initial particles (:class:`~granrom.core.rom.scene_setup.InitialState`, copied at every
  :meth:`~ReducedScene.reset`) and the :class:`~granrom.core.rom.reduced.ReducedSimulation` with
  its adaptive split.

Modes:

- ``"reduced"`` without an engine (the default): fully reduced, the scene's walls, outlet and
  bodies in the reduced simulation. Emitted particles (pile, ``emitter_rate`` > 0) are inserted
  in the emitter box and then *put on the particle surface below the box* (column by column,
  stacked at a solid fraction 0.6, projected out of the walls): without an engine nothing would
  make them fall. Blade: particles outside the co-moving grid stop where they are (zero field).
- ``"reduced"`` with ``engine=True`` (the blade experiment): fully reduced inside the grid; the
  scene's resolved engine takes the particles that leave it until they are at rest.
- ``"adaptive"`` (paper 3.5): the scene's resolved engine
  (:class:`granrom.core.dem.simulation.Simulation`, built by
  :func:`granrom.core.scene.scene.build_scene` on the same particles) integrates set A; set B is
  advected by the field. One step runs ``ceil(dt / engine.dt)`` engine steps; emitted particles
  fall resolved.

The caller supplies every control of :attr:`ReducedScene.control_names` (the model's controls
plus the scene's extra ones: pile ``emitter_rate``, ``emitter_x``; blade
``blade_vertical_velocity``) in range; the service clamps them first.
"""
from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from granrom.core.dem.state import OUTLET, REDUCED, SLEEPING
from granrom.core.grid import GridSpec
from granrom.core.rom.adaptive import AdaptivePolicy
from granrom.core.rom.reduced import DEFAULT_CFL, MODES, ReducedFields, ReducedSimulation
from granrom.core.rom.scene_setup import InitialState, initial_state


def default_field_correction(scene: str, mode: str, fill_features: bool = False) -> str | None:
    """The field correction a scene's reduced DEM uses unless told (``field_correction="auto"``):
    ``"divergence-free-walls"`` for the fully reduced pile with a model of the paper's occupancy
    features, None (the field as predicted) for a model with fill features
    (:mod:`granrom.core.rom.features`), for the adaptive pile and for the blade.

    Measured on the held-out pile profiles (docs/results/README.md): with occupancy features (session
    10) the closed-wall projection lowers both the surface error and the exit-time error of the
    fully reduced hopper at scales 0.25 and 0.5 (scale 0.5: median E_h 0.252 -> 0.217, exit MAD /
    mean exit 0.089 -> 0.070, speed-up 2,354x -> 1,182x); on the adaptive pile-fill-paper it costs
    9 points of accuracy (88.1 -> 78.9 %). With fill features (session 18, three sets of held-out
    profiles) it raises both errors instead (accuracy 82.6 -> 80.3 %, exit MAD / mean exit 0.088
    -> 0.104, means over the sets)."""
    if scene == "pile" and mode == "reduced" and not fill_features:
        return "divergence-free-walls"
    return None


def resolve_field_correction(value: str | None, scene: str, mode: str, fill_features: bool = False) -> str | None:
    """``value`` with ``"auto"`` replaced by :func:`default_field_correction` and ``"none"`` by None."""
    if value == "auto":
        return default_field_correction(scene, mode, fill_features)
    return None if value == "none" else value


class _Shim:
    """What a scene operation's ``act(sim)`` needs: particles and the time."""

    def __init__(self, particles, t: float) -> None:
        self.particles = particles
        self.t = t


LIMIT_FACTOR = 2.0
"""Hard limits of the velocity controls: this many times the scene's training range."""


def control_limits(spec) -> dict[str, tuple[float, float]]:
    """Hard limits of the scene's controls (SI units): velocities within ``LIMIT_FACTOR`` times
    their training range (both signs for the blade, which reverses), the emitter's rate within
    its maximum and its position within the plateau."""
    out: dict[str, tuple[float, float]] = {}
    for k, (_, lo, hi, _) in spec.all_controls.items():
        lo, hi = float(lo), float(hi)
        if k == "outlet_velocity":
            out[k] = (0.0, LIMIT_FACTOR * hi)
        elif k in ("blade_velocity", "blade_vertical_velocity"):
            m = LIMIT_FACTOR * max(abs(lo), abs(hi))
            out[k] = (-m, m)
        else:  # emitter_rate (kg/s, its maximum), emitter_x (m, the plateau)
            out[k] = (lo, hi)
    return out


class ReducedScene:
    """The reduced (or adaptive) DEM of a pile or blade scene (see the module docstring).

    Args:
        spec: the scene spec (:class:`~granrom.core.scene.spec.PileSpec` or ``BladeSpec``).
        predictor: ``predict(occupancy (nv,) bool, controls (nj,))`` with ``control_names``
            (a :class:`~granrom.core.rom.predictor.Predictor`).
        mode: ``"reduced"`` or ``"adaptive"``.
        initial: the initial particles (default: :func:`~granrom.core.rom.scene_setup.initial_state`
            of the spec, a packing).
        grid: the model's grid (default ``predictor.grid``); its box must be the spec's.
        engine: resolve with the scene's DEM engine (always in adaptive mode; in reduced mode
            the particles leaving the grid are resolved until at rest). Default: adaptive only.
        trajectory: blade: ``"standard"`` (the paper's prescribed trajectory, needs the engine),
            a control profile of the blade's velocities (:class:`~granrom.core.profiles.Profile`,
            or phases; prescribed the same way) or None (the blade moves by the controls).
        policy: the adaptive split's thresholds (default ``AdaptivePolicy()``).
        cfl, predict_period, v0, record_counts, field_correction, packing, exits: of the
            :class:`~granrom.core.rom.reduced.ReducedSimulation`; ``field_correction="auto"``
            (default) is :func:`default_field_correction` of the scene, mode and model, ``"none"`` or
            None the field as predicted.
        seed: random seed (emitter).
        outlet_boundary: pile: the field's boundary value over the outlet opening is the
            outlet's piston (``ReducedSimulation(outlet_boundary=...)``, docs/reduced.md "The
            outlet's boundary value"); None (default): on for the pile when the grid's bottom face
            is the outlet plane (every scene grid); always off for the blade.
    """

    def __init__(self, spec, predictor, mode: str = "reduced", *, initial: InitialState | None = None,
                 grid: GridSpec | None = None, engine: bool | None = None, trajectory: Any = None,
                 policy: AdaptivePolicy | None = None, cfl: float = DEFAULT_CFL,
                 predict_period: float | None = None, v0: float = 1.0, record_counts: bool = False,
                 seed: int = 0, field_correction: str | None = "auto", packing: str | None = None,
                 outlet_boundary: bool | None = None, exits: str = "freeze") -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.engine = bool(mode == "adaptive" if engine is None else engine)
        if mode == "adaptive" and not self.engine:
            raise ValueError("mode='adaptive' needs the engine")
        if isinstance(trajectory, str) and trajectory != "standard":
            raise ValueError(f"trajectory must be 'standard', a blade control profile or None, got {trajectory!r}")
        if trajectory is not None and (spec.scene != "blade" or not self.engine):
            raise ValueError("a prescribed trajectory needs the blade scene with the engine")
        self.spec = spec
        self.mode = mode
        self.trajectory = trajectory
        self.seed = int(seed)
        self.grid: GridSpec = grid if grid is not None else predictor.grid
        self._predictor = predictor
        self.field_correction = resolve_field_correction(field_correction, spec.scene, mode,
                                                         bool(getattr(predictor, "needs_fill", False)))
        """The field correction of the reduced runs (``"auto"`` resolved for the model the scene is
        built with; a model swapped in later keeps it)."""
        self._sim_kw: dict[str, Any] = dict(policy=policy, cfl=cfl, predict_period=predict_period, v0=v0,
                                            record_counts=record_counts, field_correction=self.field_correction,
                                            packing=packing, exits=exits)
        # the default needs the outlet plane (z = 0) to be the grid's bottom face, as on every
        # scene grid; a grid given otherwise runs without it (asked for explicitly, it is refused)
        at_outlet = abs(float(self.grid.origin[2])) <= 1e-6
        self.outlet_boundary = bool((at_outlet if outlet_boundary is None else outlet_boundary) and spec.scene == "pile")
        """Whether the pile's field takes the outlet's piston as its boundary value (resolved default)."""
        self.initial = initial if initial is not None else initial_state(spec, seed=self.seed)
        model_names = tuple(getattr(predictor, "control_names", None) or predictor.model.control_names)
        self.model_control_names = model_names
        self.extra_control_names = tuple(k for k in spec.all_controls if k not in model_names)
        self.control_names = model_names + self.extra_control_names
        """Every control :meth:`step` takes: the model's, then the scene's extra ones."""
        self.control_ranges = {k: (float(v[1]), float(v[2])) for k, v in spec.all_controls.items()}
        """name -> (min, max) of the scene's controls (the training range)."""
        self.control_limits = control_limits(spec)
        """name -> (min, max) hard limits of every control: whatever arrives is clamped into
        them before it reaches the scene, so the work per step stays bounded (an emitter rate of
        1e9 kg/s once dropped the service to 7 Hz)."""
        self.reset()

    @property
    def name(self) -> str:
        return self.spec.scene

    # -- building --------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the initial state: a copy of the initial particles, the bodies at their start,
        the outlet/emitter counters at zero, the clock at 0."""
        self.particles = copy.deepcopy(self.initial.particles)
        self.scene = None
        self.outlet = self.emitter = None
        self.bodies = None
        self.emitted_mass = 0.0
        self.emitted_count = 0
        kw = dict(self._sim_kw, on_controls=self.apply_controls, t0=0.0)
        if self.engine:
            self._build_with_engine(kw)
        else:
            self._build_without_engine(kw)

    def _build_with_engine(self, kw: dict) -> None:
        from granrom.core.scene.scene import build_blade, build_pile

        init = self.initial
        if self.name == "pile":
            self.scene = build_pile(self.spec, seed=self.seed, particles=self.particles)
            self.outlet, self.emitter = self.scene.outlet, self.scene.emitter
        else:
            self.scene = build_blade(self.spec, seed=self.seed, particles=self.particles,
                                     bed_surface=init.bed_surface, trajectory=self.trajectory)
            if self.trajectory is None:
                self.scene.place_blade(float(init.edge[0]), float(init.bed_surface - init.edge[2]))
            self.bodies = self.scene.sim.bodies
        self.scene.sim.t = 0.0
        if self.outlet_boundary:
            kw["outlet_boundary"] = self.outlet
        self.sim = ReducedSimulation(self.particles, self._predictor, self.grid, mode=self.mode,
                                     engine=self.scene.sim, **kw)

    def _build_without_engine(self, kw: dict) -> None:
        kw.pop("policy")
        if kw.pop("exits") != "freeze":
            raise ValueError("exits='release' needs the engine (engine=True)")
        sp = self.spec
        if self.name == "pile":
            from granrom.core.scene.emitter import Emitter
            from granrom.core.scene.geometry import pile_walls
            from granrom.core.scene.outlet import Outlet

            self.outlet = Outlet(0.0, sp.sink_z, 0.0, sp.outlet_width_eff, velocity=0.0, every_steps=1,
                                 keep_order=False)
            box = sp.emitter_box_size
            self.emitter = Emitter(sp.sizes, sp.material.density, box, centre=(0.0, 0.0, sp.emitter_bottom + 0.5 * box[2]),
                                   rate=0.0, every=sp.emitter_every, speed=0.0, seed=self.seed)
            kw.update(walls=pile_walls(sp), outlet=self.outlet)
            if self.outlet_boundary:
                kw["outlet_boundary"] = self.outlet
        else:
            from granrom.core.scene.geometry import blade_bodies_and_walls

            self.bodies, walls = blade_bodies_and_walls(sp, self.initial.edge)
            kw.update(walls=walls, bodies=self.bodies)
        self.sim = ReducedSimulation(self.particles, self._predictor, self.grid, mode="reduced", **kw)

    # -- controls --------------------------------------------------------------------------
    def apply_controls(self, c: dict[str, float]) -> None:
        """Apply the scene's controls (called by the reduced simulation at the start of a step):
        the emitter's rate and position, the outlet velocity (with the engine; without it the
        reduced simulation sets it), the blade's velocity (kept over the bed and the cutting
        edge above the floor; not with a prescribed trajectory)."""
        if self.name == "pile":
            if self.emitter is not None:
                self.emitter.set_rate(c.get("emitter_rate", 0.0))
                self.emitter.set_x(c.get("emitter_x", 0.0))
            if self.outlet is not None and self.scene is not None:
                self.outlet.set_velocity(c.get("outlet_velocity", 0.0))
            return
        b = self.bodies
        if b is None or self.trajectory is not None:
            return
        vx = float(c.get("blade_velocity", 0.0))
        vz = float(c.get("blade_vertical_velocity", 0.0))
        pos = b.position[0]
        if pos[2] <= 0.5 * self.spec.sizes.d_max and vz < 0:
            vz = 0.0
        if (pos[0] >= self.spec.bed_length and vx > 0) or (pos[0] <= 0.0 and vx < 0):
            vx = 0.0
        b.velocity[0] = (vx, 0.0, vz)

    # -- stepping --------------------------------------------------------------------------
    def step(self, dt: float, controls: dict[str, float], height_map: np.ndarray | None = None) -> ReducedFields:
        """Advance by ``dt`` s with ``controls`` (every name of :attr:`control_names` the model
        needs; the scene's extra ones default to 0) and an optional sensed ``height_map``
        (nx, ny) m; returns the reduced simulation's fields (see
        :class:`~granrom.core.rom.reduced.ReducedFields`)."""
        first_new_id = self.particles.next_id
        f = self.sim.step(dt, controls, height_map=height_map)
        if self.sim.engine is None and self.emitter is not None and self.emitter.rate > 0:
            self.emitter.act(_Shim(self.particles, self.sim.t))
            self._settle_new(first_new_id)
        elif self.emitter is not None:
            self.emitted_mass = self.emitter.mass_inserted
            self.emitted_count = self.emitter.count_inserted
        return f

    def set_predictor(self, predictor) -> None:
        """Swap the predictor (at the start of the next step); same grid and controls."""
        self.sim.set_predictor(predictor)
        self._predictor = predictor

    def _settle_new(self, first_new_id: int) -> None:
        """Put the particles the emitter just inserted on the particle surface below the box."""
        from granrom.core.cg.fields import particle_surface_height
        from granrom.core.scene.geometry import inside_hopper

        p = self.particles
        n = p.n
        new = np.flatnonzero(p.ids[:n] >= first_new_id)
        self.emitted_mass = self.emitter.mass_inserted
        self.emitted_count = self.emitter.count_inserted
        if new.size == 0:
            return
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

    # -- mode switch -----------------------------------------------------------------------
    def continue_from(self, old: "ReducedScene") -> None:
        """Take over ``old``'s current state (a mode switch that keeps the material where it is):
        particles, simulated time, blade pose, outlet and emitter counters. Both must run the
        same scene on the same grid; raises ValueError otherwise (and changes nothing then).

        Costs a copy of the particle arrays. The adaptive split re-classifies every particle at
        its first step; going to fully reduced, every particle in the grid becomes reduced.
        :meth:`reset` still returns to this scene's own initial state."""
        if not isinstance(old, ReducedScene) or old.name != self.name or old.grid != self.grid:
            raise ValueError("can only continue from a reduced scene of the same scene and grid")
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

    # -- numbers ---------------------------------------------------------------------------
    @property
    def exit_times(self) -> dict[int, float]:
        """Particle id -> exit time through the outlet, s (empty without an outlet)."""
        return self.outlet.exit_times if self.outlet is not None else {}

    def status(self) -> dict:
        """JSON-ready scene numbers: scene, scale, initial state, mode, time, particle counts,
        exited and emitted mass, blade position, engine dt and reduction factor."""
        p = self.particles
        fl = p.flags[: p.n]
        d: dict[str, Any] = {
            "scene": self.name, "scale": float(self.spec.scale), "initial": self.initial.source,
            "initial_seconds": self.initial.seconds, "mode": self.mode, "t": float(self.sim.t), "particles": int(p.n),
            "resolved": int(self.sim.n_resolved), "reduced": int(np.count_nonzero(fl & REDUCED)),
            "in_outlet": int(np.count_nonzero(fl & OUTLET)), "substeps": int(self.sim.last_substeps),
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
