"""Snapshots of a simulation, their HDF5 writer/reader, settled-state files and VTK output.

HDF5 layout of a snapshot file: ``/frames/000000, /frames/000001, ...``, each a group with the
datasets of :class:`Snapshot` (particle arrays of the live rows; body arrays) and attributes
``t`` (s) and ``step``; ``controls`` is a subgroup of scalar attributes. A state file written by
:func:`save_state` is one frame plus ``/state`` attributes to restart from.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import h5py
import numpy as np

from granrom.core.dem.operations import Operation
from granrom.core.dem.state import KinematicBodies, Particles

_PARTICLE = ("x", "v", "w", "radius", "mass", "ids", "flags")
_BODY = ("body_position", "body_velocity", "body_reaction", "body_contact_force")


@dataclass
class Snapshot:
    """State of the live particles and bodies at time ``t``.

    Attributes:
        t: time, s. step: step count.
        x, v, w: (n, 3) positions m, velocities m/s, angular velocities rad/s.
        radius, mass: (n,) m, kg. ids: (n,) int64. flags: (n,) uint8.
        body_position, body_velocity: (B, 3) m, m/s.
        body_reaction, body_contact_force: (B, 3) N.
        body_names: B labels.
        controls: control signals at t (name -> float, SI units).
    """

    t: float
    step: int
    x: np.ndarray
    v: np.ndarray
    w: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    ids: np.ndarray
    flags: np.ndarray
    body_position: np.ndarray
    body_velocity: np.ndarray
    body_reaction: np.ndarray
    body_contact_force: np.ndarray
    body_names: list[str] = field(default_factory=list)
    controls: dict[str, float] = field(default_factory=dict)

    @classmethod
    def of(cls, sim: Any, controls: dict[str, float] | None = None) -> "Snapshot":
        """Copy the current state of ``sim`` (a Simulation)."""
        p, b = sim.particles, sim.bodies
        n = p.n
        return cls(t=float(sim.t), step=int(sim.step_count), x=p.x[:n].copy(), v=p.v[:n].copy(),
                   w=p.w[:n].copy(), radius=p.radius[:n].copy(), mass=p.mass[:n].copy(), ids=p.ids[:n].copy(),
                   flags=p.flags[:n].copy(), body_position=b.position.copy(), body_velocity=b.velocity.copy(),
                   body_reaction=b.reaction.copy(), body_contact_force=b.contact_force.copy(),
                   body_names=list(b.names), controls={k: float(v) for k, v in (controls or {}).items()})

    def write(self, group: h5py.Group) -> None:
        group.attrs["t"] = self.t
        group.attrs["step"] = self.step
        for name in _PARTICLE + _BODY:
            group.create_dataset(name, data=getattr(self, name))
        group.attrs["body_names"] = np.array(self.body_names, dtype=h5py.string_dtype())
        c = group.create_group("controls")
        for k, v in self.controls.items():
            c.attrs[k] = float(v)

    @classmethod
    def read(cls, group: h5py.Group) -> "Snapshot":
        kw = {name: group[name][()] for name in _PARTICLE + _BODY}
        names = [s.decode() if isinstance(s, bytes) else str(s) for s in group.attrs.get("body_names", [])]
        controls = {k: float(v) for k, v in group["controls"].attrs.items()} if "controls" in group else {}
        return cls(t=float(group.attrs["t"]), step=int(group.attrs["step"]), body_names=names,
                   controls=controls, **kw)


ControlSource = Callable[[Any], dict] | dict | None


def _controls(source: ControlSource, sim: Any) -> dict:
    if source is None:
        return {}
    return dict(source(sim) if callable(source) else source)


class SnapshotWriter(Operation):
    """Operation appending a :class:`Snapshot` to an HDF5 file whenever its trigger fires.

    Args:
        path: output file (created/truncated unless ``append``).
        trigger: a Trigger (e.g. ``EveryTime(0.1)``) or a step period.
        controls: dict or callable ``(sim) -> dict`` of control signals recorded with each frame.
        attrs: file-level attributes (scene name, seed, ...).
    """

    def __init__(self, path: str | os.PathLike, trigger, controls: ControlSource = None,
                 attrs: dict | None = None, append: bool = False) -> None:
        super().__init__(trigger)
        self.path = os.fspath(path)
        self.controls = controls
        with h5py.File(self.path, "a" if append else "w") as f:
            f.require_group("frames")
            for k, v in (attrs or {}).items():
                f.attrs[k] = v
            self.count = len(f["frames"])

    def act(self, sim: Any) -> None:
        self.write(Snapshot.of(sim, _controls(self.controls, sim)))

    def write(self, snap: Snapshot) -> None:
        with h5py.File(self.path, "a") as f:
            snap.write(f["frames"].create_group(f"{self.count:06d}"))
        self.count += 1


def read_snapshots(path: str | os.PathLike) -> Iterator[Snapshot]:
    """Yield the frames of a snapshot file in order."""
    with h5py.File(path, "r") as f:
        if "frames" not in f:
            raise ValueError(f"{path}: not a snapshot file (no /frames group)")
        for name in sorted(f["frames"]):
            yield Snapshot.read(f["frames"][name])


def count_snapshots(path: str | os.PathLike) -> int:
    with h5py.File(path, "r") as f:
        return len(f["frames"])


def save_state(sim: Any, path: str | os.PathLike, controls: ControlSource = None, **attrs) -> None:
    """Write the current state of ``sim`` (one frame) so a later run can start from it, with the
    contact history and the rest of the engine state for an exact restart (``/restart``, see
    :mod:`granrom.core.dem.restart`)."""
    from granrom.core.dem.restart import RestartState

    with h5py.File(path, "w") as f:
        Snapshot.of(sim, _controls(controls, sim)).write(f.create_group("frames").create_group("000000"))
        if hasattr(sim, "nlist"):  # an engine Simulation (not a stand-in with particles and bodies only)
            RestartState.of(sim).write(f.create_group("restart"))
        s = f.create_group("state")
        s.attrs["dt"] = float(sim.dt)
        s.attrs["next_id"] = int(sim.particles.next_id)
        s.attrs["body_mass"] = sim.bodies.mass
        for k, v in attrs.items():
            s.attrs[k] = v


def load_state(path: str | os.PathLike) -> tuple[Particles, KinematicBodies, dict]:
    """Read a state file written by :func:`save_state`.

    Returns (particles, bodies, info) with info = {"t", "step", "dt", "controls", "restart",
    **attrs}; ``info["restart"]`` is the :class:`~granrom.core.dem.restart.RestartState` (contact
    history and the rest of the engine state) that :func:`granrom.core.dem.restart.restore`
    applies to a new Simulation for an exact continuation. Files written before restarts were
    exact have no ``/restart`` group: they load as before, with ``info["restart"] = None`` (an
    empty contact history, which rebuilds within a few steps of a settled state).
    """
    from granrom.core.dem.restart import RestartState

    with h5py.File(path, "r") as f:
        if "state" not in f:
            raise ValueError(f"{path}: not a state file (no /state group)")
        snap = Snapshot.read(f["frames"]["000000"])
        info = {k: (v.item() if hasattr(v, "item") and np.ndim(v) == 0 else v) for k, v in f["state"].attrs.items()}
        restart = RestartState.read(f["restart"]) if "restart" in f else None
    n = len(snap.ids)
    p = Particles.empty(max(n, 1))
    p.x[:n], p.v[:n], p.w[:n] = snap.x, snap.v, snap.w
    p.radius[:n], p.mass[:n], p.ids[:n], p.flags[:n] = snap.radius, snap.mass, snap.ids, snap.flags
    p.inertia[:n] = 0.4 * snap.mass * snap.radius**2 if restart is None else restart.inertia
    if restart is not None:
        p.f[:n], p.tq[:n] = restart.f, restart.tq
    p.n = n
    p.next_id = int(info.pop("next_id", int(snap.ids.max(initial=-1)) + 1))
    p.version = 1
    bodies = KinematicBodies()
    masses = np.atleast_1d(info.pop("body_mass", np.zeros(len(snap.body_names))))
    for i, name in enumerate(snap.body_names):
        bodies.add(name, snap.body_position[i], float(masses[i]), snap.body_velocity[i])
    info.update(t=snap.t, step=snap.step, controls=snap.controls, restart=restart)
    return p, bodies, info


def write_vtk(path: str | os.PathLike, snap: Snapshot) -> None:
    """Legacy-VTK (ASCII polydata) file of the particles for ParaView (radius, v, w, ids, flags)."""
    n = len(snap.ids)
    with open(path, "w") as f:
        f.write("# vtk DataFile Version 3.0\ngranrom particles t=%.9g\nASCII\nDATASET POLYDATA\n" % snap.t)
        f.write(f"POINTS {n} double\n")
        np.savetxt(f, snap.x, fmt="%.9g")
        f.write(f"VERTICES {n} {2 * n}\n")
        np.savetxt(f, np.column_stack([np.ones(n, dtype=np.int64), np.arange(n)]), fmt="%d")
        f.write(f"POINT_DATA {n}\nSCALARS radius double 1\nLOOKUP_TABLE default\n")
        np.savetxt(f, snap.radius, fmt="%.9g")
        f.write("SCALARS id long 1\nLOOKUP_TABLE default\n")
        np.savetxt(f, snap.ids, fmt="%d")
        f.write("SCALARS flags int 1\nLOOKUP_TABLE default\n")
        np.savetxt(f, snap.flags.astype(np.int64), fmt="%d")
        f.write("VECTORS velocity double\n")
        np.savetxt(f, snap.v, fmt="%.9g")
        f.write("VECTORS angular_velocity double\n")
        np.savetxt(f, snap.w, fmt="%.9g")


class VTKWriter(Operation):
    """Operation writing ``<directory>/<prefix>_<frame>.vtk`` whenever its trigger fires."""

    def __init__(self, directory: str | os.PathLike, trigger, prefix: str = "particles") -> None:
        super().__init__(trigger)
        self.directory = os.fspath(directory)
        os.makedirs(self.directory, exist_ok=True)
        self.prefix = prefix
        self.count = 0

    def act(self, sim: Any) -> None:
        write_vtk(os.path.join(self.directory, f"{self.prefix}_{self.count:06d}.vtk"), Snapshot.of(sim))
        self.count += 1
