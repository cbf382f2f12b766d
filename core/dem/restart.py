"""Exact restarts: the engine state beyond the particle rows, saved with a state file.

A :class:`~granrom.core.dem.simulation.Simulation` advanced N steps, saved
(:func:`granrom.core.dem.snapshot.save_state`), loaded into a new Simulation and advanced M
steps follows the uninterrupted N + M step run to round-off (bit for bit on the same machine and
thread count). Besides the particle rows of the snapshot (x, v, w, radius, mass, ids, flags, in
row order) that needs:

- the contact history: the tangential and rolling springs (m) of every pair and wall contact,
  aligned with the Verlet neighbour list they belong to, so the list itself is kept: its CSR
  arrays, the positions of its last build (the rebuild criterion) and its build count (rows are
  re-sorted every ``sort_every`` builds);
- the forces of the last evaluation ``f``, ``tq`` (the next step's first half kick uses them)
  and the moments of inertia;
- the clock (t s, step count, dt s), the skin (m), the smallest radius seen (m, sets the
  automatic dt), the wall search depth (m), the body velocities of the previous step (the
  reaction's acceleration term) and the sleeping policy's quiet timers (s, by particle id).

Not part of the engine, so not kept: the state of operations (emitter queue and random
generator, trigger phases, outlet logs); a scene rebuilt from a state starts those afresh.

HDF5 layout: group ``/restart`` of a state file, attributes ``version`` (1), ``t``, ``step``,
``dt``, ``skin``, ``r_min``, ``depth``, ``builds``, ``fresh`` (lists matched the rows when
saved), ``wall_names`` (JSON list), ``threads`` (informational), ``sleep_n``; datasets ``f``,
``tq`` (n, 3), ``inertia`` (n,), ``body_v_prev`` (B, 3) and, when a list exists, ``nl/start``,
``nl/nbr``, ``nl/hist_t``, ``nl/hist_r``, ``nl/wstart``, ``nl/widx``, ``nl/whist_t``,
``nl/whist_r``, ``nl/ids``, ``nl/x_build`` (n_build, 3), ``nl/body_build`` (B, 3),
``nl/cell_of``; with a sleeping policy ``sleep/quiet`` (s) and ``sleep/ids``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import h5py
import numpy as np

from granrom.core.dem.neighbour_list import NeighbourList

VERSION = 1
_NL = ("start", "nbr", "hist_t", "hist_r", "wstart", "widx", "whist_t", "whist_r", "ids", "cell_of", "body_build")


@dataclass
class RestartState:
    """What :func:`restore` needs beyond the particle rows (see the module docstring).

    Attributes:
        t: time, s. step: step count. dt: time step, s. skin: Verlet skin, m (nan: none yet).
        r_min: smallest radius seen, m. depth: wall search depth of the last build, m.
        builds: neighbour builds so far. fresh: the list matched the rows when saved.
        wall_names: names of the walls the wall history refers to, in order.
        f, tq: (n, 3) last forces N / torques N m. inertia: (n,) kg m^2.
        body_v_prev: (B, 3) body velocities of the previous step, m/s.
        nlist: the list's arrays (``start``, ``nbr``, ``hist_t``, ... ``x_build`` (n_build, 3))
            or None before the first build.
        sleep_quiet, sleep_ids: the sleeping policy's quiet times (s) by particle id, or None.
        sleep_n: sleeping rows at the last update.
    """

    t: float
    step: int
    dt: float
    skin: float
    r_min: float
    depth: float
    builds: int
    fresh: bool
    wall_names: list[str]
    f: np.ndarray
    tq: np.ndarray
    inertia: np.ndarray
    body_v_prev: np.ndarray
    nlist: dict[str, np.ndarray] | None = None
    sleep_quiet: np.ndarray | None = None
    sleep_ids: np.ndarray | None = None
    sleep_n: int = 0
    threads: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def of(cls, sim: Any) -> "RestartState":
        """Copy the engine state of ``sim`` (a Simulation) that the particle rows do not hold."""
        p, nl = sim.particles, sim.nlist
        n = p.n
        arrays = None
        if nl is not None and nl.builds:
            arrays = {k: np.array(getattr(nl, k), copy=True) for k in _NL}
            arrays["x_build"] = np.array(nl.x_build[: nl.n], copy=True)
            if nl.half_skin.shape[0]:
                arrays["half_skin"] = np.array(nl.half_skin, copy=True)
        pol = sim.sleeping
        quiet = ids = None
        if pol is not None and getattr(pol, "_quiet", None) is not None and pol._quiet.shape[0]:
            quiet, ids = pol._quiet.copy(), pol._ids.copy()
        return cls(t=float(sim.t), step=int(sim.step_count), dt=float(sim.dt), skin=float(sim.skin),
                   r_min=float(sim._r_min), depth=float(getattr(sim, "_depth_now", np.nan)),
                   builds=int(nl.builds) if nl is not None else 0, fresh=bool(sim._ready()),
                   wall_names=list(sim.walls.names), f=p.f[:n].copy(), tq=p.tq[:n].copy(),
                   inertia=p.inertia[:n].copy(), body_v_prev=np.array(sim._body_v_prev, dtype=np.float64),
                   nlist=arrays, sleep_quiet=quiet, sleep_ids=ids,
                   sleep_n=int(getattr(pol, "n_sleeping", 0)) if pol is not None else 0, threads=int(sim.threads))

    # ------------------------------------------------------------------ HDF5
    def write(self, group: h5py.Group) -> None:
        """Write into ``group`` (the state file's ``/restart``); history arrays gzip-compressed."""
        a = group.attrs
        a["version"] = VERSION
        for k in ("t", "dt", "skin", "r_min", "depth"):
            a[k] = float(getattr(self, k))
        for k in ("step", "builds", "sleep_n", "threads"):
            a[k] = int(getattr(self, k))
        a["fresh"] = bool(self.fresh)
        a["wall_names"] = json.dumps(self.wall_names)
        for k in ("f", "tq", "inertia", "body_v_prev"):
            group.create_dataset(k, data=getattr(self, k))
        if self.nlist is not None:
            g = group.create_group("nl")
            for k, v in self.nlist.items():
                big = v.size > 4096
                g.create_dataset(k, data=v, compression="gzip" if big else None, compression_opts=4 if big else None)
        if self.sleep_quiet is not None:
            s = group.create_group("sleep")
            s.create_dataset("quiet", data=self.sleep_quiet)
            s.create_dataset("ids", data=self.sleep_ids)

    @classmethod
    def read(cls, group: h5py.Group) -> "RestartState":
        a = group.attrs
        version = int(a.get("version", 0))
        if version != VERSION:
            raise ValueError(f"{group.file.filename}: restart data version {version}, this granrom reads {VERSION}")
        nl = {k: v[()] for k, v in group["nl"].items()} if "nl" in group else None
        sleep = group.get("sleep")
        return cls(t=float(a["t"]), step=int(a["step"]), dt=float(a["dt"]), skin=float(a["skin"]),
                   r_min=float(a["r_min"]), depth=float(a["depth"]), builds=int(a["builds"]), fresh=bool(a["fresh"]),
                   wall_names=list(json.loads(a["wall_names"])), f=group["f"][()], tq=group["tq"][()],
                   inertia=group["inertia"][()], body_v_prev=group["body_v_prev"][()], nlist=nl,
                   sleep_quiet=sleep["quiet"][()] if sleep is not None else None,
                   sleep_ids=sleep["ids"][()] if sleep is not None else None, sleep_n=int(a.get("sleep_n", 0)),
                   threads=int(a.get("threads", 0)))


def restore(sim: Any, info: dict[str, Any], history: bool = True) -> None:
    """Continue ``sim`` from a loaded state: clock, and (``history``) the contact state.

    Args:
        sim: a new Simulation built on the particles and bodies returned by
            :func:`granrom.core.dem.snapshot.load_state`, with the same material, walls (same
            names, same order), gravity and options as the saved run, before its first step.
        info: the ``info`` dict of ``load_state``; its ``"restart"`` entry (a
            :class:`RestartState`, or None for a file written before restarts were exact) is
            applied.
        history: False restores only the clock (t, step count): the springs then start from zero.

    Without restart data (older state files) only ``t`` and the step count are set: the contact
    history is empty and rebuilds within a few steps of a settled state. The time step of the
    saved run is kept unless ``sim`` was given its own ``dt``. Bit-for-bit continuation also needs
    the same thread count (the pair work is split per thread).
    """
    rs: RestartState | None = info.get("restart")
    sim.t = float(info.get("t", sim.t) if rs is None else rs.t)
    sim.step_count = int(info.get("step", sim.step_count) if rs is None else rs.step)
    if rs is None or not history:
        sim.invalidate()
        return
    p = sim.particles
    n = p.n
    if rs.f.shape[0] != n:
        raise ValueError(f"restart data for {rs.f.shape[0]} particles, the simulation has {n}")
    if rs.nlist is not None and list(sim.walls.names) != rs.wall_names:
        raise ValueError(f"the saved contact history refers to walls {rs.wall_names}, this simulation has "
                         f"{list(sim.walls.names)}; build it with the same walls or restore(..., history=False)")
    if rs.body_v_prev.shape != sim.bodies.velocity.shape:
        raise ValueError(f"restart data for {rs.body_v_prev.shape[0]} bodies, the simulation has {sim.bodies.count}")
    if sim._user_dt is None:
        sim.dt = rs.dt
    if np.isfinite(rs.r_min):
        sim._r_min = min(sim._r_min, rs.r_min)
    sim._body_v_prev = rs.body_v_prev.copy()
    p.f[:n], p.tq[:n], p.inertia[:n] = rs.f, rs.tq, rs.inertia
    pol = sim.sleeping
    if pol is not None and rs.sleep_quiet is not None:
        pol._quiet, pol._ids, pol._version = rs.sleep_quiet.copy(), rs.sleep_ids.copy(), p.version
        pol.n_sleeping = rs.sleep_n
    if rs.nlist is None:
        sim.invalidate()
        return
    nl = NeighbourList(rs.skin)
    for k in _NL:
        setattr(nl, k, np.ascontiguousarray(rs.nlist[k]))
    xb = rs.nlist["x_build"]
    nl.x_build = np.zeros((max(p.capacity, xb.shape[0]), 3))
    nl.x_build[: xb.shape[0]] = xb
    nl.n = int(xb.shape[0])
    nl.half_skin = np.ascontiguousarray(rs.nlist.get("half_skin", np.zeros(0)), dtype=np.float64)
    nl.builds = rs.builds
    nl.version = p.version if rs.fresh else -1
    sim._skin = rs.skin
    sim.nlist = nl
    sim._depth_now = rs.depth
    sim._place_body_walls()
    if rs.fresh:
        if nl.n != n or nl.start.shape[0] != n + 1:
            raise ValueError(f"restart data: neighbour list of {nl.n} rows for {n} particles")
        sim._index_lists()
        sim._forces_ok = True
    else:
        sim.invalidate()
