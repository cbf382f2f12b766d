"""Adaptive reduced DEM (paper section 3.5) and the engine coupling of the reduced DEM.

With a resolved DEM engine (:class:`granrom.core.dem.simulation.Simulation`) sharing the
particle set, :class:`~granrom.core.rom.reduced.ReducedSimulation` splits the particles into

- set **A**, resolved: integrated by the engine with its own DEM step;
- set **B**, reduced: flags ``REDUCED | KINEMATIC``, velocity set to the field ``u'`` at their
  position, so the engine treats them as kinematic spheres (A collides with B as with moving
  kinematic spheres; B does not respond to contacts); their positions are advanced by the
  reduced step (CFL sub-stepped field advection with wall projection), not by the engine.

The split (:func:`granrom.core.rom.kernels.split.classify`) is re-evaluated at every reduced step with
the thresholds of :class:`AdaptivePolicy` (paper defaults for the pile).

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
  (:func:`granrom.core.rom.kernels.split.release_overlaps`, counters in :func:`release_stats`).

Blade force in adaptive mode: :attr:`ReducedSimulation.force` is the force model's prediction
only. The contact force of the resolved particles on the blade is in the engine's
``bodies.reaction`` / ``contact_force``; adding it would double-count the material that the
force model already accounts for, so it is not added (``AdaptivePolicy.add_contact_force``
adds it, for experiments).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from granrom.core.dem import state as _state
from granrom.core.dem.state import KINEMATIC, OUTLET, REDUCED, SLEEPING
from granrom.core.rom.kernels import interp as K
from granrom.core.rom.kernels import split as S

_REDUCED_BITS = int(REDUCED | KINEMATIC)
_ROW_NAMES = tuple(getattr(_state, "_ROW_ARRAYS", ("x", "v", "w", "f", "tq", "radius", "mass", "inertia", "ids",
                                                    "flags")))
"""The per-row arrays of :class:`~granrom.core.dem.state.Particles` (parked and put back)."""
_NONDYN_BITS = int(KINEMATIC | SLEEPING | REDUCED | OUTLET)
RELEASE_SWEEPS = 8
"""Gauss-Seidel sweeps of :func:`granrom.core.rom.kernels.split.release_overlaps`."""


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
            one can reach in the meantime (they need no contact work); see ``_step_parked``.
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

    def __post_init__(self) -> None:
        if not (self.eps > 0 and self.v0 > 0):
            raise ValueError(f"eps and v0 must be positive, got {self.eps}, {self.v0}")
        if self.surface_depth < 0 or self.settled_speed < 0:
            raise ValueError("surface_depth and settled_speed must be >= 0")
        if not self.release_keep_ratio >= 1.0:
            raise ValueError(f"release_keep_ratio must be >= 1, got {self.release_keep_ratio}")
        if self.outside not in (None, "resolved", "rest"):
            raise ValueError(f"outside must be 'resolved' or 'rest', got {self.outside!r}")

    @property
    def threshold(self) -> float:
        """eps * v0, m/s."""
        return self.eps * self.v0


def _classify(rsim, dt: float) -> None:
    """Split the particles into A and B (flags) and set B's velocity to the field."""
    p = rsim.particles
    n = p.n
    org = rsim.grid_origin()
    zero = rsim.outside == "zero"
    K.interpolate(p.x, n, org, rsim._h, rsim._shape, rsim._field_lin, zero, rsim._u, rsim._inside)
    pol = rsim.policy
    nx, ny, nz = rsim.grid.shape
    occ3 = rsim._occ.reshape(nx, ny, nz)
    if rsim.mode == "adaptive":
        outside_rest = (pol.outside or ("rest" if rsim.grid.body is not None else "resolved")) == "rest"
        use_depth = pol.surface_depth > 0
        if use_depth:
            S.settled_mask(p.v, rsim._u, p.flags, n, pol.settled_speed, int(REDUCED), int(OUTLET), rsim._mask)
            S.surface_height(p.x, p.radius, rsim._mask, n, org, rsim._h, rsim._shape, -np.inf, rsim._surface)
        threshold, rest, depth, imp = pol.threshold, pol.threshold, pol.surface_depth, pol.impulse_speed
    else:  # fully reduced inside the grid; outside: resolved until at rest (then frozen)
        outside_rest, use_depth = True, False
        threshold, rest, depth, imp = np.inf, rsim.eps * rsim.v0, 0.0, 0.0
    buf = _buffers(rsim)
    S.classify(p.x, p.v, p.w, p.f, p.mass, p.radius, p.flags, n, rsim._u, rsim._inside, org, rsim._h, rsim._shape,
               rsim._surface, use_depth, float(depth), float(threshold), float(imp), float(dt), occ3,
               rsim.mode == "adaptive", outside_rest, float(rest), _REDUCED_BITS, int(REDUCED), int(OUTLET),
               buf["turned"], _support_accel(rsim))
    sim = rsim.engine
    if sim is not None:
        # particles that turned resolved inside overlaps left by the reduced advection: relax the
        # overlaps to what an impact at the engine's design speed gives, or keep them reduced
        w = rsim.walls
        moved, kept, dmax = S.release_overlaps(
            p.x, p.v, p.radius, p.mass, p.flags, n, buf["turned"], rsim._u, buf["x0"], float(sim.params.e_star),
            float(sim.impact_velocity), int(RELEASE_SWEEPS), float(pol.release_keep_ratio if pol else 2.0),
            np.ascontiguousarray(w.point), rsim._wall_velocity(), w.normal, w.axis_u, w.axis_v, w.half_u,
            w.half_v, w.one_sided, _NONDYN_BITS, _REDUCED_BITS, int(OUTLET))
        rel = buf["release"]
        rel["moved"] += int(moved)
        rel["kept_reduced"] += int(kept)
        rel["max_move"] = max(rel["max_move"], float(dmax))


def _support_accel(rsim) -> float:
    """Upward contact acceleration (m/s^2) that counts as support for a resolved particle at rest
    (half of the engine's downward gravity; 0 without an engine or policy)."""
    sim, pol = rsim.engine, rsim.policy
    if sim is None or pol is None or not pol.wall_support:
        return 0.0
    return 0.5 * max(0.0, -float(sim.gravity[2]))


def _buffers(rsim) -> dict:
    """Per-row scratch of the split, sized to the particle capacity (kept on ``rsim``)."""
    cap = rsim.particles.capacity
    buf = getattr(rsim, "_adaptive_buf", None)
    if buf is None:
        buf = {"release": {"moved": 0, "kept_reduced": 0, "max_move": 0.0}}
        rsim._adaptive_buf = buf
    if "turned" not in buf or buf["turned"].shape[0] != cap:
        buf["turned"] = np.zeros(cap, dtype=np.uint8)
        buf["x0"] = np.zeros((cap, 3))
    return buf


def release_stats(rsim) -> dict:
    """Counters of the overlap release at reduced -> resolved turns (see
    :func:`granrom.core.rom.kernels.split.release_overlaps`): ``moved`` (particles moved out of
    excess overlaps), ``kept_reduced`` (turns postponed because the excess could not be
    removed), ``max_move`` (largest move, m)."""
    return dict(_buffers(rsim)["release"])


def parking_stats(rsim) -> dict:
    """Counters of :func:`_step_parked`: ``epochs``, ``parked_steps`` (engine steps run with rows
    parked) and ``parked_row_steps`` (sum over those steps of the parked rows)."""
    b = _buffers(rsim)
    return {"epochs": int(b.get("epochs", 0)), "parked_steps": int(b.get("parked_steps", 0)),
            "parked_row_steps": int(b.get("parked_rows", 0))}


def _restore_b_positions(rsim, version_before: int, n_before: int) -> None:
    """Put the reduced rows back to where they were before the engine steps.

    Reduced rows that the outlet captured during the engine steps (flags ``OUTLET``) are no
    longer reduced: they lose ``REDUCED | KINEMATIC``'s ``REDUCED`` bit and keep the position the
    engine moved them to, so they go on sinking as outlet pistons. (Restoring them put them back
    above the outlet plane at every reduced step: they never reached the sink, piled up in the
    opening as an ever denser layer of overlapping kinematic spheres, and the resolved particles
    landing on it were eventually kicked out at hundreds of m/s -- the ``UnstableTimeStepError``
    of the 40 s pile-fill run.)"""
    p = rsim.particles
    n = p.n
    S.release_captured(p.flags, n, int(REDUCED), int(OUTLET))
    if p.version == version_before and n == n_before:
        b = (p.flags[:n] & REDUCED) != 0
        p.x[:n][b] = rsim._x_save[:n][b]
        return
    # rows were reordered/removed: match by id
    ids_old = rsim._ids_save[:n_before]
    order = np.argsort(ids_old, kind="stable")
    sorted_ids = ids_old[order]
    ids_now = p.ids[:n]
    pos = np.searchsorted(sorted_ids, ids_now)
    pos = np.minimum(pos, max(n_before - 1, 0))
    found = (n_before > 0) & (sorted_ids[pos] == ids_now) if n_before else np.zeros(n, bool)
    b = ((p.flags[:n] & REDUCED) != 0) & found
    p.x[:n][b] = rsim._x_save[order[pos[b]]]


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


PARK_TRAVEL = 1.0
"""Epoch length of :func:`_step_parked`: the fastest resolved row travels at most this many
largest radii per epoch (at its current speed)."""
PARK_MAX_EPOCHS = 8
"""At most this many parking epochs per reduced step (longer epochs get a larger reach)."""
PARK_MIN_FRACTION = 0.05
"""Park only when at least this fraction of the live rows is far from every resolved row."""


def _append_rows(p, saved: dict) -> None:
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


def _step_parked(rsim, n_dem: int) -> None:
    """``n_dem`` engine steps with the reduced rows that no resolved row can reach taken out.

    The engine does full work for every live row (neighbour lists, pair loops, integration),
    though B-B pairs need no force and B rows are moved by the field anyway. So the steps run
    in epochs: at the start of each, the reduced rows that no resolved row can touch during the
    epoch (:func:`granrom.core.rom.kernels.split.mark_far_reduced`: farther than
    ``r_a + r_b + skin + (|v_a| + max|u'|) T + g T^2 / 2`` for an epoch of T s) are removed from
    the particle set and appended back (same ids, same values) after the epoch's steps. An epoch
    lets the fastest resolved row travel ``PARK_TRAVEL`` largest radii (at most
    ``PARK_MAX_EPOCHS`` per reduced step). Not covered: a resolved row that a collision within
    the epoch makes much faster than it was -- in a bed it is held by the reduced rows it
    touches, which are never parked. The kept rows' contact history survives (the neighbour list
    carries it over by id); the engine re-evaluates the forces once when the set changes (as
    after any emitter insertion or outlet removal). Parked rows are reduced rows: put back, they
    are advected by the field like the others."""
    sim, p = rsim.engine, rsim.particles
    buf = _buffers(rsim)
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
        speed = vmax + float(rsim._umax)
        rmax = float(p.radius[:n].max())
        k = left
        if speed * left * sim.dt > PARK_TRAVEL * rmax:
            k = max(int(PARK_TRAVEL * rmax / (speed * sim.dt)), int(np.ceil(n_dem / PARK_MAX_EPOCHS)), 1)
            k = min(k, left)
        if buf.get("far") is None or buf["far"].shape[0] != p.capacity:
            buf["far"] = np.zeros(p.capacity, dtype=np.uint8)
        nfar = S.mark_far_reduced(p.x, p.v, p.radius, p.flags, n, k * sim.dt, float(rsim._umax), float(sim.skin), g,
                                  int(REDUCED), int(OUTLET), buf["far"])
        if nfar >= PARK_MIN_FRACTION * n:
            far = buf["far"][:n].astype(bool)
            saved = {name: getattr(p, name)[:n][far].copy() for name in _ROW_NAMES}
            p.remove(far)
            try:
                sim.step(k)
            finally:
                _append_rows(p, saved)
            buf["parked_steps"] = buf.get("parked_steps", 0) + k
            buf["parked_rows"] = buf.get("parked_rows", 0) + nfar * k
        else:
            sim.step(k)
        buf["epochs"] = buf.get("epochs", 0) + 1
        left -= k


def engine_step(rsim, dt: float) -> None:
    """One reduced step of ``dt`` s with the engine (see module doc). Called by
    :meth:`ReducedSimulation.step`; ``rsim.t`` follows the engine's time."""
    sim = rsim.engine
    p = rsim.particles
    n_dem = max(1, int(math.ceil(dt / sim.dt - 1e-9)))
    dt_eff = n_dem * sim.dt
    t0 = time.perf_counter()
    _classify(rsim, sim.dt)  # impulse of one DEM step
    rsim.stats.t_classify += time.perf_counter() - t0
    n = p.n
    rsim._x_save[:n] = p.x[:n]
    rsim._ids_save[:n] = p.ids[:n]
    version, n_before = p.version, n
    t0 = time.perf_counter()
    # (an empty particle set is stepped by the engine: that costs next to nothing and lets its
    # operations act at their own period -- an emitter filling from empty inserts every 0.02 s,
    # not once per reduced step)
    if rsim.skip_engine_when_all_reduced and n > 0 and not np.any((p.flags[:n] & (REDUCED | OUTLET)) == 0):
        _advance_without_contacts(sim, n_dem, dt_eff)
        rsim.stats.engine_skipped += 1
    elif rsim.policy is not None and rsim.policy.park_far_reduced:
        _step_parked(rsim, n_dem)
    else:
        sim.step(n_dem)
    rsim.stats.t_engine += time.perf_counter() - t0
    rsim._ensure_capacity_keep()
    _restore_b_positions(rsim, version, n_before)
    n = p.n
    fl = p.flags[:n]
    np.not_equal(fl & REDUCED, 0, out=rsim._bmask_bool[:n])
    rsim._bmask_bool[:n] &= (fl & OUTLET) == 0
    rsim._mask[:n] = rsim._bmask_bool[:n]
    # advect B over the engine's elapsed time from the positions at the step start (the grid and
    # the body walls have moved already: move them back for the sub-stepped advection)
    rsim._advect_masked(dt_eff, rewind=True)
    # B velocity: the field velocity at the new position (contact partner for the next step)
    rsim._refresh_b_velocity()
    rsim.t = float(sim.t)
    if rsim.policy is not None and rsim.policy.add_contact_force and rsim._force is not None \
            and rsim.body_index >= 0:
        nf = rsim._force.shape[0]
        rsim._force_total = rsim._force + sim.bodies.contact_force[rsim.body_index][:nf]
