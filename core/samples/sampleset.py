"""A set of training samples on one grid (paper eq. 17): the arrays and their names and units.

A *sample* n is the time average of ``n_tau`` consecutive snapshots (1 s of snapshots for the
pile, 1/6 s for the blade) of

- ``P`` mass density per voxel, kg/m^3 (mean of the snapshot densities),
- ``U`` velocity per voxel, m/s (see :mod:`granrom.core.samples.accumulate` for the average),
- ``T`` granular temperature per voxel, m^2/s^2 (mean of the per-snapshot fields),
- ``J`` control signals (mean over the window), ``F`` sampled forces, N (mean over the window),
- ``run`` the run index and ``t`` the time of the window's first snapshot t_n, s.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from granrom.core.grid import GridSpec

FIELDS = ("P", "U", "T", "J", "F", "run", "t")
"""Array fields of a SampleSet, in file and hash order."""
DTYPES = {"P": np.float32, "U": np.float32, "T": np.float32, "J": np.float32, "F": np.float32,
          "run": np.int32, "t": np.float32}
UNITS = {"P": "kg/m^3", "U": "m/s", "T": "m^2/s^2", "J": "see control_units",
         "F": "see force_units", "run": "1", "t": "s"}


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
            a = np.asarray(a, dtype=DTYPES[name])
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
            check_compatible(first, s, "concatenate")
        kw = {}
        for name in FIELDS:
            parts = [getattr(s, name) for s in sets]
            kw[name] = None if any(p is None for p in parts) else np.concatenate(parts, axis=0)
        runs: dict[int, dict] = {}
        for s in sets:
            runs.update(s.runs)
        return SampleSet(first.grid, first.control_names, first.control_units, first.force_names,
                         first.force_units, attrs=dict(first.attrs), runs=runs, **kw)


def check_compatible(a, b, what: str) -> None:
    if a.grid != b.grid:
        raise ValueError(f"cannot {what}: grids differ ({a.grid} vs {b.grid})")
    if list(a.control_names) != list(b.control_names):
        raise ValueError(f"cannot {what}: control names differ ({a.control_names} vs {b.control_names})")
    if list(a.force_names) != list(b.force_names):
        raise ValueError(f"cannot {what}: force names differ ({a.force_names} vs {b.force_names})")
