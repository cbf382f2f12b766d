"""Reduced DEM (paper section 3.2): particles advected by the predicted velocity field.

:class:`ReducedSimulation` advances a :class:`~granrom.core.dem.state.Particles` set with the
velocity field ``u'`` predicted by a :class:`~granrom.core.rom.predictor.Predictor` from the
voxel occupancy and the control signals:

- **Predictor period.** The field is re-predicted from the current occupancy (Heaviside
  coarse-graining, :func:`granrom.core.cg.coarse_grain`, or a surface height map) every
  ``predict_period`` seconds of simulated time (default 0.17 s for a world grid, the pile; 1/6 s
  for a co-moving grid, the blade). When only the controls change (by more than
  ``control_tolerance``) in between, the predictor is re-evaluated at the occupancy of the last
  prediction (no coarse-graining: eq. 19 is linear in the controls for a given occupancy), so an
  operator moving a lever every tick costs a predictor call (~0.1 ms), not a pass over the
  particles. Between predictions the field is frozen.
- **Interpolation.** Trilinear between voxel centres; clamped to the outermost centre in the
  half voxel next to the grid faces. Outside the grid: ``outside="clamp"`` keeps the nearest
  boundary value (pile: the material under the grid keeps flowing to the outlet),
  ``outside="zero"`` sets ``u' = 0`` (blade: paper 5.2). Default: zero for every grid — a
  clamped field can carry a particle away from the grid for ever (e.g. upward over the pile);
  in the pile the outlet captures particles right at the grid's bottom face.
- **CFL.** Positions advance by explicit Euler with sub-steps so that
  ``max|u' - u_grid| * dt_sub <= cfl * min(voxel size)`` (``cfl`` default 0.3, a factor 3.3
  below the limit; the paper used 0.17 s at ~3.5x below). ``step(dt)`` with any ``dt`` is
  therefore stable; the number of sub-steps of the last step is ``last_substeps``.
- **Walls.** After each sub-step a particle that the field would carry into a wall (one-sided
  planes/plates, or two-sided blade plates, with the particle radius) is projected back onto
  the allowed side (:func:`granrom.core.rom.kernels.interp.project_walls_point`).
- **No contacts** among reduced particles; no rotation.
- **Outlet** (pile, no engine): pass the scene's outlet operation
  (:class:`granrom.core.scene.outlet.Outlet`, anything with ``act(sim)``, ``exit_times``): after
  each step it captures particles below its plane (flags OUTLET | KINEMATIC, v = (0, 0, -j)),
  and removes them below its sink, recording the exit time by id; captured particles are moved
  with their velocity, not by the field. ``outlet_control`` names the control that sets j
  (``outlet.set_velocity``).
- **Moving bodies** (blade, no engine): body positions advance with ``bodies.velocity`` and the
  walls attached to a body move with it; the co-moving grid follows its body.
- **With an engine** (``engine=Simulation``, sharing the same Particles): particles outside the
  grid, and those the adaptive policy selects (``mode="adaptive"``, see
  :mod:`granrom.core.rom.adaptive`), are resolved by the engine; the rest are flagged
  ``REDUCED | KINEMATIC`` and are contact partners with the field velocity. ``mode="reduced"``
  with an engine resolves only the particles outside the grid, until they are at rest
  (``|v| <= eps * v0``); then they are frozen (zero field) until the grid reaches them again.
  **Without an engine** particles that leave a zero-outside grid simply stop where they are
  (no gravity, no contacts): a heap lifted by the blade stays in the air. Use an engine to
  let them fall.

Hot path: :meth:`step` allocates nothing of its own (buffers sized to the particle capacity,
the coarse-graining workspace reused); the kernels are nogil numba. The predictor call and the
engine are the other parts' concern.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from granrom.core.dem.state import OUTLET, REDUCED, KinematicBodies, Particles, Walls
from granrom.core.grid import GridSpec
from granrom.core.rom.adaptive import AdaptivePolicy, AdaptiveSplit
from granrom.core.rom.kernels import interp as K
from granrom.core.rom.kernels import packing as PK
from granrom.core.rom.kernels import split as S
from granrom.core.scene.kernels import advance_flagged

MODES = ("reduced", "adaptive")

DEFAULT_CFL = 0.3
"""Courant number C in |u| dt <= C * min voxel size."""


class _SimShim:
    """What an outlet operation (``act(sim)``) needs from a simulation: particles and time."""

    def __init__(self, particles: Particles, t: float) -> None:
        self.particles = particles
        self.t = t


@dataclass
class ReducedFields:
    """Output fields of the last step (the arrays are views of internal buffers).

    Attributes:
        t: simulated time, s.
        velocity: (nv, 3) predicted field u', m/s (world frame).
        density: (nv,) coarse-grained mass density, kg/m^3 (from the particles; when the
            occupancy came from a height map, the density of the particles anyway).
        occupancy: (nv,) bool, the predictor's input.
        surface: (nx, ny) surface height z per grid column, m (world); computed on first
            access (a pass over the particles).
        force: (nf,) predicted force on the body, N, or None.
        extrapolating: the predictor's flag (controls outside the training envelope).
        grid_origin: (3,) world lower corner of the grid, m.
        n_total, n_reduced, n_resolved: particle counts (n_resolved excludes outlet particles).
    """

    t: float
    velocity: np.ndarray
    density: np.ndarray
    occupancy: np.ndarray
    surface_fn: Callable[[], np.ndarray]
    force: np.ndarray | None
    extrapolating: bool
    grid_origin: np.ndarray
    n_total: int
    n_reduced: int
    n_resolved: int
    _surface: np.ndarray | None = None

    @property
    def surface(self) -> np.ndarray:
        if self._surface is None:
            self._surface = self.surface_fn()
        return self._surface


def _outlet_fraction(grid: GridSpec, outlet) -> np.ndarray:
    """(nx, ny) fraction of each bottom face of ``grid`` that lies in the ``outlet``'s opening
    (an x range ``x_centre +- width / 2`` across the whole y extent), if the grid's bottom is the
    outlet plane; zeros otherwise."""
    nx, ny, _ = grid.shape
    frac = np.zeros((nx, ny))
    if abs(float(grid.origin[2]) - float(getattr(outlet, "z_outlet", np.nan))) > 1e-6:
        return frac
    hx = float(grid.voxel_size[0])
    lo = float(grid.origin[0]) + hx * np.arange(nx)
    xa, xb = outlet.x_centre - 0.5 * outlet.width, outlet.x_centre + 0.5 * outlet.width
    over = np.clip(np.minimum(lo + hx, xb) - np.maximum(lo, xa), 0.0, hx) / hx
    frac[:] = over[:, None]
    return frac


FIELD_CORRECTIONS = (None, "divergence-free", "divergence-free-walls", "divergence-free-outlet")
"""Values of ``ReducedSimulation(field_correction=...)``."""
PACKINGS = (None, "relax", "settle")
"""Values of ``ReducedSimulation(packing=...)``: the packing corrections of the reduced rows."""


@dataclass
class StepStats:
    """Bookkeeping of a run (wall times in seconds). ``n_*_samples`` (per step N_A and N) are
    kept only with ``ReducedSimulation(record_counts=True)`` (they grow with the run)."""

    steps: int = 0
    predictions: int = 0
    coarse_grains: int = 0
    t_predict: float = 0.0
    t_cg: float = 0.0
    t_advect: float = 0.0
    t_engine: float = 0.0
    t_classify: float = 0.0
    t_packing: float = 0.0
    packing_moved: int = 0
    packing_worst: float = 0.0
    engine_skipped: int = 0
    ratio_sum: float = 0.0
    ratio_count: int = 0
    n_resolved_samples: list = field(default_factory=list)
    n_total_samples: list = field(default_factory=list)


class ReducedSimulation:
    """Fully reduced or adaptive reduced DEM on a particle set.

    Args:
        particles: the particle state (shared with ``engine`` if one is given).
        predictor: object with ``predict(occupancy (nv,) bool, controls (nj,)) -> Prediction``
            and ``control_names`` (or ``model.control_names``).
        grid: the model's voxel grid (world or body frame).
        mode: ``"reduced"`` or ``"adaptive"`` (needs ``engine``).
        walls: walls to project particles out of (default: the engine's, else none).
        bodies: kinematic bodies (default: the engine's); needed for a body-frame grid.
        engine: a resolved DEM :class:`~granrom.core.dem.simulation.Simulation` or None.
        predict_period: s between predictions (default 0.17 world grid, 1/6 body grid).
        cfl: Courant number C (0 < C <= 1).
        outside: ``"zero"`` (default) or ``"clamp"`` (see module doc).
        outlet: outlet operation for runs without an engine (``act(sim)``), or None.
        outlet_control: control name passed to ``outlet.set_velocity`` each step (clipped at 0),
            default ``"outlet_velocity"`` when the model has it.
        occupancy_threshold: kg/m^3 for H(P) (as in training; default 0).
        on_controls: called with the controls dict at each step before anything moves (e.g.
            ``scene.set_controls`` that sets body velocities).
        eps, v0: rest / relative-speed threshold ``eps * v0`` (m/s), paper: 0.01 m/s.
        control_tolerance: re-predict early when a control changes by more than this.
        policy: :class:`granrom.core.rom.adaptive.AdaptivePolicy` for ``mode="adaptive"``.
        t0: initial simulated time, s (default: the engine's time, else 0).
        static_at_zero_control: when every control is exactly zero (outlet closed, blade
            still) the field is zero instead of the model's intercept ``b0`` (eq. 19 gives
            ``U = b0`` at J = 0, a fitting residual of order 1e-2 m/s that would make a closed
            pile creep); the force is still predicted (the blade's weight).
        record_counts: keep N_A and N of every step in ``stats`` (for plots; grows with the run).
        field_correction: ``"divergence-free"`` removes the predicted field's divergence over
            the occupied voxels at every prediction
            (:func:`granrom.core.rom.projection.divergence_free`: the reduced particles then do
            not pack closer where the model's field converges); ``"divergence-free-walls"`` the
            same with the voxels inside the scene's walls closed (no flux through them;
            :func:`granrom.core.rom.projection.solid_voxels`, world grids only);
            ``"divergence-free-outlet"`` that and the outflow through the grid's bottom set by the
            outlet's piston (``-j`` times the opened fraction of each bottom face,
            :meth:`_outlet_bottom_flux`; fully reduced with an ``outlet``); None (default) uses
            the field as predicted.
        packing: ``"relax"`` keeps the reduced particles apart after each advection
            (:func:`granrom.core.rom.kernels.packing.relax_overlaps`: overlaps above
            ``packing_overlap`` of the sum of radii removed along the line of centres, at most
            ``packing_sweeps`` Gauss-Seidel sweeps, a row moved at most ``packing_max_move`` of its
            radius per step; only overlaps among reduced rows count: the outlet's pistons and
            resolved rows neither move nor push); ``"settle"`` closes the gaps under the reduced
            particles after each advection (:func:`granrom.core.rom.kernels.packing.settle_gaps`:
            each drops straight down onto the row or wall under it, bottom-up, never below a
            world grid's bottom face, by at most the free fall over the step, ``g dt^2 / 2``
            with ``g = settle_gravity`` (m/s^2), and at most ``packing_max_move`` of the
            smallest radius; every live row supports: resolved rows
            and pistons too): where the field pulls the bulk apart toward the opening, the
            material closes up as falling grains would instead of thinning; None (default) lets
            them overlap and part as the field takes them. Both corrections act after every
            advection of the reduced rows, fully reduced or adaptive.
        outlet_boundary: an outlet (``z_outlet``, ``x_centre``, ``width``; the scene's
            :class:`~granrom.core.scene.outlet.Outlet`, with or without an engine) whose plane is
            the grid's bottom face: the field's boundary value over the opening is the outlet's
            piston, ``(0, 0, -j)`` (``j`` the ``outlet_control``), and particles in the half voxel
            above the bottom face are interpolated linearly between it and the bottom centres
            (:func:`granrom.core.rom.kernels.interp.bottom_face_values`) instead of taking the
            centres' value. Without it a particle entering the opening moves at the bottom
            centre's speed (0.22 m/s where the piston moves at 0.3), so the reduced hopper drains
            slower than the outlet does. None (default): the centres' value.

        exits: with an engine and a co-moving grid, what a reduced particle leaving the grid
            does: ``"freeze"`` (default) it stays reduced, frozen by the zero field outside;
            ``"release"`` it is resolved until at rest (the paper's rule;
            :class:`~granrom.core.rom.adaptive.AdaptiveSplit`, docs/reduced.md "Exits of the
            co-moving grid").

    ``height_map`` given to :meth:`step` is used at the predictions (the predictor period).
    """

    def __init__(self, particles: Particles, predictor, grid: GridSpec, mode: str = "reduced", *,
                 walls: Walls | None = None, bodies: KinematicBodies | None = None, engine=None,
                 predict_period: float | None = None, cfl: float = DEFAULT_CFL, outside: str | None = None,
                 outlet=None, outlet_control: str | None = "outlet_velocity", occupancy_threshold: float = 0.0,
                 on_controls: Callable[[dict], None] | None = None, eps: float = 0.01, v0: float = 1.0,
                 control_tolerance: float = 1e-9, policy=None, t0: float | None = None,
                 static_at_zero_control: bool = True, record_counts: bool = False,
                 field_correction: str | None = None, packing: str | None = None,
                 packing_overlap: float = 0.02, packing_sweeps: int = 4, packing_max_move: float = 0.5,
                 settle_gravity: float = 9.81, outlet_boundary=None, exits: str = "freeze") -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if mode == "adaptive" and engine is None:
            raise ValueError("mode='adaptive' needs a resolved DEM engine (engine=Simulation)")
        if not 0 < cfl <= 1:
            raise ValueError(f"cfl must be in (0, 1], got {cfl}")
        if engine is not None and engine.particles is not particles:
            raise ValueError("engine.particles must be the same Particles object")
        self.particles = particles
        self.grid = grid
        self.mode = mode
        self.engine = engine
        self.walls = walls if walls is not None else (engine.walls if engine is not None else Walls())
        self.bodies = bodies if bodies is not None else (getattr(engine, "bodies", None) if engine is not None else None)
        self.body_index = -1
        if grid.body is not None:
            if self.bodies is None or grid.body not in self.bodies.names:
                raise ValueError(f"grid frame {grid.frame!r} needs bodies with a body named {grid.body!r}")
            self.body_index = self.bodies.index(grid.body)
        if predict_period is None:
            predict_period = 0.17 if grid.body is None else 1.0 / 6.0
        if not predict_period > 0:
            raise ValueError(f"predict_period must be positive, got {predict_period}")
        self.predict_period = float(predict_period)
        self.cfl = float(cfl)
        outside = outside or "zero"
        if outside not in ("clamp", "zero"):
            raise ValueError(f"outside must be 'clamp' or 'zero', got {outside!r}")
        self.outside = outside
        if outlet is not None and engine is not None:
            raise ValueError("with an engine, add the outlet to the engine's operations instead")
        self.outlet = outlet
        self.occupancy_threshold = float(occupancy_threshold)
        self.on_controls = on_controls
        self.eps, self.v0 = float(eps), float(v0)
        self.control_tolerance = float(control_tolerance)
        self.static_at_zero_control = bool(static_at_zero_control)
        if field_correction not in FIELD_CORRECTIONS:
            raise ValueError(f"field_correction must be one of {FIELD_CORRECTIONS}, got {field_correction!r}")
        self.field_correction = field_correction
        if packing not in PACKINGS:
            raise ValueError(f"packing must be one of {PACKINGS}, got {packing!r}")
        if not settle_gravity > 0:
            raise ValueError(f"settle_gravity must be positive (m/s^2), got {settle_gravity}")
        if not (packing_overlap >= 0 and packing_sweeps >= 1 and packing_max_move > 0):
            raise ValueError("packing_overlap must be >= 0, packing_sweeps >= 1 and packing_max_move > 0, got "
                             f"{packing_overlap}, {packing_sweeps}, {packing_max_move}")
        self.packing = packing
        self.packing_overlap = float(packing_overlap)
        self.packing_sweeps = int(packing_sweeps)
        self.packing_max_move = float(packing_max_move)
        self.settle_gravity = float(settle_gravity)
        self._projector = None
        self._outlet_open = None
        if field_correction is not None:
            from granrom.core.rom.projection import DivergenceFree, solid_voxels

            solid = None
            if field_correction != "divergence-free" and grid.body is None and len(self.walls.normal):
                solid = solid_voxels(grid, self.walls)
            self._projector = DivergenceFree(grid.voxel_size, solid=solid)
            if field_correction == "divergence-free-outlet" and outlet is not None and grid.body is None:
                self._outlet_open = _outlet_fraction(grid, outlet)
        self._boundary_open = None  # (nx, ny) opened fraction of the bottom faces (outlet_boundary)
        if outlet_boundary is not None:
            if grid.body is not None:
                raise ValueError("outlet_boundary needs a world grid (the pile's)")
            self._boundary_open = _outlet_fraction(grid, outlet_boundary)
            if not self._boundary_open.any():
                raise ValueError("outlet_boundary: the outlet's plane is not the grid's bottom face, or its "
                                 "opening misses the grid")
        # flat bottom-face values for the interpolation, rewritten at each prediction (empty: none)
        self._bottom = np.zeros(0 if self._boundary_open is None else 3 * grid.shape[0] * grid.shape[1])
        self.skip_engine_when_all_reduced = True
        self.record_counts = bool(record_counts)
        self.t = float(t0 if t0 is not None else (engine.t if engine is not None else 0.0))
        self._exit_times: dict[int, float] = {}
        self.stats = StepStats()
        self.last_substeps = 0

        names = getattr(predictor, "control_names", None)
        if names is None:
            names = getattr(getattr(predictor, "model", None), "control_names", None)
        if names is None:
            raise ValueError("predictor must expose control_names (or model.control_names)")
        self.control_names = list(names)
        self.outlet_control = outlet_control if outlet_control in self.control_names else None
        self._predictor = predictor
        self._pending_predictor = None

        from granrom.core.cg.fields import CGFields

        nv = grid.n_voxels
        nx, ny, nz = grid.shape
        self._cg = CGFields.empty(grid)
        self._h = np.asarray(grid.voxel_size, dtype=np.float64)
        self._shape = np.asarray(grid.shape, dtype=np.int64)
        self._hmin = float(self._h.min())
        self._field = np.zeros((nx, ny, nz, 3))
        self._field_flat = self._field.reshape(nv, 3)
        self._field_lin = self._field.reshape(-1)
        self._occ = np.zeros(nv, dtype=bool)
        self._fill: np.ndarray | None = None  # fill fractions of the last occupancy (fill-feature models)
        self._force = None
        self._extrapolating = False
        self._J = np.zeros(len(self.control_names))
        self._J_pred = np.full(len(self.control_names), np.nan)
        self._t_pred = -np.inf
        self._t_occ = -np.inf  # time of the occupancy of the last prediction, s
        self._umax = 0.0
        self._zero3 = np.zeros(3)
        self._force_total = None
        self._alloc(particles.capacity)
        self.policy = None
        self.split: AdaptiveSplit | None = None
        """The engine coupling (:class:`~granrom.core.rom.adaptive.AdaptiveSplit`), with an engine."""
        if engine is not None:
            if mode == "adaptive":
                self.policy = policy if policy is not None else AdaptivePolicy(eps=eps, v0=v0)
            self.split = AdaptiveSplit(self.policy, mode == "adaptive", particles.capacity, grid, exits=exits)
        elif exits != "freeze":
            raise ValueError(f"exits={exits!r} needs an engine (the released particles are resolved)")

    # -- buffers ---------------------------------------------------------------------------
    def _alloc(self, cap: int) -> None:
        self._cap = cap
        self._mask = np.zeros(cap, dtype=np.uint8)       # rows advected by the field (no engine)
        self._inside = np.zeros(cap, dtype=np.uint8)
        self._u = np.zeros((cap, 3))                     # field at particles
        self._x0 = np.zeros((cap, 3))                    # scratch of the packing correction

    def ensure_capacity(self) -> None:
        """Resize the per-row buffers to the particle capacity (rows added since)."""
        if self.particles.capacity != self._cap:
            self._alloc(self.particles.capacity)

    # -- predictor -------------------------------------------------------------------------
    @property
    def predictor(self):
        return self._predictor

    def set_predictor(self, predictor) -> None:
        """Swap the predictor atomically: it takes effect at the start of the next step and
        forces a new prediction then. The new model must have the same grid and controls."""
        names = getattr(predictor, "control_names", None) or getattr(getattr(predictor, "model", None),
                                                                     "control_names", None)
        if names is not None and list(names) != self.control_names:
            raise ValueError(f"new predictor controls {list(names)} differ from {self.control_names}")
        g = getattr(getattr(predictor, "model", None), "grid", None)
        if g is not None and (tuple(g.shape) != tuple(self.grid.shape) or tuple(g.extent) != tuple(self.grid.extent)):
            raise ValueError("new predictor's grid differs from the simulation's grid")
        self._pending_predictor = predictor

    def controls_vector(self, controls: dict) -> np.ndarray:
        """Controls dict -> (nj,) in the model's order; missing names raise ValueError."""
        missing = [n for n in self.control_names if n not in controls]
        if missing:
            raise ValueError(f"missing controls {missing}; the model needs {self.control_names}")
        for i, n in enumerate(self.control_names):
            val = float(controls[n])
            if not math.isfinite(val):
                raise ValueError(f"control {n!r} is not finite: {val}")
            self._J[i] = val
        return self._J

    # -- geometry --------------------------------------------------------------------------
    def grid_origin(self) -> np.ndarray:
        """(3,) world lower corner of the grid now, m."""
        if self.body_index < 0:
            return np.asarray(self.grid.origin, dtype=np.float64)
        return self.grid.world_origin(self.bodies.position[self.body_index])

    def grid_velocity(self) -> np.ndarray:
        if self.body_index < 0:
            return self._zero3
        return self.bodies.velocity[self.body_index]

    def wall_velocity(self) -> np.ndarray:
        """(n_walls, 3) velocity of each wall now (its body's; static walls 0), m/s."""
        w = self.walls
        out = np.zeros((w.count, 3))
        if self.bodies is not None and w.count:
            attached = w.body >= 0
            if attached.any():
                out[attached] = self.bodies.velocity[w.body[attached]]
        return out

    # -- prediction ------------------------------------------------------------------------
    def _coarse_grain(self) -> None:
        from granrom.core.cg.fields import coarse_grain

        p = self.particles
        n = p.n
        t0 = time.perf_counter()
        coarse_grain(p.x[:n], p.v[:n], p.mass[:n], p.radius[:n], self.grid, origin=self.grid_origin(),
                     occupancy_threshold=self.occupancy_threshold, temperature=False, out=self._cg)
        self.stats.t_cg += time.perf_counter() - t0
        self.stats.coarse_grains += 1

    def predict(self, height_map: np.ndarray | None = None, occupancy_fresh: bool = True) -> None:
        """Re-evaluate the field now from the particles' occupancy (or ``height_map`` (nx, ny),
        world z in m, turned into occupancy under the surface).

        ``occupancy_fresh=False`` keeps the occupancy of the last prediction and only applies the
        current controls (the model is linear in the controls for a given occupancy, eq. 19, so
        this is what a full prediction at the last occupancy gives; no coarse-graining)."""
        needs_fill = bool(getattr(self._predictor, "needs_fill", False))
        if occupancy_fresh or not np.isfinite(self._t_occ):
            self._coarse_grain()
            if height_map is not None:
                from granrom.core.cg.fields import occupancy_from_height

                self._occ[:] = occupancy_from_height(height_map, self.grid, origin=self.grid_origin())
                if needs_fill:  # the sensed surface: the fraction of each voxel's height under it
                    self._fill = occupancy_from_height(height_map, self.grid, origin=self.grid_origin(),
                                                       mode="fraction")
            else:
                self._occ[:] = self._cg.occupancy
                if needs_fill:
                    self._fill = self._predictor.fill_of(self._cg.mass_density)
            self._t_occ = self.t
        if needs_fill and self._fill is None:
            self._fill = self._predictor.fill_of(self._cg.mass_density)  # a swapped-in fill model
        t0 = time.perf_counter()
        if needs_fill:
            out = self._predictor.predict(self._occ, self._J, fill=self._fill)
        else:
            out = self._predictor.predict(self._occ, self._J)
        self.stats.t_predict += time.perf_counter() - t0
        vel = np.asarray(out.velocity, dtype=np.float64).reshape(-1, 3)
        if vel.shape != self._field_flat.shape:
            raise ValueError(f"predictor returned velocity of shape {vel.shape}, expected {self._field_flat.shape}")
        if not np.all(np.isfinite(vel)):
            raise FloatingPointError("predictor returned a non-finite velocity field")
        if self.static_at_zero_control and not np.any(self._J):
            self._field_flat[:] = 0.0  # all controls zero: the material is at rest (see class doc)
        else:
            self._field_flat[:] = vel
            if self._projector is not None:
                bottom = None
                if self._outlet_open is not None and self.outlet_control is not None:
                    bottom = self._outlet_bottom_flux()
                self._projector(self._field, self._occ.reshape(self._field.shape[:3]), out=self._field,
                                bottom_flux=bottom)
        if self._boundary_open is not None:
            j = 0.0
            if self.outlet_control is not None:
                j = max(0.0, float(self._J[self.control_names.index(self.outlet_control)]))
            K.bottom_face_values(self._field, self._boundary_open, (0.0, 0.0, -j), out=self._bottom)
        self._force = None if out.force is None else np.asarray(out.force, dtype=np.float64).copy()
        self._extrapolating = bool(out.extrapolating)
        self._t_pred = self.t
        self._J_pred[:] = self._J
        g = self.grid_velocity()
        self._umax = max(K.max_speed(self._field), K.max_speed(self._field - g))
        if self._bottom.shape[0]:
            self._umax = max(self._umax, K.max_speed(self._bottom))
        self.stats.predictions += 1

    def _outlet_bottom_flux(self) -> np.ndarray:
        """(nx, ny) normal velocity through the grid's bottom faces for
        ``field_correction="divergence-free-outlet"``, m/s: ``-j`` times each face's opened
        fraction (the outlet's piston), NaN (keep the prediction) beside the opening."""
        j = max(0.0, float(self._J[self.control_names.index(self.outlet_control)]))
        return np.where(self._outlet_open > 0, -j * self._outlet_open, np.nan)

    def _need_prediction(self) -> str | None:
        """``"full"`` when the predictor period is over (new occupancy), ``"controls"`` when only
        the controls changed (beyond ``control_tolerance``) since the last prediction, else None."""
        if self.t - self._t_occ >= self.predict_period - 1e-12:
            return "full"
        if np.any(np.abs(self._J - self._J_pred) > self.control_tolerance):
            return "controls"
        return None

    # -- stepping --------------------------------------------------------------------------
    def step(self, dt: float, controls: dict, height_map: np.ndarray | None = None) -> ReducedFields:
        """Advance by ``dt`` seconds with the given controls; returns the fields.

        ``dt`` may exceed the CFL limit (sub-steps are taken). With an engine, the resolved
        particles are advanced by ``ceil(dt / engine.dt)`` DEM steps of the engine's own dt, so
        the simulated time advances by that multiple (``self.t`` follows the engine).
        """
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive and finite, got {dt}")
        if self._pending_predictor is not None:
            self._predictor, self._pending_predictor = self._pending_predictor, None
            self._t_pred = self._t_occ = -np.inf
        self.controls_vector(controls)
        if self.on_controls is not None:
            self.on_controls(controls)
        self.ensure_capacity()
        need = self._need_prediction()
        if need is not None:
            self.predict(height_map, occupancy_fresh=need == "full")
        if self.engine is None:
            self._step_no_engine(dt)
        else:
            self.split.step(self, dt, self.skip_engine_when_all_reduced)
            self.t = float(self.engine.t)
            self._add_contact_force()
        st = self.stats
        st.steps += 1
        na, nt = self.n_resolved, self.particles.n
        if nt:
            st.ratio_sum += na / nt
            st.ratio_count += 1
        if self.record_counts:
            st.n_resolved_samples.append(na)
            st.n_total_samples.append(nt)
        return self.fields()

    # -- the interface of the engine coupling (granrom.core.rom.adaptive.ReducedHost) ---------
    @property
    def occupancy(self) -> np.ndarray:
        """(nv,) bool occupancy of the last prediction."""
        return self._occ

    @property
    def umax(self) -> float:
        """Largest speed of the current field (also relative to the grid's motion), m/s."""
        return self._umax

    @property
    def rest_speed(self) -> float:
        """``eps * v0``, m/s: at rest (fully reduced with an engine: outside the grid)."""
        return self.eps * self.v0

    def field_at_particles(self) -> tuple[np.ndarray, np.ndarray]:
        """Interpolate the field at the live rows: ``u`` (cap, 3) m/s and ``inside`` (cap,) uint8
        (whether the row lies in the grid); views of internal buffers."""
        p = self.particles
        K.interpolate(p.x, p.n, self.grid_origin(), self._h, self._shape, self._field_lin, self.outside == "zero",
                      self._u, self._inside, self._bottom)
        return self._u, self._inside

    def advect(self, mask: np.ndarray, dt: float, rewind: bool = False) -> None:
        """Advect the rows with ``mask == 1`` ((cap,) uint8) through the frozen field for ``dt`` s.

        ``rewind``: the bodies (co-moving grid, body walls) have already moved by ``dt`` (the
        engine moved them); advect from their positions at the start of the interval."""
        p = self.particles
        w = self.walls
        n_sub = K.substeps(dt, self._umax, self._hmin, self.cfl)
        self.last_substeps = n_sub
        g = np.ascontiguousarray(self.grid_velocity())
        wvel = self.wall_velocity()
        origin = self.grid_origin()
        wp = w.point
        if rewind:
            origin = origin - g * dt
            wp = wp - wvel * dt
        t0 = time.perf_counter()
        K.advect(p.x, p.v, p.radius, mask, p.n, origin, self._h, self._shape, self._field_lin,
                 self.outside == "zero", float(dt), int(n_sub), g,
                 np.ascontiguousarray(wp), w.normal, w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided, wvel,
                 self._bottom)
        self.stats.t_advect += time.perf_counter() - t0

    def correct_packing(self, mask: np.ndarray, dt: float) -> None:
        """The packing correction of the rows with ``mask == 1`` ((cap,) uint8) after an
        advection over ``dt`` s: ``"relax"`` moves them out of their overlaps with each other,
        ``"settle"`` drops them onto what lies under them (see the class doc); none: nothing.
        Counters in ``stats`` (``packing_moved`` rows moved; ``packing_worst`` the largest
        remaining overlap (relax) or the largest mean drop of a call in radii (settle))."""
        if self.packing == "relax":
            self.relax_packing(mask)
        elif self.packing == "settle":
            self.settle_packing(mask, dt)

    def settle_packing(self, mask: np.ndarray, dt: float) -> None:
        """``packing="settle"``: drop the rows with ``mask == 1`` onto the rows and walls under
        them, by at most ``min(g dt^2 / 2, packing_max_move * r_min)`` m, on a world grid never
        below its bottom face (the pile's outlet plane: a row there is the outlet's to capture;
        dropped below it beside the pistons it fell out of the hopper past the lip)."""
        p = self.particles
        n = p.n
        if n == 0:
            return
        t0 = time.perf_counter()
        rmin = float(p.radius[:n].min())
        max_drop = min(0.5 * self.settle_gravity * dt * dt, self.packing_max_move * rmin)
        z_floor = float(self.grid_origin()[2]) if self.grid.body is None else -np.inf
        moved, total = PK.settle_gaps(p.x, p.radius, mask, n, max_drop, z_floor, *self._packing_walls())
        self.stats.t_packing += time.perf_counter() - t0
        self.stats.packing_moved += int(moved)
        if moved:
            self.stats.packing_worst = max(self.stats.packing_worst, float(total) / moved / rmin)

    def _packing_walls(self) -> tuple:
        """The walls as the packing kernels take them: points (W, 3) m, velocities (W, 3) m/s,
        normals, in-plane axes, half sizes m, one-sidedness."""
        w = self.walls
        return (np.ascontiguousarray(w.point), self.wall_velocity(), w.normal, w.axis_u, w.axis_v, w.half_u,
                w.half_v, w.one_sided)

    def relax_packing(self, mask: np.ndarray) -> None:
        """The packing correction (``packing="relax"``): move the rows with ``mask == 1``
        ((cap,) uint8) out of their overlaps with each other; counters in ``stats``."""
        p = self.particles
        t0 = time.perf_counter()
        moved, worst = PK.relax_overlaps(p.x, p.radius, mask, mask, p.n, self.packing_overlap, self.packing_sweeps,
                                         self.packing_max_move, self._x0, *self._packing_walls())
        self.stats.t_packing += time.perf_counter() - t0
        self.stats.packing_moved += int(moved)
        self.stats.packing_worst = max(self.stats.packing_worst, float(worst))

    def refresh_velocity(self, mask: np.ndarray) -> None:
        """Rows with ``mask == 1`` get the field velocity at their current position."""
        u, _ = self.field_at_particles()
        S.copy_masked(self.particles.v, u, mask, self.particles.n)

    def _add_contact_force(self) -> None:
        """With ``policy.add_contact_force``: the force output is the predicted force plus the
        engine's contact force on the grid's body."""
        if self.policy is not None and self.policy.add_contact_force and self._force is not None \
                and self.body_index >= 0:
            nf = self._force.shape[0]
            self._force_total = self._force + self.engine.bodies.contact_force[self.body_index][:nf]

    def _step_no_engine(self, dt: float) -> None:
        p = self.particles
        S.mark_reduced(p.flags, p.n, int(OUTLET), int(REDUCED), self._mask)
        self.advect(self._mask, dt)
        self.correct_packing(self._mask, dt)
        if self.outlet is not None:
            self._outlet_step(dt)
        if self.bodies is not None and self.bodies.count:
            self.bodies.position += self.bodies.velocity * dt
            w = self.walls
            att = w.body >= 0
            if att.any():
                w.point[att] = w.local_point[att] + self.bodies.position[w.body[att]]
        self.t += dt

    def _outlet_step(self, dt: float) -> None:
        """Move the outlet's particles with their velocity, then let the outlet act."""
        o = self.outlet
        p = self.particles
        if self.outlet_control is not None and hasattr(o, "set_velocity"):
            o.set_velocity(max(0.0, float(self._J[self.control_names.index(self.outlet_control)])))
        advance_flagged(p.x, p.v, p.flags, p.n, int(OUTLET), float(dt))
        crossing = self._sink_crossing_times(dt)
        o.act(_SimShim(p, self.t + dt))
        if crossing:
            t1 = self.t + dt
            ex = o.exit_times
            for i, tc in crossing.items():
                if ex.get(i) == t1:
                    ex[i] = tc

    def _sink_crossing_times(self, dt: float) -> dict[int, float]:
        """Particle id -> the time within this step at which it crossed the outlet's sink plane,
        s, for the rows the outlet is about to remove (below ``z_sink``, in the outlet or in its
        opening). A row moved at ``v_z < 0`` over the step (the piston's ``-j``, or the field's
        mean velocity for a row advected through the opening in one step) crossed at ``t + dt -
        (z_sink - z) / (-v_z)``, clamped to the step. The outlet stamps its removals with the
        time of its call, the end of the reduced step: without this the exit times of a reduced
        run would lag by half a step on average (0.08 s at the default 0.17 s step), where the
        engine's outlet acts every few DEM steps. Empty for an outlet without a sink plane."""
        o = self.outlet
        z_sink = getattr(o, "z_sink", None)
        if z_sink is None or not hasattr(o, "exit_times"):
            return {}
        p = self.particles
        n = p.n
        rows = np.flatnonzero(p.x[:n, 2] < z_sink)
        if rows.size == 0:
            return {}
        inside = (p.flags[rows] & OUTLET) != 0
        inside |= (p.x[rows, 2] < o.z_outlet) & (np.abs(p.x[rows, 0] - o.x_centre) < 0.5 * o.width)
        rows = rows[inside]
        vz = p.v[rows, 2]
        depth = z_sink - p.x[rows, 2]
        back = np.where(vz < 0.0, depth / np.maximum(-vz, 1e-300), 0.0)
        tc = self.t + dt - np.clip(back, 0.0, dt)
        return dict(zip(p.ids[rows].tolist(), tc.tolist()))

    @property
    def exit_times(self) -> dict[int, float]:
        """Particle id -> exit time, s (the outlet's record, or empty)."""
        if self.outlet is not None and hasattr(self.outlet, "exit_times"):
            return self.outlet.exit_times
        return self._exit_times

    # -- outputs ---------------------------------------------------------------------------
    @property
    def n_reduced(self) -> int:
        p = self.particles
        return int(np.count_nonzero(p.flags[: p.n] & REDUCED))

    @property
    def n_resolved(self) -> int:
        """Particles integrated by the engine (not reduced, not in the outlet); 0 without one."""
        if self.engine is None:
            return 0
        p = self.particles
        fl = p.flags[: p.n]
        return int(np.count_nonzero(((fl & REDUCED) == 0) & ((fl & OUTLET) == 0)))

    @property
    def field(self) -> np.ndarray:
        """(nv, 3) current predicted field, m/s."""
        return self._field_flat

    @property
    def force(self) -> np.ndarray | None:
        """(nf,) predicted body force of the last prediction, N (the force model; in adaptive
        mode the contact force of the resolved particles on the body is *not* added — it is in
        ``engine.bodies.reaction`` for who wants the sum)."""
        if self.policy is not None and self.policy.add_contact_force and self._force_total is not None:
            return self._force_total
        return self._force

    def surface(self) -> np.ndarray:
        """(nx, ny) surface height per grid column from the particles, m (world z)."""
        from granrom.core.cg.fields import particle_surface_height

        p = self.particles
        return particle_surface_height(p.x[: p.n], p.radius[: p.n], self.grid, origin=self.grid_origin())

    def fields(self) -> ReducedFields:
        """The output fields now (see :class:`ReducedFields`)."""
        p = self.particles
        nb = self.n_reduced
        return ReducedFields(t=self.t, velocity=self._field_flat, density=self._cg.mass_density,
                             occupancy=self._occ, surface_fn=self.surface, force=self.force,
                             extrapolating=self._extrapolating, grid_origin=self.grid_origin(),
                             n_total=p.n, n_reduced=nb, n_resolved=self.n_resolved)

    def reduction_factor(self) -> float:
        """R = mean N_A / N over the steps so far."""
        st = self.stats
        return st.ratio_sum / st.ratio_count if st.ratio_count else 0.0
