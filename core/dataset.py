"""Training samples: snapshots -> time-averaged samples -> HDF5, and back (paper eq. 17).

A *sample* n is the time average of ``n_tau`` consecutive snapshots (1 s of snapshots for the
pile, 1/6 s for the blade) of

- ``P`` mass density per voxel, kg/m^3 (mean of the snapshot densities),
- ``U`` velocity per voxel, m/s: by default the mean of the per-snapshot velocity fields
  ``U_n = 1/N_tau sum_k U(t_{n+k})`` exactly as the paper's eq. 17, where a snapshot's velocity
  is zero in a voxel that is empty at that instant (so a voxel occupied during part of the
  window gets a proportionally smaller mean); ``velocity_average="mass"`` gives instead the
  mass-weighted mean ``sum_k p(t_k) / sum_k rho(t_k)``,
- ``T`` granular temperature per voxel, m^2/s^2 (mean of the per-snapshot fields),
- ``J`` control signals (mean over the window), ``F`` sampled forces, N (mean over the window),
- ``run`` the run index and ``t`` the time of the window's first snapshot t_n, s.

Windows do not overlap: snapshots 0..N_tau-1 make sample 0, N_tau..2N_tau-1 sample 1, and so
on. :class:`SampleAccumulator` builds them while a DEM run is going.

The HDF5 layout is documented in docs/dataset.md (readable with h5py alone).
:func:`write_samples` writes a file atomically, :func:`append_samples` grows one, and
:func:`read_samples` / :func:`open_samples` / :func:`iter_chunks` read a file or a directory of
per-run files (``*.h5``, sorted by path), lazily if asked. :func:`dataset_hash` is a content hash
(sha256 over the arrays) for provenance.
"""
from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping, Sequence

import numpy as np

from granrom.core.grid import GridSpec

FORMAT = "granrom.samples"
FORMAT_VERSION = 1
FIELDS = ("P", "U", "T", "J", "F", "run", "t")
"""Array fields of a SampleSet, in file and hash order."""
_DTYPES = {"P": np.float32, "U": np.float32, "T": np.float32, "J": np.float32, "F": np.float32,
           "run": np.int32, "t": np.float32}
_UNITS = {"P": "kg/m^3", "U": "m/s", "T": "m^2/s^2", "J": "see control_units",
          "F": "see force_units", "run": "1", "t": "s"}
_CHUNK_BYTES = 1 << 20


@dataclass
class SampleSet:
    """Samples on one grid (n samples, nv voxels, nj controls, nf forces).

    Attributes:
        grid: the voxel grid (flat C voxel order).
        control_names, control_units: nj names and units of J's columns.
        force_names, force_units: nf names and units of F's columns (empty for the pile).
        P: (n, nv) float32 mass density, kg/m^3.
        U: (n, nv, 3) float32 velocity, m/s (world frame).
        T: (n, nv) float32 granular temperature, m^2/s^2.
        J: (n, nj) float32 controls.
        F: (n, nf) float32 forces, N.
        run: (n,) int32 run index. t: (n,) float32 window start time, s.
        attrs: metadata (scene_spec, scale, seed, n_tau, tau, cg_method, occupancy_threshold...).
        runs: run index -> that run's parameters (JSON-able dicts).

    A partial read (``fields=...``) leaves the fields not asked for as None.
    """

    grid: GridSpec
    control_names: list[str]
    control_units: list[str]
    force_names: list[str]
    force_units: list[str]
    P: np.ndarray | None
    U: np.ndarray | None
    T: np.ndarray | None
    J: np.ndarray | None
    F: np.ndarray | None
    run: np.ndarray | None
    t: np.ndarray | None
    attrs: dict = field(default_factory=dict)
    runs: dict[int, dict] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.control_names = [str(s) for s in self.control_names]
        self.force_names = [str(s) for s in self.force_names]
        self.control_units = [str(s) for s in self.control_units]
        self.force_units = [str(s) for s in self.force_units]
        if len(self.control_units) != len(self.control_names):
            raise ValueError(f"{len(self.control_names)} control names but "
                             f"{len(self.control_units)} control units")
        if len(self.force_units) != len(self.force_names):
            raise ValueError(f"{len(self.force_names)} force names but {len(self.force_units)} force units")
        n = None
        for name in FIELDS:
            a = getattr(self, name)
            if a is None:
                continue
            a = np.asarray(a, dtype=_DTYPES[name])
            want = self._trailing(name)
            if a.ndim != 1 + len(want) or a.shape[1:] != want:
                raise ValueError(f"SampleSet.{name} must have shape (n, {', '.join(map(str, want))}) "
                                 f"for this grid/names, got {a.shape}".replace(", )", ")"))
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"SampleSet.{name} has {a.shape[0]} rows, other fields have {n}")
            setattr(self, name, a)
        self.runs = {int(k): dict(v) for k, v in self.runs.items()}

    def _trailing(self, name: str) -> tuple[int, ...]:
        nv = self.grid.n_voxels
        return {"P": (nv,), "U": (nv, 3), "T": (nv,), "J": (len(self.control_names),),
                "F": (len(self.force_names),), "run": (), "t": ()}[name]

    def __len__(self) -> int:
        for name in FIELDS:
            a = getattr(self, name)
            if a is not None:
                return int(a.shape[0])
        return 0

    @property
    def n_samples(self) -> int:
        return len(self)

    def occupancy(self, threshold: float | None = None) -> np.ndarray:
        """(n, nv) bool H(P); threshold (kg/m^3) defaults to attrs['occupancy_threshold'] or 0."""
        if self.P is None:
            raise ValueError("this SampleSet was read without P")
        if threshold is None:
            threshold = float(self.attrs.get("occupancy_threshold", 0.0))
        return self.P > threshold

    def select(self, index) -> "SampleSet":
        """Rows ``index`` (slice, int array or bool mask) as a new SampleSet."""
        kw = {name: (None if getattr(self, name) is None else getattr(self, name)[index])
              for name in FIELDS}
        keep = set(np.unique(kw["run"]).tolist()) if kw["run"] is not None else set(self.runs)
        return SampleSet(self.grid, self.control_names, self.control_units, self.force_names,
                         self.force_units, attrs=dict(self.attrs),
                         runs={k: v for k, v in self.runs.items() if k in keep}, **kw)

    @classmethod
    def empty(cls, grid: GridSpec, control_names: Sequence[str], force_names: Sequence[str] = (),
              control_units: Sequence[str] | None = None, force_units: Sequence[str] | None = None,
              attrs: dict | None = None) -> "SampleSet":
        """A SampleSet with zero samples."""
        nv, nj, nf = grid.n_voxels, len(control_names), len(force_names)
        return cls(grid, list(control_names),
                   list(control_units) if control_units is not None else [""] * nj,
                   list(force_names), list(force_units) if force_units is not None else ["N"] * nf,
                   P=np.zeros((0, nv)), U=np.zeros((0, nv, 3)), T=np.zeros((0, nv)),
                   J=np.zeros((0, nj)), F=np.zeros((0, nf)), run=np.zeros(0), t=np.zeros(0),
                   attrs=dict(attrs or {}))

    @staticmethod
    def concatenate(sets: Sequence["SampleSet"]) -> "SampleSet":
        """Concatenate sample sets on the same grid with the same names (attrs of the first)."""
        if not sets:
            raise ValueError("nothing to concatenate")
        first = sets[0]
        for s in sets[1:]:
            _check_compatible(first, s, "concatenate")
        kw = {}
        for name in FIELDS:
            parts = [getattr(s, name) for s in sets]
            kw[name] = None if any(p is None for p in parts) else np.concatenate(parts, axis=0)
        runs: dict[int, dict] = {}
        for s in sets:
            runs.update(s.runs)
        return SampleSet(first.grid, first.control_names, first.control_units, first.force_names,
                         first.force_units, attrs=dict(first.attrs), runs=runs, **kw)


def _check_compatible(a, b, what: str) -> None:
    if a.grid != b.grid:
        raise ValueError(f"cannot {what}: grids differ ({a.grid} vs {b.grid})")
    if list(a.control_names) != list(b.control_names):
        raise ValueError(f"cannot {what}: control names differ ({a.control_names} vs {b.control_names})")
    if list(a.force_names) != list(b.force_names):
        raise ValueError(f"cannot {what}: force names differ ({a.force_names} vs {b.force_names})")


# -- accumulator ---------------------------------------------------------------------------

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
        from granrom.core.cg import METHODS, CGFields, default_R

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
        from granrom.core.cg import coarse_grain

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


# -- HDF5 ------------------------------------------------------------------------------------

def _chunks(shape: tuple[int, ...], itemsize: int) -> tuple[int, ...]:
    trailing = tuple(max(1, s) for s in shape[1:])
    row = itemsize * int(np.prod(trailing))
    return (max(1, min(4096, _CHUNK_BYTES // row)),) + trailing


def _encode_attr(v):
    if isinstance(v, (dict, list, tuple)) or v is None:
        return json.dumps(v, sort_keys=True, default=_json_default), True
    if isinstance(v, (np.generic,)):
        v = v.item()
    if isinstance(v, (str, bool, int, float)):
        return v, False
    if isinstance(v, np.ndarray):
        return json.dumps(v.tolist()), True
    if hasattr(v, "to_dict"):
        return json.dumps(v.to_dict(), sort_keys=True, default=_json_default), True
    raise ValueError(f"attribute value {v!r} is not JSON-able")


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if hasattr(o, "to_dict"):
        return o.to_dict()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _write_new(h5, ss: SampleSet, compression: str) -> None:
    from granrom.core import __version__

    a = h5.attrs
    a["format"] = FORMAT
    a["format_version"] = FORMAT_VERSION
    a["granrom_version"] = __version__
    a["grid"] = ss.grid.to_json()
    a["control_names"] = json.dumps(ss.control_names)
    a["control_units"] = json.dumps(ss.control_units)
    a["force_names"] = json.dumps(ss.force_names)
    a["force_units"] = json.dumps(ss.force_units)
    json_keys = []
    for k, v in ss.attrs.items():
        if k in a and k not in ("granrom_version",):
            raise ValueError(f"attribute name {k!r} is reserved by the sample file format")
        if k == "granrom_version":
            continue
        enc, is_json = _encode_attr(v)
        a[k] = enc
        if is_json:
            json_keys.append(k)
    a["json_attrs"] = json.dumps(sorted(json_keys))
    g = h5.create_group("samples")
    for name in FIELDS:
        arr = getattr(ss, name)
        if arr is None:
            raise ValueError(f"cannot write a partial SampleSet (field {name} is None)")
        kw = dict(compression=compression, shuffle=True) if compression else {}
        if compression == "gzip":
            kw["compression_opts"] = 4
        d = g.create_dataset(name, data=arr, maxshape=(None,) * arr.ndim,
                             chunks=_chunks(arr.shape, arr.dtype.itemsize), **kw)
        d.attrs["units"] = _UNITS[name]
    import h5py

    r = h5.create_group("runs")
    ids = sorted(ss.runs)
    r.create_dataset("id", data=np.asarray(ids, dtype=np.int64), maxshape=(None,), chunks=(256,))
    r.create_dataset("params", data=[json.dumps(ss.runs[i], sort_keys=True, default=_json_default)
                                     for i in ids],
                     dtype=h5py.string_dtype(), maxshape=(None,), chunks=(256,))


def write_samples(path: str | os.PathLike, ss: SampleSet, *, overwrite: bool = False,
                  compression: str | None = "gzip") -> Path:
    """Write ``ss`` to a new HDF5 file, atomically (``<path>.tmp`` then rename).

    Args:
        compression: "gzip" (level 4, with shuffle; default, portable), "lzf" or None.
    Raises:
        FileExistsError: the file exists and ``overwrite`` is False.
    """
    import h5py

    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists (use append_samples, or overwrite=True)")
    if compression not in ("gzip", "lzf", None):
        raise ValueError(f"compression must be 'gzip', 'lzf' or None, got {compression!r}")
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    try:
        with h5py.File(tmp, "w") as h5:
            _write_new(h5, ss, compression)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def append_samples(path: str | os.PathLike, ss: SampleSet) -> Path:
    """Append ``ss`` to a sample file (created when missing); grid and names must match.

    New run parameters are added to ``/runs``; the file's attrs are kept as written first.
    """
    import h5py

    path = Path(path)
    if not path.exists():
        return write_samples(path, ss)
    with h5py.File(path, "a") as h5:
        meta = _meta(h5, path)
        _check_compatible(meta, ss, f"append to {path}")
        g = h5["samples"]
        n0 = g["t"].shape[0]
        n = len(ss)
        for name in FIELDS:
            arr = getattr(ss, name)
            if arr is None:
                raise ValueError(f"cannot append a partial SampleSet (field {name} is None)")
            d = g[name]
            d.resize((n0 + n,) + d.shape[1:])
            d[n0:] = arr
        new = [i for i in sorted(ss.runs) if i not in set(h5["runs/id"][:].tolist())]
        if new:
            for key, vals in (("id", np.asarray(new, dtype=np.int64)),
                              ("params", [json.dumps(ss.runs[i], sort_keys=True, default=_json_default)
                                          for i in new])):
                d = h5["runs"][key]
                m0 = d.shape[0]
                d.resize((m0 + len(new),))
                d[m0:] = vals
    return path


@dataclass
class _FileMeta:
    path: Path
    n: int
    grid: GridSpec
    control_names: list[str]
    control_units: list[str]
    force_names: list[str]
    force_units: list[str]
    attrs: dict
    runs: dict[int, dict]
    run_ids: np.ndarray  # distinct stored run ids (sorted)


def _meta(h5, path: Path) -> _FileMeta:
    a = h5.attrs
    if a.get("format") != FORMAT:
        raise ValueError(f"{path} is not a granrom sample file (format attr {a.get('format')!r})")
    if int(a.get("format_version", -1)) > FORMAT_VERSION:
        raise ValueError(f"{path} has sample format version {a['format_version']}, "
                         f"this granrom reads up to {FORMAT_VERSION}")
    json_keys = set(json.loads(a.get("json_attrs", "[]")))
    reserved = {"format", "format_version", "grid", "control_names", "control_units",
                "force_names", "force_units", "json_attrs"}
    attrs = {}
    for k, v in a.items():
        if k in reserved:
            continue
        if isinstance(v, bytes):
            v = v.decode()
        if isinstance(v, np.generic):
            v = v.item()
        attrs[k] = json.loads(v) if k in json_keys else v
    ids = h5["runs/id"][:].tolist()
    params = [json.loads(p.decode() if isinstance(p, bytes) else p) for p in h5["runs/params"][:]]
    run = h5["samples/run"][:]
    return _FileMeta(path, int(h5["samples/t"].shape[0]), GridSpec.from_json(a["grid"]),
                     json.loads(a["control_names"]), json.loads(a["control_units"]),
                     json.loads(a["force_names"]), json.loads(a["force_units"]), attrs,
                     dict(zip(ids, params)), np.unique(run))


def _sample_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.suffix in (".h5", ".hdf5") and p.is_file()
                       and not p.name.startswith("."))  # temporaries of unfinished writes
        if not files:
            raise FileNotFoundError(f"no *.h5 sample files under {path}")
        return files
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    return [path]


class SampleReader:
    """Lazy reader over one sample file or a directory of them (files sorted by path).

    Nothing but metadata is read on construction. Run indices: each file's stored run ids are
    kept unless they collide with ids of an earlier file; then that file's ids are shifted by
    (largest id so far + 1), so runs from different files stay distinct. ``run_sources`` maps the
    resulting run id to (file, stored id).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        import h5py

        self.path = Path(path)
        self._files: list[_FileMeta] = []
        skipped = []
        for p in _sample_files(self.path):
            try:
                with h5py.File(p, "r") as h5:
                    self._files.append(_meta(h5, p))
            except (OSError, KeyError, ValueError) as exc:
                if not self.path.is_dir():
                    raise ValueError(f"cannot read samples from {p}: {exc}") from exc
                skipped.append(f"{p.name}: {exc}")
        if skipped:
            warnings.warn("skipped files that are not granrom sample files: " + "; ".join(skipped),
                          stacklevel=2)
        if not self._files:
            raise ValueError(f"no readable sample files under {self.path}")
        first = self._files[0]
        for fm in self._files[1:]:
            _check_compatible(first, fm, f"read {fm.path} with {first.path}")
        self.grid = first.grid
        self.control_names, self.control_units = first.control_names, first.control_units
        self.force_names, self.force_units = first.force_names, first.force_units
        self.attrs = dict(first.attrs)
        if len(self._files) > 1:
            self.attrs["source_files"] = [str(f.path.relative_to(self.path)) for f in self._files]
        self._shift: list[int] = []
        self.runs: dict[int, dict] = {}
        self.run_sources: dict[int, tuple[str, int]] = {}
        seen: set[int] = set()
        for fm in self._files:
            ids = set(fm.run_ids.tolist()) | set(fm.runs)
            shift = (max(seen) + 1) if (ids & seen) else 0
            self._shift.append(shift)
            for i in ids:
                seen.add(i + shift)
                self.run_sources[i + shift] = (str(fm.path), i)
            for i, prm in fm.runs.items():
                self.runs[i + shift] = prm
        self._offsets = np.cumsum([0] + [f.n for f in self._files])

    def __len__(self) -> int:
        return int(self._offsets[-1])

    @property
    def files(self) -> list[Path]:
        return [f.path for f in self._files]

    def _set(self, arrays: dict, runs: dict) -> SampleSet:
        return SampleSet(self.grid, self.control_names, self.control_units, self.force_names,
                         self.force_units, attrs=dict(self.attrs), runs=runs,
                         **{name: arrays.get(name) for name in FIELDS})

    def _fields(self, fields) -> tuple[str, ...]:
        if fields is None:
            return FIELDS
        fields = tuple(fields)
        bad = [f for f in fields if f not in FIELDS]
        if bad:
            raise ValueError(f"unknown fields {bad}; choose from {FIELDS}")
        return fields

    def _iter_pieces(self, fields, start: int, stop: int, chunk: int):
        import h5py

        for fi, fm in enumerate(self._files):
            lo, hi = int(self._offsets[fi]), int(self._offsets[fi + 1])
            a, b = max(start, lo), min(stop, hi)
            if a >= b:
                continue
            with h5py.File(fm.path, "r") as h5:
                g = h5["samples"]
                for s in range(a, b, chunk):
                    e = min(b, s + chunk)
                    out = {name: g[name][s - lo:e - lo] for name in fields}
                    if "run" in out:
                        out["run"] = (out["run"] + self._shift[fi]).astype(np.int32)
                    yield out

    def read(self, fields: Sequence[str] | None = None, start: int = 0,
             stop: int | None = None) -> SampleSet:
        """Samples ``start:stop`` (global index over all files) of the given fields."""
        fields = self._fields(fields)
        stop = len(self) if stop is None else min(int(stop), len(self))
        start = max(0, int(start))
        parts = list(self._iter_pieces(fields, start, stop, max(1, stop - start)))
        arrays = {}
        for name in fields:
            if parts:
                arrays[name] = np.concatenate([p[name] for p in parts], axis=0)
            else:
                tr = SampleSet.empty(self.grid, self.control_names, self.force_names)
                arrays[name] = getattr(tr, name)
        return self._set(arrays, dict(self.runs))

    def iter_chunks(self, chunk_size: int = 1024, fields: Sequence[str] | None = None
                    ) -> Iterator[SampleSet]:
        """Yield SampleSets of at most ``chunk_size`` consecutive samples (never spanning files)."""
        if chunk_size < 1:
            raise ValueError("chunk_size must be >= 1")
        fields = self._fields(fields)
        for piece in self._iter_pieces(fields, 0, len(self), int(chunk_size)):
            yield self._set(piece, dict(self.runs))


def open_samples(path: str | os.PathLike) -> SampleReader:
    """A lazy :class:`SampleReader` over a sample file or a directory of per-run files."""
    return SampleReader(path)


def read_samples(path: str | os.PathLike, fields: Sequence[str] | None = None) -> SampleSet:
    """Read all samples of a file or a directory of files (see :class:`SampleReader`)."""
    return SampleReader(path).read(fields)


def iter_chunks(path: str | os.PathLike, chunk_size: int = 1024,
                fields: Sequence[str] | None = None) -> Iterator[SampleSet]:
    """Stream a sample file or directory in chunks (see :meth:`SampleReader.iter_chunks`)."""
    yield from SampleReader(path).iter_chunks(chunk_size, fields)


def dataset_hash(path: str | os.PathLike, chunk_size: int = 4096) -> str:
    """Content hash ``"sha256:<hex>"`` of a sample file or directory.

    Covers the grid JSON, control/force names and every array field as read (little-endian,
    the file dtypes, run ids after the reader's collision shift), in order. It does not depend on
    compression, chunking, or how the samples are split over files; it ignores attrs and
    per-run parameters.
    """
    reader = SampleReader(path)
    per_field = {name: hashlib.sha256() for name in FIELDS}
    for piece in reader._iter_pieces(FIELDS, 0, len(reader), int(chunk_size)):
        for name in FIELDS:
            a = np.ascontiguousarray(piece[name], dtype=np.dtype(_DTYPES[name]).newbyteorder("<"))
            per_field[name].update(a.tobytes())
    top = hashlib.sha256()
    top.update(reader.grid.to_json().encode())
    top.update(json.dumps([reader.control_names, reader.force_names]).encode())
    top.update(str(len(reader)).encode())
    for name in FIELDS:
        top.update(name.encode())
        top.update(per_field[name].digest())
    return "sha256:" + top.hexdigest()
