"""Adaptive reduced DEM (paper section 3.5) and the engine coupling of the reduced DEM.

With a resolved DEM engine (:class:`granrom.core.dem.simulation.Simulation`) sharing the
particle set, :class:`~granrom.core.rom.reduced.ReducedSimulation` splits the particles into

- set **A**, resolved: integrated by the engine with its own DEM step;
- set **B**, reduced: flags ``REDUCED | KINEMATIC``, velocity set to the field ``u'`` at their
  position, so the engine treats them as kinematic spheres (A collides with B as with moving
  kinematic spheres; B does not respond to contacts); their positions are advanced by the
  reduced step (CFL sub-stepped field advection with wall projection), not by the engine.

The split (:func:`granrom.core.rom.kernels.split.classify`) is re-evaluated at every reduced step with
the thresholds of :class:`AdaptivePolicy` (paper defaults for the pile). It is an object,
:class:`AdaptiveSplit`, with its own state (:class:`SplitState`: per-row scratch, the tracked
surface, the saved B positions, the release and parking counters); it talks to the
:class:`~granrom.core.rom.reduced.ReducedSimulation` that owns it only through the small
interface :class:`ReducedHost` (the field at the particles, the advection, the geometry).

One reduced step ``step(dt)`` does: re-predict if due; classify; set B velocities to the field;
remember B positions; run ``ceil(dt / engine.dt)`` engine steps (A moves, B moves as kinematic
spheres with the field velocity, so contacts A-B see them moving); put B back and advect them
with the field over the same time (sub-stepped, walls projected). If the engine reorders or
removes rows during its steps (spatial sorting, outlet), B positions are matched back by id.
When no particle is resolved (everything in B or the outlet; not with no particle at all) the
engine's contact steps are skipped: bodies, outlet particles and the clock advance kinematically and the engine's
operations act once (``ReducedSimulation.skip_engine_when_all_reduced``, default True).

Stability at the A/B interface (the 40 s pile-fill run aborted with ``UnstableTimeStepError``):

- reduced particles that the outlet captures during the engine steps become outlet particles
  (``REDUCED`` cleared) and keep the engine's motion to the sink, instead of being put back;
- a reduced particle that turns resolved is first moved out of the overlaps the reduced
  advection left (no contacts among B), down to the Hertz overlap of an impact at the engine's
  ``impact_velocity``, so the engine does not see elastic energy that no impact stored; if that
  is not possible (``AdaptivePolicy.release_keep_ratio``) it stays reduced for this step
  (:func:`granrom.core.rom.kernels.split.release_overlaps`, counters in
  :meth:`AdaptiveSplit.release_stats`).

Blade force in adaptive mode: :attr:`ReducedSimulation.force` is the force model's prediction
only. The contact force of the resolved particles on the blade is in the engine's
``bodies.reaction`` / ``contact_force``; adding it would double-count the material that the
force model already accounts for, so it is not added (``AdaptivePolicy.add_contact_force``
adds it, for experiments).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from granrom.core.dem.state import _ROW_ARRAYS, KINEMATIC, OUTLET, REDUCED, SLEEPING, Particles, Walls
from granrom.core.grid import GridSpec
from granrom.core.rom.kernels import split as S

_REDUCED_BITS = int(REDUCED | KINEMATIC)
_NONDYN_BITS = int(KINEMATIC | SLEEPING | REDUCED | OUTLET)
RELEASED = 16
"""Particle flag bit of the split (free in :mod:`granrom.core.dem.state`): with ``exits="release"``,
a reduced particle that left a co-moving grid and is resolved until it is at rest (see
:func:`granrom.core.rom.kernels.split.classify`)."""
FROZEN = 32
"""Particle flag bit of the split: with ``exits="release"``, reduced and at rest outside a co-moving
grid (zero field)."""
EXITS = ("freeze", "release")
"""Values of ``AdaptiveSplit(exits=...)``: what happens to a reduced particle that leaves a
co-moving grid (blade) -- ``"freeze"`` it stays reduced with the zero field outside (frozen where
it left); ``"release"`` it turns resolved until at rest (the paper's rule, section 3.5)."""
RELEASE_REST_ACCEL = 1.0
"""``exits="release"``: a released particle is at rest when ``|v| <= rest speed`` and its
acceleration ``|f/m + g|`` is at most this, m/s^2 (in equilibrium, not momentarily still)."""
RELEASE_OVERLAP_SPEED = 0.25
"""``exits="release"`` without a policy: the engine's kinematic overlap cap, m/s (the impact speed
whose Hertz overlap bounds a resolved-kinematic pair; released rows land on frozen ones)."""
RELEASE_SWEEPS = 8
"""Gauss-Seidel sweeps of :func:`granrom.core.rom.kernels.split.release_overlaps`."""
PARK_TRAVEL = 1.0
"""Epoch length of :func:`_step_parked`: the fastest resolved row travels at most this many
largest radii per epoch (at its current speed)."""
PARK_MAX_EPOCHS = 8
"""At most this many parking epochs per reduced step (longer epochs get a larger reach)."""
PARK_MIN_FRACTION = 0.05
"""Park only when at least this fraction of the live rows is far from every resolved row."""


@dataclass(frozen=True)
class AdaptivePolicy:
    """Thresholds of the adaptive split (paper 5.1 values as defaults).

    Attributes:
        eps, v0: relative-speed threshold ``eps * v0`` (m/s) to turn reduced (paper: 0.01 m/s).
        surface_depth: d_s, particles less than this below the tracked surface stay resolved, m
            (paper: 0.5 m). 0 disables.
        settled_speed: a resolved particle counts for the tracked surface only when it moves
            with the field to within this speed, m/s (keeps a falling stream from lifting the
            surface above the pile it falls on).
        impulse_speed: a reduced particle whose last contact impulse per mass |f| dt / m exceeds
            this (m/s) and that lacks support (empty voxel below) turns resolved; <= 0 disables.
            Needs the engine to report contact forces on kinematic particles (``Particles.f``).
        outside: ``"resolved"`` (always resolved outside the grid; pile) or ``"rest"``
            (resolved until ``|v| <= eps * v0``, then frozen at zero field; blade). Default:
            by grid frame (world -> resolved, body -> rest).
        add_contact_force: add the engine's contact force on the body to the predicted force.
        release_keep_ratio: a reduced particle turning resolved is first moved out of the
            overlaps that the reduced advection left (down to the Hertz overlap of an impact at
            the engine's ``impact_velocity``, the one its time step is sized for); if an overlap
            is still more than this many times that allowance, it stays reduced for this step.
        wall_support: a resolved particle also counts as supported when its last contact force
            carries at least half its weight (at rest on a wall with no particle below: a plateau;
            without this it stays resolved for ever).
        park_far_reduced: the engine steps run without the reduced particles that no resolved
            one can reach in the meantime (they need no contact work); see :meth:`AdaptiveSplit._step_parked`.
        kinematic_overlap_speed: a resolved particle's contact with a reduced (kinematic) one
            counts at most the overlap of an impact at this speed, m/s
            (:meth:`~granrom.core.dem.simulation.Simulation.set_kinematic_overlap_cap`); None: no
            cap. Reduced spheres follow the field whatever is in the way; where the field
            converges (a sudden outflow jump) they squeezed resolved ones to overlaps of 1.6 R*
            and launched them at 3-5 m/s. The default, 0.25 m/s (0.024 R* for the pile
            material), lies above the static load of the resolved surface layer on the bulk (a
            column of ten resting spheres) and keeps the resolved spheres' wall overlaps under an
            outflow jump within the resolved engine's (docs/reduced.md, "The cap at 0.25 m/s").
    """

    eps: float = 0.01
    v0: float = 1.0
    surface_depth: float = 0.5
    settled_speed: float = 0.5
    impulse_speed: float = 0.1
    outside: str | None = None
    add_contact_force: bool = False
    release_keep_ratio: float = 2.0
    park_far_reduced: bool = True
    wall_support: bool = True
    kinematic_overlap_speed: float | None = 0.25

    def __post_init__(self) -> None:
        if not (self.eps > 0 and self.v0 > 0):
            raise ValueError(f"eps and v0 must be positive, got {self.eps}, {self.v0}")
        if self.surface_depth < 0 or self.settled_speed < 0:
            raise ValueError("surface_depth and settled_speed must be >= 0")
        if not self.release_keep_ratio >= 1.0:
            raise ValueError(f"release_keep_ratio must be >= 1, got {self.release_keep_ratio}")
        if self.kinematic_overlap_speed is not None and not self.kinematic_overlap_speed > 0:
            raise ValueError(f"kinematic_overlap_speed must be > 0 or None, got {self.kinematic_overlap_speed}")
        if self.outside not in (None, "resolved", "rest"):
            raise ValueError(f"outside must be 'resolved' or 'rest', got {self.outside!r}")

    @property
    def threshold(self) -> float:
        """eps * v0, m/s."""
        return self.eps * self.v0


class ReducedHost(Protocol):
    """What the split needs from the reduced simulation that owns it (the whole interface).

    Attributes: ``particles`` (shared with ``engine``), ``engine`` (the resolved DEM
    :class:`~granrom.core.dem.simulation.Simulation`), ``walls``, ``grid`` (the model's grid;
    ``grid.body`` set for a co-moving grid), ``outside`` (``"zero"`` or ``"clamp"``: the field
    outside the grid), ``rest_speed`` (m/s, ``eps * v0``: at rest outside the grid without a
    policy), ``occupancy`` ((nv,) bool, the last prediction's input), ``umax`` (m/s, the largest
    field speed, also relative to the grid), ``stats`` (a
    :class:`~granrom.core.rom.reduced.StepStats`; the split adds ``t_classify``, ``t_engine``,
    ``engine_skipped``).
    """

    particles: Particles
    engine: object
    walls: Walls
    grid: GridSpec
    outside: str
    rest_speed: float
    occupancy: np.ndarray
    umax: float
    stats: object

    def grid_origin(self) -> np.ndarray:
        """(3,) world lower corner of the grid now, m."""

    def wall_velocity(self) -> np.ndarray:
        """(n_walls, 3) velocity of each wall now (its body's), m/s."""

    def field_at_particles(self) -> tuple[np.ndarray, np.ndarray]:
        """The field at the live rows: ``u`` (cap, 3) m/s and ``inside`` (cap,) uint8 (views of
        the host's buffers, valid until its next call)."""

    def ensure_capacity(self) -> None:
        """Resize the host's per-row buffers to the particle capacity."""

    def advect(self, mask: np.ndarray, dt: float, rewind: bool = False) -> None:
        """Move the rows with ``mask == 1`` (cap,) uint8 through the field for ``dt`` s (CFL
        sub-steps, walls projected); ``rewind``: the bodies moved by ``dt`` already."""

    def correct_packing(self, mask: np.ndarray, dt: float) -> None:
        """The packing correction of the rows with ``mask == 1`` after an advection over ``dt``
        s (none, relax or settle: ``ReducedSimulation(packing=...)``)."""

    def refresh_velocity(self, mask: np.ndarray) -> None:
        """Rows with ``mask == 1`` get the field velocity at their position."""


@dataclass
class ReleaseStats:
    """Counters of the overlap release at reduced -> resolved turns."""

    moved: int = 0
    kept_reduced: int = 0
    max_move: float = 0.0


@dataclass
class ParkingStats:
    """Counters of the parking of far reduced rows during the engine steps."""

    epochs: int = 0
    parked_steps: int = 0
    parked_row_steps: int = 0


def _rows(cap: int, *trailing: int, dtype=np.float64) -> np.ndarray:
    return np.zeros((cap, *trailing), dtype=dtype)


@dataclass
class SplitState:
    """The split's own state: per-row buffers sized to the particle capacity ``cap``, the
    tracked surface and the counters.

    Attributes:
        mask: (cap,) uint8 scratch: the settled rows for the tracked surface, then the rows
            advected by the field (set B).
        turned: (cap,) uint8 rows that turned reduced -> resolved at the last split.
        x0: (cap, 3) m, scratch of the overlap release.
        far: (cap,) uint8 reduced rows parked for an epoch.
        x_save: (cap, 3) m and ids_save (cap,): B positions and ids before the engine steps.
        bmask: (cap,) bool scratch of the B mask.
        surface: (nx, ny) tracked surface height per grid column, m (world).
        release, parking: the counters.
    """

    cap: int
    surface: np.ndarray
    mask: np.ndarray = None
    turned: np.ndarray = None
    x0: np.ndarray = None
    far: np.ndarray = None
    x_save: np.ndarray = None
    ids_save: np.ndarray = None
    bmask: np.ndarray = None
    release: ReleaseStats = field(default_factory=ReleaseStats)
    parking: ParkingStats = field(default_factory=ParkingStats)

    def __post_init__(self) -> None:
        self.resize(self.cap, keep=False)

    def resize(self, cap: int, keep: bool = True) -> None:
        """Buffers for ``cap`` rows; ``keep`` carries the saved B positions and ids over."""
        old = (self.x_save, self.ids_save) if keep and self.x_save is not None else None
        self.cap = int(cap)
        self.mask, self.turned, self.far = (_rows(cap, dtype=np.uint8) for _ in range(3))
        self.x0, self.x_save = _rows(cap, 3), _rows(cap, 3)
        self.ids_save = _rows(cap, dtype=np.int64)
        self.bmask = _rows(cap, dtype=bool)
        if old is not None:
            m = min(len(old[0]), cap)
            self.x_save[:m] = old[0][:m]
            self.ids_save[:m] = old[1][:m]


class AdaptiveSplit:
    """The engine coupling of a reduced simulation: the A/B split and the engine steps.

    Args:
        policy: the thresholds (:class:`AdaptivePolicy`) for the adaptive split, or None for a
            fully reduced run with an engine (reduced inside the grid; outside resolved until
            ``|v| <= host.rest_speed``, then frozen): no tracked surface, no parking, no wall
            support, release keep ratio 2.
        adaptive: True for the adaptive split (paper 3.5), False for the fully reduced one.
        capacity: particle capacity (rows) to size the buffers; ``grid``: the model's grid.
        exits: a co-moving grid's exits (:data:`EXITS`): ``"freeze"`` (default) a reduced
            particle that leaves the grid stays reduced, frozen by the zero field outside;
            ``"release"`` it turns resolved (flag :data:`RELEASED`) until at rest -- ``|v|`` at
            most the rest speed and ``|f/m + g| <= rest_accel`` (m/s^2), or put to sleep by the
            engine's sleep policy -- then frozen (flag :data:`FROZEN`) while outside. Without a
            policy it also caps the engine's kinematic overlaps at
            :data:`RELEASE_OVERLAP_SPEED` and parks the reduced rows that no resolved row can reach
            (:meth:`_step_parked`). Only where the zero field rules outside the grid (a body grid).

    One call of :meth:`step` is one reduced step with the engine (see the module doc).
    """

    def __init__(self, policy: AdaptivePolicy | None, adaptive: bool, capacity: int, grid: GridSpec,
                 exits: str = "freeze", rest_accel: float = RELEASE_REST_ACCEL) -> None:
        if adaptive and policy is None:
            raise ValueError("the adaptive split needs an AdaptivePolicy")
        self.policy = policy
        self.adaptive = bool(adaptive)
        self.state = SplitState(capacity, np.zeros(tuple(grid.shape[:2])))
        self._h = np.asarray(grid.voxel_size, dtype=np.float64)
        self._shape = np.asarray(grid.shape, dtype=np.int64)
        self._capped = None  # the engine whose kinematic overlap cap was set from the policy
        if exits not in EXITS:
            raise ValueError(f"exits must be one of {EXITS}, got {exits!r}")
        if not rest_accel > 0:
            raise ValueError(f"rest_accel must be positive, got {rest_accel}")
        self.exits = exits
        self.rest_accel = float(rest_accel)

    # -- counters ----------------------------------------------------------------------------
    def release_stats(self) -> dict:
        """Counters of the overlap release at reduced -> resolved turns (see
        :func:`granrom.core.rom.kernels.split.release_overlaps`): ``moved`` (particles moved out
        of excess overlaps), ``kept_reduced`` (turns postponed because the excess could not be
        removed), ``max_move`` (largest move, m)."""
        r = self.state.release
        return {"moved": r.moved, "kept_reduced": r.kept_reduced, "max_move": r.max_move}

    def parking_stats(self) -> dict:
        """Counters of :meth:`_step_parked`: ``epochs``, ``parked_steps`` (engine steps run with
        rows parked) and ``parked_row_steps`` (sum over those steps of the parked rows)."""
        k = self.state.parking
        return {"epochs": k.epochs, "parked_steps": k.parked_steps, "parked_row_steps": k.parked_row_steps}

    # -- the split -----------------------------------------------------------------------------
    def _ensure(self, cap: int) -> None:
        if self.state.cap != cap:
            self.state.resize(cap, keep=True)

    def classify(self, host: ReducedHost, dt: float) -> None:
        """Split the particles into A and B (flags) and set B's velocity to the field; ``dt`` s
        is the contact impulse's duration (one DEM step)."""
        p = host.particles
        n = p.n
        st = self.state
        self._ensure(p.capacity)
        org = host.grid_origin()
        h, shape = self._h, self._shape
        u, inside = host.field_at_particles()
        pol = self.policy
        nx, ny, nz = host.grid.shape
        occ3 = host.occupancy.reshape(nx, ny, nz)
        if self.adaptive:
            outside_rest = (pol.outside or ("rest" if host.grid.body is not None else "resolved")) == "rest"
            use_depth = pol.surface_depth > 0
            if use_depth:
                S.settled_mask(p.v, u, p.flags, n, pol.settled_speed, int(REDUCED), int(OUTLET), st.mask)
                S.surface_height(p.x, p.radius, st.mask, n, org, h, shape, -np.inf, st.surface)
            threshold, rest, depth, imp = pol.threshold, pol.threshold, pol.surface_depth, pol.impulse_speed
        else:  # fully reduced inside the grid; outside: resolved until at rest (then frozen)
            outside_rest, use_depth = True, False
            threshold, rest, depth, imp = np.inf, host.rest_speed, 0.0, 0.0
        S.classify(p.x, p.v, p.w, p.f, p.mass, p.radius, p.flags, n, u, inside, org, h, shape,
                   st.surface, use_depth, float(depth), float(threshold), float(imp), float(dt), occ3,
                   self.adaptive, outside_rest, float(rest), _REDUCED_BITS, int(REDUCED), int(OUTLET),
                   st.turned, self._support_accel(host), self._release_bit(), RELEASED, FROZEN,
                   float(host.engine.gravity[2]), self.rest_accel)
        sim = host.engine
        # particles that turned resolved inside overlaps left by the reduced advection: relax the
        # overlaps to what an impact at the engine's design speed gives, or keep them reduced
        w = host.walls
        moved, kept, dmax = S.release_overlaps(
            p.x, p.v, p.radius, p.mass, p.flags, n, st.turned, u, st.x0, float(sim.params.e_star),
            float(sim.impact_velocity), int(RELEASE_SWEEPS), float(pol.release_keep_ratio if pol else 2.0),
            np.ascontiguousarray(w.point), host.wall_velocity(), w.normal, w.axis_u, w.axis_v, w.half_u,
            w.half_v, w.one_sided, _NONDYN_BITS, _REDUCED_BITS, int(OUTLET))
        rel = st.release
        rel.moved += int(moved)
        rel.kept_reduced += int(kept)
        rel.max_move = max(rel.max_move, float(dmax))

    def _release_bit(self) -> int:
        """The engine's ``SLEEPING`` bit with ``exits="release"`` (the kernel's switch to the rule,
        and its test of the engine's sleep), else 0 (frozen exits)."""
        return int(SLEEPING) if self.exits == "release" else 0

    def _support_accel(self, host: ReducedHost) -> float:
        """Upward contact acceleration (m/s^2) that counts as support for a resolved particle at
        rest (half of the engine's downward gravity; 0 without a policy or wall support)."""
        pol = self.policy
        if pol is None or not pol.wall_support:
            return 0.0
        return 0.5 * max(0.0, -float(host.engine.gravity[2]))

    # -- the engine steps ----------------------------------------------------------------------
    def step(self, host: ReducedHost, dt: float, skip_when_all_reduced: bool = True) -> None:
        """One reduced step of ``dt`` s with the engine (see the module doc): classify, run
        ``ceil(dt / engine.dt)`` engine steps, put B back and advect it over the same time.
        ``skip_when_all_reduced``: without a resolved row, advance the engine kinematically."""
        sim = host.engine
        p = host.particles
        st = self.state
        n_dem = max(1, int(math.ceil(dt / sim.dt - 1e-9)))
        dt_eff = n_dem * sim.dt
        if self.policy is not None and sim is not self._capped:
            sim.set_kinematic_overlap_cap(self.policy.kinematic_overlap_speed)
            self._capped = sim
        elif self.policy is None and sim is not self._capped and self.exits == "release":
            sim.set_kinematic_overlap_cap(RELEASE_OVERLAP_SPEED)
            self._capped = sim
        t0 = time.perf_counter()
        self.classify(host, sim.dt)  # impulse of one DEM step
        host.stats.t_classify += time.perf_counter() - t0
        n = p.n
        st.x_save[:n] = p.x[:n]
        st.ids_save[:n] = p.ids[:n]
        version, n_before = p.version, n
        # the split and the field moved B rows and turned rows A or B: the engine's next half kick
        # needs the forces of this configuration, not those of its last step
        sim.refresh_forces()
        t0 = time.perf_counter()
        # (an empty particle set is stepped by the engine: that costs next to nothing and lets its
        # operations act at their own period -- an emitter filling from empty inserts every 0.02 s,
        # not once per reduced step)
        if skip_when_all_reduced and n > 0 and not np.any((p.flags[:n] & (REDUCED | OUTLET)) == 0):
            _advance_without_contacts(sim, n_dem, dt_eff)
            host.stats.engine_skipped += 1
        elif self.policy.park_far_reduced if self.policy is not None else self.exits == "release":
            self._step_parked(host, n_dem)
        else:
            sim.step(n_dem)
        host.stats.t_engine += time.perf_counter() - t0
        host.ensure_capacity()
        self._ensure(p.capacity)
        self._restore_b_positions(p, version, n_before)
        n = p.n
        fl = p.flags[:n]
        np.not_equal(fl & REDUCED, 0, out=st.bmask[:n])
        st.bmask[:n] &= (fl & OUTLET) == 0
        st.mask[:n] = st.bmask[:n]
        # advect B over the engine's elapsed time from the positions at the step start (the grid and
        # the body walls have moved already: move them back for the sub-stepped advection)
        host.advect(st.mask, dt_eff, rewind=True)
        host.correct_packing(st.mask, dt_eff)
        # B velocity: the field velocity at the new position (contact partner for the next step)
        host.refresh_velocity(st.mask)

    def _restore_b_positions(self, p: Particles, version_before: int, n_before: int) -> None:
        """Put the reduced rows back to where they were before the engine steps.

        Reduced rows that the outlet captured during the engine steps (flags ``OUTLET``) are no
        longer reduced: they lose ``REDUCED | KINEMATIC``'s ``REDUCED`` bit and keep the position
        the engine moved them to, so they go on sinking as outlet pistons. (Restoring them put
        them back above the outlet plane at every reduced step: they never reached the sink,
        piled up in the opening as an ever denser layer of overlapping kinematic spheres, and the
        resolved particles landing on it were eventually kicked out at hundreds of m/s -- the
        ``UnstableTimeStepError`` of the 40 s pile-fill run.)"""
        st = self.state
        n = p.n
        S.release_captured(p.flags, n, int(REDUCED), int(OUTLET))
        if p.version == version_before and n == n_before:
            b = (p.flags[:n] & REDUCED) != 0
            p.x[:n][b] = st.x_save[:n][b]
            return
        # rows were reordered/removed: match by id
        ids_old = st.ids_save[:n_before]
        order = np.argsort(ids_old, kind="stable")
        sorted_ids = ids_old[order]
        ids_now = p.ids[:n]
        pos = np.searchsorted(sorted_ids, ids_now)
        pos = np.minimum(pos, max(n_before - 1, 0))
        found = (n_before > 0) & (sorted_ids[pos] == ids_now) if n_before else np.zeros(n, bool)
        b = ((p.flags[:n] & REDUCED) != 0) & found
        p.x[:n][b] = st.x_save[order[pos[b]]]

    def _step_parked(self, host: ReducedHost, n_dem: int) -> None:
        """``n_dem`` engine steps with the reduced rows that no resolved row can reach taken out.

        The engine does full work for every live row (neighbour lists, pair loops, integration),
        though B-B pairs need no force and B rows are moved by the field anyway. So the steps run
        in epochs: at the start of each, the reduced rows that no resolved row can touch during
        the epoch (:func:`granrom.core.rom.kernels.split.mark_far_reduced`: farther than
        ``r_a + r_b + skin + (|v_a| + max|u'|) T + g T^2 / 2`` for an epoch of T s) are removed
        from the particle set and appended back (same ids, same values) after the epoch's steps.
        An epoch lets the fastest resolved row travel ``PARK_TRAVEL`` largest radii (at most
        ``PARK_MAX_EPOCHS`` per reduced step). Not covered: a resolved row that a collision
        within the epoch makes much faster than it was -- in a bed it is held by the reduced rows
        it touches, which are never parked. The kept rows' contact history survives: the
        removal goes through :meth:`~granrom.core.dem.simulation.Simulation.remove` (fresh lists
        follow it without a search; parked rows carry no force, so the others keep theirs); after
        the rows are put back the engine builds its lists and re-evaluates the forces once (as
        after any emitter insertion). Parked rows are reduced
        rows: put back, they are advected by the field like the others."""
        sim, p = host.engine, host.particles
        st = self.state
        g = float(np.sqrt((sim.gravity ** 2).sum()))
        left = int(n_dem)
        while left > 0:
            n = p.n
            fl = p.flags[:n]
            active = (fl & (REDUCED | OUTLET)) == 0
            if not active.any() or n == 0:
                sim.step(left)
                return
            vmax = float(np.sqrt((p.v[:n][active] ** 2).sum(axis=1).max()))
            speed = vmax + float(host.umax)
            rmax = float(p.radius[:n].max())
            k = left
            if speed * left * sim.dt > PARK_TRAVEL * rmax:
                k = max(int(PARK_TRAVEL * rmax / (speed * sim.dt)), int(np.ceil(n_dem / PARK_MAX_EPOCHS)), 1)
                k = min(k, left)
            if st.far.shape[0] != p.capacity:
                st.far = np.zeros(p.capacity, dtype=np.uint8)
            nfar = S.mark_far_reduced(p.x, p.v, p.radius, p.flags, n, k * sim.dt, float(host.umax), float(sim.skin),
                                      g, int(REDUCED), int(OUTLET), st.far)
            if nfar >= PARK_MIN_FRACTION * n:
                far = st.far[:n].astype(bool)
                saved = {name: getattr(p, name)[:n][far].copy() for name in _ROW_ARRAYS}
                sim.remove(far)
                try:
                    sim.step(k)
                finally:
                    _append_rows(p, saved)
                st.parking.parked_steps += k
                st.parking.parked_row_steps += nfar * k
            else:
                sim.step(k)
            st.parking.epochs += 1
            left -= k


def _append_rows(p: Particles, saved: dict) -> None:
    """Append the rows ``saved`` (name -> array of rows, see ``Particles``) keeping their ids."""
    k = int(saved["ids"].shape[0])
    if k == 0:
        return
    p.reserve(p.n + k)
    s = slice(p.n, p.n + k)
    for name, a in saved.items():
        getattr(p, name)[s] = a
    p.n += k
    p.version += 1


def _advance_without_contacts(sim, n_dem: int, dt_eff: float) -> None:
    """No resolved particle: nothing for the engine to integrate. Advance what it would move
    kinematically (outlet particles with their velocity, bodies and their walls), its clock, and
    let its operations act once (driver, emitter, outlet) -- instead of ``n_dem`` contact steps."""
    p = sim.particles
    n = p.n
    outlet = (p.flags[:n] & OUTLET) != 0
    if outlet.any():
        p.x[:n][outlet] += p.v[:n][outlet] * dt_eff
    b, w = sim.bodies, sim.walls
    if b.count:
        b.position += b.velocity * dt_eff
        att = w.body >= 0
        if att.any():
            w.point[att] = b.position[w.body[att]] + w.local_point[att]
        b.contact_force[:] = 0.0
    sim.t += dt_eff
    sim.step_count += n_dem
    for op in list(sim.operations):
        op.act(sim)
