"""The resolved DEM simulation: orchestrates neighbour lists, contact kernels, integration,
kinematic bodies and operations (numba kernels live in :mod:`granrom.core.dem.kernels`).

Each step (velocity Verlet): half kick + drift of particles, bodies advance with their velocity
(attached walls follow), neighbour rebuild when needed, contact forces (pairs, then walls, with
the reaction on bodies), second half kick, body reaction, optional sleeping, then operations.
"""
from __future__ import annotations

import time
from typing import Iterable

# (OMP_WAIT_POLICY is set in granrom.core.jitflags, imported by every kernel module.)

import numpy as np  # noqa: E402

from granrom.core.dem import contact_law
from granrom.core.dem.kernels import contacts as C
from granrom.core.dem.kernels import fused as F
from granrom.core.dem.kernels import integrate as I
from granrom.core.dem.kernels import neighbours as K
from granrom.core.dem.neighbour_list import NeighbourList
from granrom.core.dem.operations import steps_until
from granrom.core.dem.state import KinematicBodies, Material, Particles, Walls
from granrom.core.dem.timestep import DEFAULT_COORDINATION, UnstableTimeStepError, auto_dt, hertz_overlap, stable_dt
from granrom.core.jitflags import set_num_threads

SKIN_STEPS = 100
"""Default ``skin_steps`` of :class:`Simulation`: a row's half skin covers about 100 steps at its
speed at the build (measured on the bench's flowing collapse, 5,000 and 20,000 spheres, one
thread: 4-7 % more particle-steps/s than one skin for all rows at 50-400 steps; the settled bed
is unchanged, its rows are slow). None turns speed-scaled skins off."""

__all__ = ["Simulation", "UnstableTimeStepError"]


FUSED_BODY_STEPS = 1024
"""Largest run of :meth:`Simulation.step` in one call of the fused kernel with bodies (the
velocity table of the drivers is built per call)."""


class Simulation:
    """A resolved DEM system advancing in fixed time steps.

    Args:
        particles: the spheres (arrays may be modified by operations between steps).
        material: particle material and contact law (walls use it too, with their own friction).
        walls: planes/plates (None = no walls).
        bodies: kinematic bodies carrying walls (None = none).
        gravity: (3,) m/s^2.
        dt: time step, s; None = :meth:`auto_dt` for the smallest radius present
            (re-evaluated when smaller particles appear). A given dt above the stable limit raises
            :class:`UnstableTimeStepError`.
        dt_safety: fraction of the elastic (Rayleigh / Hertz impact) limit used for the automatic
            dt (the damped rotational limit applies as it is; :func:`~granrom.core.dem.timestep.auto_dt`).
        skin: Verlet skin, m (None = 0.4 x smallest radius at the first build).
        threads: numba threads for the parallel kernels (None = all).
        impact_velocity: characteristic impact speed for the Hertz time-step limit, m/s.
        min_radius: smallest radius to expect (m), for the automatic dt/skin when the
            simulation starts empty (e.g. filled by an emitter).
        sort_every: reorder rows by cell every this many neighbour builds (0 = never).
        move_reduced: REDUCED rows drift with their v inside ``step`` (False when the reduced
            model moves them itself).
        tangential_damping, rolling_stiffness: override the material's (None: the material's; see
            :mod:`granrom.core.dem.contact_law`).
        sleeping: optional :class:`granrom.core.dem.sleeping.SleepPolicy`.
        coordination: contacts of the caged smallest sphere in the rotational stability limit
            (:func:`granrom.core.dem.timestep.rotational_limit`).
        skin_steps: speed-scaled skins (default :data:`SKIN_STEPS`; None: one skin for all rows,
            as LAMMPS). At each neighbour build a
            row moving at |v| gets the half skin ``max(skin / 2, |v| skin_steps dt)``, at most
            ``max_skin / 2``: a falling stream or a fast flow then forces a rebuild about every
            ``skin_steps`` steps instead of every ``skin / (2 |v| dt)``, while slow rows keep the
            narrow margin (see :meth:`NeighbourList.build`). Results are those of one skin to
            round-off (the lists hold every contact either way).
        max_skin: largest pair margin of a row with ``skin_steps``, m (None: 4 x skin).
    """

    def __init__(self, particles: Particles, material: Material, walls: Walls | None = None,
                 bodies: KinematicBodies | None = None, gravity=(0.0, 0.0, -9.81), dt: float | None = None,
                 dt_safety: float = 0.2, skin: float | None = None, threads: int | None = None,
                 impact_velocity: float = 1.0, min_radius: float | None = None, sort_every: int = 20,
                 move_reduced: bool = True, tangential_damping: float | None = None,
                 rolling_stiffness: float | None = None, sleeping=None,
                 coordination: float = DEFAULT_COORDINATION, skin_steps: int | None = SKIN_STEPS,
                 max_skin: float | None = None) -> None:
        if not (0.0 < dt_safety <= 1.0):
            raise ValueError(f"dt_safety must be in (0, 1], got {dt_safety}")
        if dt is not None and not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if skin_steps is not None and not skin_steps >= 1:
            raise ValueError(f"skin_steps must be >= 1 (or None), got {skin_steps}")
        if max_skin is not None and not max_skin > 0:
            raise ValueError(f"max_skin must be > 0 (or None), got {max_skin}")
        self.skin_steps = int(skin_steps) if skin_steps is not None else None
        self.max_skin = float(max_skin) if max_skin is not None else None
        self.particles = particles
        self.material = material
        self.walls = walls if walls is not None else Walls()
        self.bodies = bodies if bodies is not None else KinematicBodies()
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3)
        self.params = contact_law.contact_parameters(material, tangential_damping, rolling_stiffness)
        self._law = self.params.law
        self.dt_safety = float(dt_safety)
        self.impact_velocity = float(impact_velocity)
        self.coordination = float(coordination)
        self.threads = set_num_threads(threads)
        self.sort_every = int(sort_every)
        self.move_reduced = bool(move_reduced)
        self.sleeping = sleeping
        self.operations: list = []
        self.t = 0.0
        self.step_count = 0
        self._user_dt = dt
        self._r_min = float(min_radius) if min_radius else np.inf
        self._limits_key: tuple | None = None  # what the step was last checked for
        self._skin = skin
        self.dt = float(dt) if dt is not None else np.nan
        self.nlist: NeighbourList | None = None
        self._forces_ok = False
        self._n_pair_contacts = 0
        self._n_wall_contacts = 0
        self._body_v_prev = self.bodies.velocity.copy()
        self._force_sums = (np.zeros((self.bodies.count, 3)), np.zeros((self.bodies.count, 3)))
        self._force_sum_steps = 0
        th = self.threads
        self._hbuf = np.zeros((th, 0, 6))
        self._pack = np.zeros((0, 12))
        self._blk = np.zeros((th, C.BLOCK_FIELDS * C.PAIR_BLOCK))
        self._blk_idx = np.zeros((th, 3, C.PAIR_BLOCK), dtype=np.int64)
        self._ft = np.zeros((0, 6))
        self._body_fbuf = self._body_tbuf = np.zeros((th, 0, 3))
        self._ncontact = np.zeros(th, dtype=np.int64)
        self._wcount = np.zeros(th, dtype=np.int64)
        self.timers = {"neighbours": 0.0, "pairs": 0.0, "walls_kick": 0.0, "integrate": 0.0, "operations": 0.0,
                       "fused_steps": 0.0}
        self.fused_steps = True
        self.follow_removals = True
        """:meth:`remove` keeps fresh neighbour lists by dropping the removed rows from them
        (False: they are built again, as after any other change of the particle set)."""
        self.reach_criterion = True
        """With one skin (``skin_steps=None``): rebuild when the two largest displacements since
        the build sum to more than the skin (:func:`granrom.core.dem.kernels.neighbours.pair_reach`;
        False: when twice the largest does, the half-skin rule of LAMMPS). Either keeps every
        touching pair listed. (Speed-scaled skins use
        :func:`~granrom.core.dem.kernels.neighbours.reach_excess`, the first rule per row.)"""
        self._update_radius_limits()
        if self._user_dt is None and not np.isfinite(self.dt):
            raise ValueError("dt=None needs particles or min_radius to set the automatic time step")

    # ------------------------------------------------------------------ setup helpers
    @property
    def skin(self) -> float:
        return float(self._skin) if self._skin else np.nan

    def stable_dt(self) -> float:
        """Hard stability limit, s, for the smallest radius seen so far
        (:func:`granrom.core.dem.timestep.stable_dt`)."""
        return stable_dt(self._r_min, self.material, self.params, self.impact_velocity, self.coordination)

    def auto_dt(self) -> float:
        """The automatic step, s, for the smallest radius seen so far
        (:func:`granrom.core.dem.timestep.auto_dt` with ``dt_safety``)."""
        return auto_dt(self._r_min, self.material, self.params, self.impact_velocity, self.dt_safety,
                       self.coordination)

    def _update_radius_limits(self) -> None:
        """Track the smallest radius seen and check or set the step for it. The limits depend only
        on that radius, the material and the contact settings, so they are evaluated again only
        when one of those changed (an eigenvalue problem each: about 0.1 ms, and this runs at every
        change of the particle set -- an outlet removal, an emitter insertion)."""
        p = self.particles
        if p.n:
            self._r_min = min(self._r_min, float(p.radius[: p.n].min()))
        if not np.isfinite(self._r_min):
            return
        if self._limits_state() == self._limits_key:
            return
        if self._skin is None:
            self._skin = 0.4 * self._r_min
        if self._user_dt is None:
            auto = self.auto_dt()
            self.dt = min(self.dt, auto) if np.isfinite(self.dt) else auto
        else:
            limit = self.stable_dt()
            if self._user_dt > limit:
                raise UnstableTimeStepError(
                    f"dt = {self._user_dt:.3g} s is above the stable limit {limit:.3g} s for radius "
                    f"{self._r_min:.3g} m (Rayleigh, Hertz and the damped rotational modes at "
                    f"{self.impact_velocity} m/s); use dt <= {limit:.3g} s (automatic: {self.auto_dt():.3g} s)")
        self._limits_key = self._limits_state()

    def _limits_state(self) -> tuple:
        """What the step limits depend on (and the step they set)."""
        return (self._r_min, id(self.material), id(self.params), self.impact_velocity, self.dt_safety,
                self.coordination, self._user_dt, self.dt)

    def set_kinematic_overlap_cap(self, speed: float | None) -> float:
        """Bound the overlap that a pair with a kinematic row (reduced particles, outlet pistons,
        sleeping rows) counts to that of a Hertz impact at ``speed`` m/s of a sphere on an equal
        kinematic sphere (R* = r/2, m* = m: ``delta / R* = (10 pi rho v^2 / E*)^(2/5)``). A
        kinematic row does not yield, so a resolved sphere driven between kinematic ones (a
        converging reduced field) would otherwise be crushed to ever deeper overlaps and shot out
        with the stored energy. Overlaps below the cap (every resting contact of a bed: 10 layers
        of 0.12 m spheres give 0.02 R*) are unchanged. ``None`` or 0 removes the cap. Returns the
        cap as a multiple of R* (inf without a cap)."""
        if speed is None or speed == 0:
            cap = np.inf
        elif not speed > 0:
            raise ValueError(f"speed must be > 0 (or None for no cap), got {speed}")
        else:  # scale-free: the overlap of a unit sphere on an equal kinematic one, per R* = 1/2
            m = self.material.density * 4.0 / 3.0 * np.pi
            cap = hertz_overlap(m, 0.5, self.params.e_star, float(speed)) / 0.5
        self._law[11] = cap
        self._forces_ok = False
        return cap

    @property
    def kinematic_overlap_cap(self) -> float:
        """The cap of :meth:`set_kinematic_overlap_cap`, a multiple of R* (inf: none)."""
        return float(self._law[11])

    def add_operation(self, op) -> None:
        """Append an operation (``op.trigger(sim) -> bool``, ``op.act(sim)``)."""
        if not (hasattr(op, "trigger") and hasattr(op, "act")):
            raise ValueError("an operation needs trigger(sim) and act(sim)")
        self.operations.append(op)

    def remove_operation(self, op) -> None:
        self.operations.remove(op)

    # ------------------------------------------------------------------ geometry of body walls
    def _place_body_walls(self) -> None:
        w = self.walls
        if w.count and self.bodies.count:
            m = w.body >= 0
            if m.any():
                w.point[m] = self.bodies.position[w.body[m]] + w.local_point[m]

    def _depth(self) -> float:
        p = self.particles
        r_max = float(p.radius[: p.n].max()) if p.n else 0.0
        return 2.0 * (2.0 * r_max + self.skin)

    # ------------------------------------------------------------------ neighbours and forces
    def _rebuild(self) -> None:
        t0 = time.perf_counter()
        p = self.particles
        if self.nlist is None:
            self.nlist = NeighbourList(self.skin)
        nl = self.nlist
        if (self.sort_every and nl.builds and nl.builds % self.sort_every == 0 and nl.version == p.version
                and nl.n == p.n and p.n > 1):
            p.permute(np.argsort(nl.cell_of, kind="stable"))
        self._depth_now = self._depth()
        nl.build(p, self.walls, self.bodies.position, self._depth_now, self._half_skins())
        self._index_lists()
        self.timers["neighbours"] += time.perf_counter() - t0

    def _half_skins(self) -> np.ndarray | None:
        """Per-row half skins (n,) m for the next build with ``skin_steps`` (else None)."""
        if self.skin_steps is None:
            return None
        p = self.particles
        n = p.n
        skin = self.skin
        cap = 0.5 * (self.max_skin if self.max_skin is not None else 4.0 * skin)
        speed = np.sqrt(np.einsum("ij,ij->i", p.v[:n], p.v[:n]))
        return np.clip(speed * (self.skin_steps * self.dt), 0.5 * skin, max(cap, 0.5 * skin))

    def _index_lists(self) -> None:
        """Work chunks and buffers derived from the current neighbour list (after a build, or
        after :func:`granrom.core.dem.restart.restore` put a saved list in place)."""
        p, nl = self.particles, self.nlist
        th, cap, n = self.threads, p.capacity, p.n
        # pair chunks (one per thread, balanced by pairs + rows) and the rows each chunk's partners
        # reach beyond its own (its halo, summed into f by the fused finish pass)
        self._bounds = K.balance_chunks(nl.start, n, th)
        self._halo_hi = K.chunk_halos(nl.start, nl.nbr, self._bounds)
        # chunks of the finish pass (halos + walls + kick), balanced by rows + wall candidates
        self._row_bounds = K.balance_chunks(4 * nl.wstart, n, th)
        self._wrow = K.csr_rows(nl.wstart, n)
        if self._hbuf.shape[1] != (cap if th > 1 else 0):
            self._hbuf = np.zeros((th, cap if th > 1 else 0, 6))
        if self._pack.shape[0] != cap:
            self._pack = np.zeros((cap, 12))
            self._ft = np.zeros((cap, 6))

    def _compute_forces(self, kick: bool = False, packed: bool = False, advance_history: bool = True) -> None:
        """Contact forces into ``particles.f``/``tq`` (and the body reactions); with ``kick`` the
        second half kick of the step is applied in the same pass. ``packed``: the pair kernel's
        row copy is fresh (``kick_drift`` wrote it and no reorder happened since).
        ``advance_history=False`` evaluates the forces of the current springs without advancing
        them by ``v_t dt`` (a re-evaluation at a configuration whose step already advanced them:
        after rows were added, removed or reordered)."""
        p, nl, prm = self.particles, self.nlist, self.params
        dt = self.dt if advance_history else 0.0
        if not advance_history and kick:
            raise ValueError("the half kick needs the step's dt")
        t0 = time.perf_counter()
        if not packed:
            I.pack_state(p.n, p.x, p.v, p.w, p.radius, p.mass, p.flags, self._pack)
        C.pair_forces(self._pack, nl.start, nl.nbr, nl.hist_t, nl.hist_r, self._bounds, self._halo_hi, self._ft,
                      self._hbuf, self._ncontact, self._blk, self._blk_idx, self._law, prm.friction,
                      prm.rolling_friction, dt)
        t1 = time.perf_counter()
        self.timers["pairs"] += t1 - t0
        w, b = self.walls, self.bodies
        if self._body_fbuf.shape[1] != b.count:
            self._body_fbuf = np.zeros((self.threads, b.count, 3))
            self._body_tbuf = np.zeros((self.threads, b.count, 3))
        g0, g1, g2 = self.gravity
        F.finish_step(self._row_bounds, self._bounds, self._halo_hi, self._ft, self._hbuf, p.x, p.v, p.w,
                      p.radius, p.mass, p.inertia, p.flags, nl.wstart, nl.widx, self._wrow, nl.whist_t, nl.whist_r,
                      w.point, w.normal, w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided, self._depth_now, w.friction,
                      w.rolling_friction, w.body, b.position, b.velocity, p.f, p.tq, self._body_fbuf,
                      self._body_tbuf, self._wcount, self._blk, self._blk_idx, self._law, dt, g0, g1, g2, kick)
        self._n_pair_contacts = int(self._ncontact.sum())
        self._n_wall_contacts = int(self._wcount.sum())
        if b.count:
            self._body_fbuf.sum(axis=0, out=b.contact_force)
            self._body_tbuf.sum(axis=0, out=b.contact_torque)
        self.timers["walls_kick"] += time.perf_counter() - t1

    def invalidate(self) -> None:
        """Mark neighbour lists and forces stale (call after changing particle or wall arrays in
        place); they are rebuilt before the next step."""
        self._forces_ok = False
        if self.nlist is not None:
            self.nlist.version = -1

    def refresh_forces(self) -> None:
        """Positions, velocities or flags were changed in place by someone else (the adaptive
        split moves its reduced rows with the field and turns rows resolved or reduced between
        engine phases): before the next step the forces are evaluated again at this
        configuration (springs not advanced), after a neighbour build only if the lists no
        longer cover it. Without this the first half kick of the next step used the forces of
        the configuration before the change."""
        self._forces_ok = False

    def _outrun_now(self) -> bool:
        """The rebuild test of the steps (:func:`~granrom.core.dem.kernels.neighbours.lists_outrun`)
        at the current positions (for a configuration changed outside the engine)."""
        p, nl = self.particles, self.nlist
        n = p.n
        if nl is None or not n:
            return False
        d = p.x[:n] - nl.x_build[:n]
        m_build = float(np.einsum("ij,ij->i", d, d).max())
        # per-row skins: no shortcut (m_over = inf), the exact per-row test decides
        m_over = np.inf if nl.half_skin.shape[0] else -np.inf
        return bool(K.lists_outrun(n, p.x, nl.x_build, m_build, m_over, self.skin, nl.half_skin,
                                   self.reach_criterion, nl.body_displacement(self.bodies.position)))

    def remove(self, mask: np.ndarray) -> np.ndarray:
        """Remove the live rows where ``mask`` (n,) is True, keeping the order of the rest;
        returns their ids.

        With :attr:`follow_removals` and fresh neighbour lists, the lists follow the removal
        (:meth:`~granrom.core.dem.neighbour_list.NeighbourList.drop_rows`) instead of being built
        again: nothing else moved, so they still hold every pair that can touch before the next
        build. If the removed rows carry no contact force (f = tq = 0: they touch no dynamic
        row), the forces of the others are those of the last step and are kept; otherwise they
        are evaluated again (springs not advanced) before the next step. (An outlet removes
        captured particles at its sink in many small batches: each was a full rebuild and a
        force evaluation.)"""
        p, nl = self.particles, self.nlist
        n = p.n
        mask = np.asarray(mask, dtype=bool)
        follow = (self.follow_removals and nl is not None and n > 0 and nl.n == n and nl.version == p.version
                  and mask.shape == (n,))
        forces_kept = follow and self._forces_ok and not (p.f[:n][mask].any() or p.tq[:n][mask].any())
        ids = p.remove(mask, keep_order=True)
        if follow and ids.shape[0]:
            t0 = time.perf_counter()
            nl.drop_rows(~mask, p.version)
            if p.n:
                self._index_lists()
            self._forces_ok = forces_kept
            self.timers["neighbours"] += time.perf_counter() - t0
        return ids

    def _prepare(self) -> None:
        """After construction or any add/remove/reorder: limits, lists and forces are fresh."""
        self._update_radius_limits()
        self._place_body_walls()
        p, nl = self.particles, self.nlist
        if p.n:
            if nl is None or nl.version != p.version or nl.n != p.n or self._outrun_now():
                self._rebuild()
            # the springs of this configuration were advanced by the step that reached it
            # (none yet at the very start: then they are zero and stay so)
            self._compute_forces(advance_history=False)
        self._forces_ok = True

    # ------------------------------------------------------------------ stepping
    def _step_once(self) -> None:
        p = self.particles
        b = self.bodies
        if b.count and self._body_v_prev.shape != b.velocity.shape:
            self._body_v_prev = b.velocity.copy()
        if not self._ready():
            self._prepare()
        dt = self.dt
        g0, g1, g2 = self.gravity
        n = p.n
        t0 = time.perf_counter()
        m_step = m_build = 0.0
        m_over = -np.inf
        if n:
            m_step, m_build, m_over = I.kick_drift(n, p.x, p.v, p.w, p.f, p.tq, p.radius, p.mass, p.inertia, p.flags,
                                                   dt, g0, g1, g2, self.nlist.x_build, self.nlist.half_skin,
                                                   self.move_reduced, self._pack)
        if b.count:
            b.position += b.velocity * dt
            self._place_body_walls()
        self.timers["integrate"] += time.perf_counter() - t0
        self._finish_step(m_step, m_build, m_over)

    def _ready(self) -> bool:
        """Neighbour lists and forces are fresh for the current rows (an empty set always is: an
        emptied hopper used to be prepared again at every step, 0.1-0.2 ms each)."""
        p = self.particles
        if not p.n:
            return self._forces_ok
        return self._forces_ok and self.nlist is not None and self.nlist.version == p.version

    def _finish_step(self, m_step: float, m_build: float, m_over: float) -> None:
        """The rest of a step after the kick-drift (its squared displacements m_step, m_build and
        excess m_over, m^2; see :func:`~granrom.core.dem.kernels.integrate.kick_drift`):
        checks, rebuild when needed, forces with the second half kick, body reactions, sleeping."""
        p = self.particles
        b = self.bodies
        dt = self.dt
        n = p.n
        if n:
            if not np.isfinite(m_step):
                raise UnstableTimeStepError(
                    f"non-finite particle state at t = {self.t:.6g} s (step {self.step_count}); dt = {dt:.3g} s "
                    "is probably too large for the contacts present")
            skin = self.skin
            if np.sqrt(m_step) > skin:
                raise UnstableTimeStepError(
                    f"a particle moved {np.sqrt(m_step):.3g} m in one step (> skin {skin:.3g} m) at t = "
                    f"{self.t:.6g} s; reduce dt (now {dt:.3g} s) or raise the skin")
            packed = True
            nl = self.nlist
            if K.lists_outrun(n, p.x, nl.x_build, m_build, m_over, skin, nl.half_skin, self.reach_criterion,
                              nl.body_displacement(b.position)):
                self._rebuild()
                packed = False  # rows may have been reordered
            self._compute_forces(kick=True, packed=packed)
        else:
            b.contact_force[:] = 0.0
            b.contact_torque[:] = 0.0
        if b.count:
            acc = (b.velocity - self._body_v_prev) / dt
            b.reaction[:] = b.mass[:, None] * (acc - self.gravity) - b.contact_force
            self._body_v_prev = b.velocity.copy()
            rs, cs = self._sums()
            rs += b.reaction
            cs += b.contact_force
        self._force_sum_steps += 1
        if self.sleeping is not None and n:
            self.sleeping.update(self, self.step_count + 1)

    def _sums(self) -> tuple[np.ndarray, np.ndarray]:
        nb = self.bodies.count
        if self._force_sums[0].shape[0] != nb:
            self._force_sums = (np.zeros((nb, 3)), np.zeros((nb, 3)))
        return self._force_sums

    def reset_body_force_sums(self) -> None:
        """Start new sums of the bodies' reaction and contact force (:meth:`body_force_sums`)."""
        rs, cs = self._sums()
        rs[:] = 0.0
        cs[:] = 0.0
        self._force_sum_steps = 0

    def body_force_sums(self) -> tuple[np.ndarray, np.ndarray, int]:
        """Sums over the steps since :meth:`reset_body_force_sums` of every body's ``reaction``
        and ``contact_force`` ((B, 3) N each, added after each step in order) and the number of
        steps: the time average over a sample without stepping one step at a time."""
        rs, cs = self._sums()
        return rs.copy(), cs.copy(), int(self._force_sum_steps)

    def _can_run_fused(self) -> bool:
        """Whole steps may run inside one kernel call (:func:`fused.run_steps`): no sleeping or
        bodies, and the lists are fresh (operations: see :meth:`step`)."""
        return (self.fused_steps and self.sleeping is None and self.bodies.count == 0
                and self.particles.n > 0 and self._ready())

    def _run_fused(self, nsteps: int) -> int:
        """Up to nsteps steps in one kernel call; returns the steps completed (the next one is
        then kicked and drifted and must be finished by :meth:`_finish_step`)."""
        p, nl, prm, w, b = self.particles, self.nlist, self.params, self.walls, self.bodies
        if self._body_fbuf.shape[1] != b.count:
            self._body_fbuf = np.zeros((self.threads, b.count, 3))
            self._body_tbuf = np.zeros((self.threads, b.count, 3))
        g0, g1, g2 = self.gravity
        t0 = time.perf_counter()
        done, m_step, m_build, m_over = F.run_steps(
            nsteps, self.skin, p.n, p.x, p.v, p.w, p.f, p.tq, p.radius, p.mass, p.inertia, p.flags, nl.x_build,
            self.move_reduced, self._pack, nl.start, nl.nbr, nl.hist_t, nl.hist_r, self._bounds, self._halo_hi,
            self._ft, self._hbuf, self._ncontact, self._blk, self._blk_idx, self._row_bounds, nl.wstart, nl.widx,
            self._wrow, nl.whist_t, nl.whist_r, w.point, w.normal, w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided,
            self._depth_now, w.friction, w.rolling_friction, w.body, b.position, b.velocity, self._body_fbuf,
            self._body_tbuf, self._wcount, self._law, prm.friction, prm.rolling_friction, self.dt, g0, g1, g2,
            self.reach_criterion, nl.half_skin)
        self.timers["fused_steps"] += time.perf_counter() - t0
        return self._after_fused(done, nsteps, m_step, m_build, m_over)

    def _after_fused(self, done: int, nsteps: int, m_step: float, m_build: float, m_over: float) -> int:
        """The bookkeeping after a fused kernel call that completed ``done`` of ``nsteps`` steps:
        counters and clock; a step that stopped early (kicked and drifted, bodies moved) is
        finished here (checks, rebuild, forces). Returns the steps taken."""
        if done:
            self._n_pair_contacts = int(self._ncontact.sum())
            self._n_wall_contacts = int(self._wcount.sum())
        for _ in range(done):
            self.t += self.dt
        self.step_count += done
        self._force_sum_steps += done
        if done < nsteps:
            self._finish_step(m_step, m_build, m_over)
            self.t += self.dt
            self.step_count += 1
            done += 1
        return done

    def _fused_drivers(self):
        """The operations split for fused steps with bodies: (drivers, others), the drivers being
        the operations that set a body's velocity every step from a profile
        (:meth:`~granrom.core.scene.trajectory.VelocityDriver.velocity_table`), the others asked
        for their next firing (one that acts every step keeps the Python-driven path)."""
        drivers, others = [], []
        for op in self.operations:
            if callable(getattr(op, "velocity_table", None)) and getattr(getattr(op, "trigger", None),
                                                                          "every_steps", None) == 1:
                drivers.append(op)
            else:
                others.append(op)
        return drivers, others

    def _can_run_fused_bodies(self) -> bool:
        """Whole steps with kinematic bodies and/or sleeping may run inside one kernel call
        (:func:`fused.run_steps_bodies`): the lists are fresh and know the bodies' positions."""
        b, nl = self.bodies, self.nlist
        return (self.fused_steps and (b.count > 0 or self.sleeping is not None) and self.particles.n > 0
                and self._ready() and nl.body_build.shape == b.position.shape
                and self._body_v_prev.shape == b.velocity.shape)

    def _run_fused_bodies(self, nsteps: int, drivers: list) -> int | None:
        """Up to nsteps steps with bodies and sleeping in one kernel call; returns the steps
        completed (as :meth:`_run_fused`), or None when a driver has no velocity table (then
        nothing ran)."""
        p, nl, prm, w, b = self.particles, self.nlist, self.params, self.walls, self.bodies
        dt = self.dt
        t = self.t
        times = np.empty(nsteps)
        for i in range(nsteps):  # the clock as the steps advance it (summed dt: the same round-off)
            t += dt
            times[i] = t
        drv_body = np.zeros(len(drivers), dtype=np.int64)
        drv_vel = np.zeros((nsteps, len(drivers), 3))
        for j, op in enumerate(drivers):
            tab = op.velocity_table(times)
            if tab is None:
                return None
            drv_body[j] = int(op.body)
            drv_vel[:, j, :] = tab
        if self._body_fbuf.shape[1] != b.count:
            self._body_fbuf = np.zeros((self.threads, b.count, 3))
            self._body_tbuf = np.zeros((self.threads, b.count, 3))
        sl = self.sleeping
        if sl is not None:
            quiet = sl.prepare(self)
            every, elapsed = int(sl.every), float(sl.every * dt)
            v_sleep, a_sleep, t_sleep, v_wake = float(sl.v_sleep), float(sl.a_sleep), float(sl.t_sleep), float(sl.v_wake)
        else:
            quiet, every, elapsed, v_sleep, a_sleep, t_sleep, v_wake = np.zeros(0), 0, 0.0, 0.0, 0.0, 0.0, 0.0
        g0, g1, g2 = self.gravity
        t0 = time.perf_counter()
        done, m_step, m_build, m_over, n_sleep = F.run_steps_bodies(
            nsteps, self.skin, p.n, p.x, p.v, p.w, p.f, p.tq, p.radius, p.mass, p.inertia, p.flags, nl.x_build,
            self.move_reduced, self._pack, nl.start, nl.nbr, nl.hist_t, nl.hist_r, self._bounds, self._halo_hi,
            self._ft, self._hbuf, self._ncontact, self._blk, self._blk_idx, self._row_bounds, nl.wstart, nl.widx,
            self._wrow, nl.whist_t, nl.whist_r, w.point, w.normal, w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided,
            self._depth_now, w.friction, w.rolling_friction, w.body, w.local_point, b.position, b.velocity, b.mass,
            nl.body_build, self._body_v_prev, b.contact_force, b.contact_torque, b.reaction, self._body_fbuf,
            self._body_tbuf, self._wcount, self._law, prm.friction, prm.rolling_friction, dt, g0, g1, g2,
            self.reach_criterion, nl.half_skin, drv_body, drv_vel, int(self.step_count), every, quiet, elapsed,
            v_sleep, a_sleep, t_sleep, v_wake, self._body_speed_buf(b.count), *self._sums())
        self.timers["fused_steps"] += time.perf_counter() - t0
        if n_sleep >= 0:
            sl.n_sleeping = int(n_sleep)
        return self._after_fused(done, nsteps, m_step, m_build, m_over)

    def _body_speed_buf(self, nb: int) -> np.ndarray:
        buf = getattr(self, "_bspeed", None)
        if buf is None or buf.shape[0] != nb:
            buf = self._bspeed = np.zeros(nb)
        return buf

    def step(self, n: int = 1) -> None:
        """Advance ``n`` DEM steps; operations act after each step when their trigger fires.

        Without sleeping or bodies, runs of steps between neighbour rebuilds go through one
        kernel call (:func:`granrom.core.dem.kernels.fused.run_steps`; set ``fused_steps = False``
        to drive every step from Python, e.g. for the per-phase timers). With operations, a run
        ends at the next step after which a trigger can fire
        (:func:`granrom.core.dem.operations.steps_until`: an outlet every 5 steps gives runs of
        5), and the triggers are asked after the run as after any step: none can fire before a
        run's last step, so the trajectory and the operations' acts are those of every step
        driven from Python.
        """
        set_num_threads(self.threads)
        left = int(n)
        while left > 0:
            if left > 1 and self._can_run_fused():
                k = min(left, steps_until(self.operations, self)) if self.operations else left
                if k >= 2:
                    left -= self._run_fused(k)
                    self._act_operations()
                    continue
            elif left > 1 and self._can_run_fused_bodies():
                drivers, others = self._fused_drivers()
                # at most FUSED_BODY_STEPS per call: the drivers' table is built for the whole run,
                # and a run ends at every neighbour rebuild (a long step(n) would rebuild it each time)
                k = min(left, FUSED_BODY_STEPS, steps_until(others, self) if others else left)
                if k >= 2:
                    done = self._run_fused_bodies(k, drivers)
                    if done is not None:
                        left -= done
                        self._act_operations()
                        continue
            self._step_once()
            self.t += self.dt
            self.step_count += 1
            left -= 1
            self._act_operations()

    def _act_operations(self) -> None:
        """Let every operation whose trigger fires now act (in order)."""
        if not self.operations:
            return
        t0 = time.perf_counter()
        for op in self.operations:
            if op.trigger(self):
                op.act(self)
        self.timers["operations"] += time.perf_counter() - t0

    def run(self, duration: float, progress: bool = False) -> int:
        """Advance by ``duration`` seconds (rounded to whole steps); returns the steps taken."""
        if duration < 0:
            raise ValueError(f"duration must be >= 0, got {duration}")
        if not np.isfinite(self.dt):
            self._prepare()
        steps = int(round(duration / self.dt))
        if not progress:
            self.step(steps)
            return steps
        from tqdm import tqdm

        chunk = max(1, steps // 200)
        with tqdm(total=steps, unit="step", desc="DEM") as bar:
            done = 0
            while done < steps:
                k = min(chunk, steps - done)
                self.step(k)
                done += k
                bar.update(k)
                bar.set_postfix(n=self.particles.n, refresh=False)
        return steps

    # ------------------------------------------------------------------ diagnostics
    def contacts_per_particle(self) -> float:
        """(2 x touching pairs + wall contacts) / live particles, at the last force evaluation."""
        n = self.particles.n
        if n == 0:
            return 0.0
        if not self._forces_ok:
            self._prepare()
        return (2.0 * self._n_pair_contacts + self._n_wall_contacts) / n

    @property
    def n_contacts(self) -> tuple[int, int]:
        """(touching particle pairs, particle-wall contacts) at the last force evaluation."""
        return self._n_pair_contacts, self._n_wall_contacts

    def kinetic_energy(self) -> float:
        """Translational + rotational kinetic energy of the live rows, J."""
        p = self.particles
        s = slice(0, p.n)
        return float(0.5 * (p.mass[s] * (p.v[s] ** 2).sum(1)).sum() + 0.5 * (p.inertia[s] * (p.w[s] ** 2).sum(1)).sum())

    def operations_of(self, cls) -> Iterable:
        return [op for op in self.operations if isinstance(op, cls)]
