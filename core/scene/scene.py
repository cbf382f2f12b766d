"""Scenes: a spec turned into a running :class:`Simulation` with its grid and controls.

    spec = load_scene_spec("pile", scale=0.3)
    scene = build_scene(spec, seed=0)                # empty hopper
    scene = build_scene(spec, seed=0, state=path)    # from a saved state (see statefile.py)
    scene.set_controls({"outlet_velocity": 0.3})
    scene.sim.run(5.0)
    scene.exit_times                                 # {particle id: exit time s}

``control_names`` are the controls of the reduced-order model (the J vector, as in the paper:
pile ``outlet_velocity``; blade ``blade_velocity``); :attr:`Scene.controls` holds every
settable control (pile also ``emitter_rate``, ``emitter_x``; blade ``blade_vertical_velocity``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from granrom.core.grid import GridSpec
from granrom.core.scene.engine import G, make_sim
from granrom.core.scene.geometry import bed_surface_height
from granrom.core.scene.spec import BladeSpec, PileSpec, SceneSpec, spec_to_dict
from granrom.core.scene.statefile import load_state, save_state

@dataclass
class Scene:
    """A built scene.

    Attributes:
        spec: the scene spec. sim: the engine's Simulation. grid: the sampling grid.
        control_names: controls of the reduced model (J). control_units: name -> unit.
        controls: current value of every settable control.
        control_ranges: name -> (min, max), the training range.
        force_names / force_units: scene outputs measured on bodies (blade: reaction x, y, z).
        seed: random seed used.
    """

    spec: SceneSpec
    sim: Any
    grid: GridSpec
    control_names: tuple[str, ...]
    control_units: dict[str, str]
    controls: dict[str, float]
    control_ranges: dict[str, tuple[float, float]]
    force_names: tuple[str, ...] = ()
    force_units: tuple[str, ...] = ()
    seed: int = 0
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.spec.scene

    def spec_dict(self) -> dict[str, Any]:
        return spec_to_dict(self.spec)

    def set_controls(self, controls: dict[str, float]) -> None:
        """Set any of the scene's controls (unknown names raise ValueError)."""
        bad = set(controls) - set(self.controls)
        if bad:
            raise ValueError(f"unknown control(s) {sorted(bad)} for scene {self.name!r}; known: {sorted(self.controls)}")
        for k, v in controls.items():
            v = float(v)
            if not math.isfinite(v):
                raise ValueError(f"control {k} must be finite, got {v}")
            self._apply(k, v)
            self.controls[k] = v

    def _apply(self, name: str, value: float) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def control_vector(self) -> np.ndarray:
        """(nj,) current values of :attr:`control_names`."""
        return np.array([self.controls[k] for k in self.control_names], dtype=np.float64)

    def forces(self) -> np.ndarray:
        """(nf,) current scene force outputs, N."""
        return np.zeros(0)

    def body_position(self) -> np.ndarray | None:
        """(3,) position of the grid's body (body-frame grids), else None."""
        return None

    def run(self, duration: float, progress: bool = False) -> None:
        self.sim.run(duration, progress=progress)

    def save_state(self, path: str | Path, **extra: Any) -> Path:
        """Write the current state (engine HDF5 state file) with the spec, seed and ``extra``;
        ``build_scene(spec, state=path)`` starts from it."""
        info = {"scene": self.name, "spec": self.spec_dict(), "seed": self.seed, **extra}
        if isinstance(self, BladeScene):
            info.setdefault("bed_surface", self.bed_surface)
        return save_state(path, self.sim, info)


@dataclass
class PileScene(Scene):
    """The pile: emitter and outlet operations; ``exit_times`` (id -> s) of outlet particles."""

    emitter: Any = None
    outlet: Any = None

    @property
    def exit_times(self) -> dict[int, float]:
        return self.outlet.exit_times

    def _apply(self, name: str, value: float) -> None:
        if name == "outlet_velocity":
            self.outlet.set_velocity(value)
        elif name == "emitter_rate":
            self.emitter.set_rate(value)
        elif name == "emitter_x":
            lo, hi = self.spec.emitter_x_range
            if not lo - 1e-9 <= value <= hi + 1e-9:
                raise ValueError(f"emitter_x must be in [{lo:.3f}, {hi:.3f}] m, got {value}")
            self.emitter.set_x(value)

    def particle_mass_in_domain(self) -> float:
        """Mass (kg) of live particles not yet captured by the outlet."""
        from granrom.core.dem.state import OUTLET

        p = self.sim.particles
        return float(p.mass[: p.n][(p.flags[: p.n] & OUTLET) == 0].sum())


@dataclass
class BladeScene(Scene):
    """The blade: one kinematic body ``blade``; the force outputs are its reaction (N)."""

    body: int = 0
    bed_surface: float = 0.0
    driver: Any = None

    def _apply(self, name: str, value: float) -> None:
        if self.driver is not None:
            raise ValueError("the blade follows a prescribed trajectory; build the scene with trajectory=None to set velocities")
        if name == "blade_velocity":
            self.sim.bodies.velocity[self.body, 0] = value
        elif name == "blade_vertical_velocity":
            self.sim.bodies.velocity[self.body, 2] = value

    def forces(self) -> np.ndarray:
        return np.asarray(self.sim.bodies.reaction[self.body], dtype=np.float64).copy()

    def body_position(self) -> np.ndarray:
        return np.asarray(self.sim.bodies.position[self.body], dtype=np.float64).copy()

    @property
    def depth(self) -> float:
        """Cutting depth, m: bed surface height minus the cutting edge height."""
        return float(self.bed_surface - self.sim.bodies.position[self.body, 2])

    def place_blade(self, x: float, depth: float) -> None:
        """Move the blade (and its plates) so its cutting edge is at x (m), ``depth`` (m) below the surface."""
        b = self.sim.bodies
        b.position[self.body] = (float(x), 0.0, self.bed_surface - float(depth))
        _sync_body_walls(self.sim)


def _sync_body_walls(sim) -> None:
    """Put every body-attached wall at body position + local offset."""
    w, b = sim.walls, sim.bodies
    for i in range(w.count):
        if w.body[i] >= 0:
            w.point[i] = b.position[w.body[i]] + w.local_point[i]
    if hasattr(sim, "invalidate"):
        sim.invalidate()


def _controls(spec: SceneSpec) -> tuple[dict[str, str], dict[str, float], dict[str, tuple[float, float]]]:
    units = {k: v[0] for k, v in spec.all_controls.items()}
    values = {k: float(v[3]) for k, v in spec.all_controls.items()}
    ranges = {k: (float(v[1]), float(v[2])) for k, v in spec.all_controls.items()}
    return units, values, ranges


def build_pile(spec: PileSpec, seed: int = 0, particles=None, t0: float = 0.0) -> PileScene:
    """The hopper with emitter and outlet; ``particles`` (a Particles) to start from a state."""
    from granrom.core.dem.state import Particles
    from granrom.core.scene.emitter import Emitter
    from granrom.core.scene.geometry import pile_walls
    from granrom.core.scene.outlet import Outlet

    walls = pile_walls(spec)
    p = particles if particles is not None else Particles.empty(1024)
    drop = spec.emitter_bottom + spec.emitter_box_size[2] + spec.emitter_speed**2 / (2 * G)
    sim = make_sim(spec, p, walls, None, impact_velocity=math.sqrt(2 * G * drop))
    if t0:
        sim.t = float(t0)
    units, values, ranges = _controls(spec)
    box = spec.emitter_box_size
    emitter = Emitter(spec.sizes, spec.material.density, box,
                      centre=(values["emitter_x"], 0.0, spec.emitter_bottom + 0.5 * box[2]), rate=0.0,
                      every=spec.emitter_every, speed=spec.emitter_speed, seed=seed)
    outlet = Outlet(0.0, spec.sink_z, 0.0, spec.outlet_width_eff, velocity=0.0, every_steps=spec.outlet_every_steps)
    sim.add_operation(outlet)
    sim.add_operation(emitter)
    return PileScene(spec=spec, sim=sim, grid=spec.grid(), control_names=spec.control_names, control_units=units,
                     controls=values, control_ranges=ranges, seed=seed, emitter=emitter, outlet=outlet)


def build_blade(spec: BladeSpec, seed: int = 0, particles=None, bed_surface: float | None = None,
                trajectory: str | None = "standard", t0: float = 0.0) -> BladeScene:
    """The bed and the blade. ``particles``: the bed (default: the cached settled bed);
    ``trajectory``: ``"standard"`` (paper Fig. 13a), a control profile of ``blade_velocity`` and
    ``blade_vertical_velocity`` (:class:`~granrom.core.profiles.Profile`, from ``t0``), phases
    ``[(duration, vx, vz), ...]`` or None (velocities set by controls)."""
    from granrom.core.scene.geometry import blade_bodies_and_walls
    from granrom.core.scene.trajectory import VelocityDriver, trajectory_velocity

    if particles is None:
        from granrom.core.scene.blade_bed import blade_bed

        particles, bed_surface = blade_bed(spec, seed=seed)
    if bed_surface is None:
        bed_surface = bed_surface_height(particles)
    edge = np.array([spec.start_x, 0.0, bed_surface + spec.start_height])
    bodies, walls = blade_bodies_and_walls(spec, edge)
    profile = trajectory_velocity(trajectory, spec, t0=float(t0))
    if profile is not None:
        vx, vz = profile.velocity(float(t0))
        bodies.velocity[0] = (vx, 0.0, vz)  # before the engine starts: no spurious first-step acceleration
    sim = make_sim(spec, particles, walls, bodies, impact_velocity=max(2.0, 1.5 * spec.blade_velocity_max))
    if t0:
        sim.t = float(t0)
    units, values, ranges = _controls(spec)
    driver = None
    if profile is not None:
        driver = VelocityDriver(profile, body=0)
        sim.add_operation(driver)
    return BladeScene(spec=spec, sim=sim, grid=spec.grid(), control_names=spec.control_names, control_units=units,
                      controls=values, control_ranges=ranges, force_names=("blade_fx", "blade_fy", "blade_fz"),
                      force_units=("N", "N", "N"), seed=seed, body=0, bed_surface=float(bed_surface), driver=driver)


def build_scene(spec: SceneSpec, seed: int = 0, state: str | Path | None = None, **kwargs: Any) -> Scene:
    """Build ``spec``'s scene. ``state``: a saved state file (see :mod:`.statefile`) to continue
    from (its particles and clock; bodies and walls come from the spec)."""
    particles = None
    t0 = 0.0
    if state is not None:
        particles, t0, extra = load_state(state)
        if isinstance(spec, BladeSpec):
            kwargs.setdefault("bed_surface", extra.get("bed_surface"))
    if isinstance(spec, PileSpec):
        return build_pile(spec, seed=seed, particles=particles, t0=t0)
    if isinstance(spec, BladeSpec):
        kwargs.setdefault("t0", t0)
        return build_blade(spec, seed=seed, particles=particles, **kwargs)
    raise ValueError(f"not a scene spec: {type(spec).__name__}")
