"""Snapshots -> time-averaged samples while a DEM run goes (paper eq. 17).

Windows do not overlap: snapshots 0..N_tau-1 make sample 0, N_tau..2N_tau-1 sample 1, and so
on. ``U`` is by default the mean of the per-snapshot velocity fields
``U_n = 1/N_tau sum_k U(t_{n+k})`` exactly as the paper's eq. 17, where a snapshot's velocity
is zero in a voxel that is empty at that instant (so a voxel occupied during part of the
window gets a proportionally smaller mean); ``velocity_average="mass"`` gives instead the
mass-weighted mean ``sum_k p(t_k) / sum_k rho(t_k)``. Every other field is the plain mean.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from granrom.core.grid import GridSpec
from granrom.core.samples.sampleset import FIELDS, SampleSet


class SampleAccumulator:
    """Turns a stream of snapshots into time-averaged samples (non-overlapping windows of n_tau).

    Args:
        grid: the sampling grid (a body-frame grid needs ``origin=`` on every :meth:`add`).
        n_tau: snapshots per sample (e.g. 1 s of snapshots at the snapshot rate).
        control_names: names of the controls J (order of J's columns).
        force_names: names of the sampled forces F (empty for the pile).
        control_units, force_units: units (default "" for controls, "N" for forces).
        method, R, occupancy_threshold: coarse-graining options (see :func:`coarse_grain`).
        velocity_average: ``"snapshot"`` (paper eq. 17, mean of per-snapshot velocity fields)
            or ``"mass"`` (sum of momentum / sum of mass over the window).
        run: run index written into every sample.
        attrs: metadata for the emitted SampleSet (n_tau, cg settings are added).

    Usage::

        acc = SampleAccumulator(grid, n_tau=60, control_names=["j"])
        for each snapshot:  acc.add(x, v, mass, radius, {"j": 0.3}, t=sim.t)
        samples = acc.pop()          # SampleSet of the completed samples (partial window kept)
    """

    def __init__(self, grid: GridSpec, n_tau: int, control_names: Sequence[str],
                 force_names: Sequence[str] = (), *, control_units: Sequence[str] | None = None,
                 force_units: Sequence[str] | None = None, method: str = "heaviside",
                 R: float | None = None, occupancy_threshold: float = 0.0,
                 velocity_average: str = "snapshot", run: int = 0, attrs: dict | None = None) -> None:
        from granrom.core.cg.fields import METHODS, CGFields, default_R

        if int(n_tau) < 1:
            raise ValueError(f"n_tau must be >= 1, got {n_tau}")
        if velocity_average not in ("snapshot", "mass"):
            raise ValueError(f"velocity_average must be 'snapshot' or 'mass', got {velocity_average!r}")
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if occupancy_threshold < 0:
            raise ValueError("occupancy_threshold must be >= 0 kg/m^3")
        self.grid = grid
        self.n_tau = int(n_tau)
        self.control_names = [str(s) for s in control_names]
        self.force_names = [str(s) for s in force_names]
        nj, nf = len(self.control_names), len(self.force_names)
        self.control_units = list(control_units) if control_units is not None else [""] * nj
        self.force_units = list(force_units) if force_units is not None else ["N"] * nf
        self.method = method
        self.R = (default_R(grid) if R is None else float(R)) if method == "gaussian" else None
        self.occupancy_threshold = float(occupancy_threshold)
        self.velocity_average = velocity_average
        self.run = int(run)
        self.attrs = dict(attrs or {})
        self.attrs.update(n_tau=self.n_tau, cg_method=method, occupancy_threshold=self.occupancy_threshold,
                          velocity_average=velocity_average)
        if self.R is not None:
            self.attrs["cg_R"] = self.R
        nv = grid.n_voxels
        self._ws = CGFields.empty(grid)
        self._P = np.zeros(nv)
        self._U = np.zeros((nv, 3))
        self._T = np.zeros(nv)
        self._J = np.zeros(nj)
        self._F = np.zeros(nf)
        self._k = 0
        self._t0 = np.nan
        self._done: dict[str, list] = {name: [] for name in FIELDS}

    @property
    def pending(self) -> int:
        """Snapshots in the current (incomplete) window."""
        return self._k

    @property
    def n_samples(self) -> int:
        """Completed samples not yet popped."""
        return len(self._done["t"])

    def _vector(self, values, names: list[str], what: str) -> np.ndarray:
        if values is None:
            if names:
                raise ValueError(f"{what} {names} are required")
            return np.zeros(0)
        if isinstance(values, Mapping):
            missing = [n for n in names if n not in values]
            if missing:
                raise ValueError(f"{what} missing {missing} (have {sorted(values)})")
            return np.array([float(values[n]) for n in names])
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
        if arr.shape != (len(names),):
            raise ValueError(f"{what} must have {len(names)} values ({names}), got {arr.shape}")
        return arr

    def add(self, x: np.ndarray, v: np.ndarray, mass: np.ndarray, radius: np.ndarray,
            controls: Mapping[str, float] | Sequence[float] | None,
            forces: Mapping[str, float] | Sequence[float] | None = None,
            origin: np.ndarray | None = None, t: float | None = None) -> bool:
        """Add one snapshot; returns True when it completed a sample.

        Args:
            x, v: (n, 3) positions (m) and velocities (m/s), world frame.
            mass, radius: (n,) kg, m.
            controls: control values by name (or in ``control_names`` order).
            forces: force values by name (or in order), N; None when there are no forces.
            origin: (3,) the grid's world lower corner now (required for body-frame grids).
            t: snapshot time, s (the first one of a window is the sample's ``t``).
        """
        from granrom.core.cg.fields import coarse_grain

        j = self._vector(controls, self.control_names, "controls")
        f = self._vector(forces, self.force_names, "forces")
        ws = coarse_grain(x, v, mass, radius, self.grid, origin=origin, method=self.method, R=self.R,
                          occupancy_threshold=self.occupancy_threshold, out=self._ws)
        if self._k == 0:
            self._t0 = np.nan if t is None else float(t)
        self._P += ws.mass_density
        self._U += ws.velocity if self.velocity_average == "snapshot" else ws.momentum_density
        self._T += ws.temperature
        self._J += j
        self._F += f
        self._k += 1
        if self._k < self.n_tau:
            return False
        inv = 1.0 / self.n_tau
        P = self._P * inv
        if self.velocity_average == "snapshot":
            U = self._U * inv
        else:
            U = np.divide(self._U, self._P[:, None], out=np.zeros_like(self._U),
                          where=self._P[:, None] > 0)
        d = self._done
        d["P"].append(P.astype(np.float32))
        d["U"].append(U.astype(np.float32))
        d["T"].append((self._T * inv).astype(np.float32))
        d["J"].append((self._J * inv).astype(np.float32))
        d["F"].append((self._F * inv).astype(np.float32))
        d["run"].append(self.run)
        d["t"].append(self._t0)
        self.discard_partial()
        return True

    def add_snapshot(self, snap, forces=None, origin: np.ndarray | None = None,
                     controls=None) -> bool:
        """Add a :class:`granrom.core.dem.snapshot.Snapshot` (uses its t, x, v, mass, radius and,
        unless given, its ``controls`` dict); see :meth:`add`."""
        return self.add(snap.x, snap.v, snap.mass, snap.radius,
                        controls if controls is not None else getattr(snap, "controls", None),
                        forces, origin=origin, t=getattr(snap, "t", None))

    @classmethod
    def for_scene(cls, scene, n_tau: int, run: int = 0, **kwargs) -> "SampleAccumulator":
        """An accumulator on ``scene.grid`` with the scene's control and force names/units and
        provenance attrs (scene_spec, scale, seed); ``kwargs`` go to the constructor."""
        units = scene.control_units
        cu = [units.get(k, "") for k in scene.control_names] if isinstance(units, Mapping) else list(units)
        attrs = dict(kwargs.pop("attrs", None) or {})
        spec = scene.spec_dict() if hasattr(scene, "spec_dict") else {}
        attrs.setdefault("scene", getattr(scene, "name", spec.get("scene", "")))
        attrs.setdefault("scene_spec", spec)
        if "scale" in spec:
            attrs.setdefault("scale", spec["scale"])
        attrs.setdefault("seed", int(getattr(scene, "seed", 0)))
        return cls(scene.grid, n_tau, list(scene.control_names), list(scene.force_names),
                   control_units=cu, force_units=list(scene.force_units) or None, run=run,
                   attrs=attrs, **kwargs)

    def add_scene(self, scene, exclude_flags: int = 0) -> bool:
        """Add the scene's current state as a snapshot: live particles of ``scene.sim.particles``
        (those with any of ``exclude_flags`` set are left out), ``scene.control_vector()``,
        ``scene.forces()``, the grid origin from ``scene.body_position()``, ``scene.sim.t``."""
        p = scene.sim.particles
        n = p.n
        x, v, m, r = p.x[:n], p.v[:n], p.mass[:n], p.radius[:n]
        if exclude_flags:
            keep = (p.flags[:n] & exclude_flags) == 0
            x, v, m, r = x[keep], v[keep], m[keep], r[keep]
        origin = self.grid.world_origin(scene.body_position()) if self.grid.body is not None else None
        forces = scene.forces() if self.force_names else None
        return self.add(x, v, m, r, scene.control_vector(), forces, origin=origin, t=scene.sim.t)

    def discard_partial(self) -> None:
        """Drop the snapshots of the current incomplete window (e.g. after a transient)."""
        self._P[:] = 0.0
        self._U[:] = 0.0
        self._T[:] = 0.0
        self._J[:] = 0.0
        self._F[:] = 0.0
        self._k = 0
        self._t0 = np.nan

    def to_sampleset(self, runs: dict[int, dict] | None = None) -> SampleSet:
        """The completed samples as a SampleSet (kept in the accumulator)."""
        d = self._done
        nv, nj, nf = self.grid.n_voxels, len(self.control_names), len(self.force_names)

        def stack(name, shape):
            return np.stack(d[name]) if d[name] else np.zeros((0,) + shape)

        return SampleSet(self.grid, self.control_names, self.control_units, self.force_names,
                         self.force_units, P=stack("P", (nv,)), U=stack("U", (nv, 3)),
                         T=stack("T", (nv,)), J=stack("J", (nj,)), F=stack("F", (nf,)),
                         run=np.asarray(d["run"], dtype=np.int32),
                         t=np.asarray(d["t"], dtype=np.float32), attrs=dict(self.attrs),
                         runs=runs or {})

    def pop(self, runs: dict[int, dict] | None = None) -> SampleSet:
        """The completed samples as a SampleSet, removed from the accumulator."""
        out = self.to_sampleset(runs)
        for lst in self._done.values():
            lst.clear()
        return out
