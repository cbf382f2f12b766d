"""The granrom files ``granrom export`` reads, told apart by their HDF5 layout.

- a **run**: the snapshot file of ``granrom simulate --out`` (:class:`~granrom.core.dem.snapshot.SnapshotWriter`):
  ``/frames/NNNNNN`` groups of particle and body arrays with attributes ``t`` (s) and ``step``;
  root attributes ``scene``, ``scale``, ``seed`` and ``scene_spec`` (JSON);
- a **state** file (:func:`~granrom.core.dem.snapshot.save_state`): one frame plus ``/state``
  (its ``extra`` attribute, JSON, holds the scene spec when a scene wrote it);
- a **recording** of a service session (``granrom client drive --out``, written by
  ``granrom.clients.recorder``): root attribute ``format = "granrom-recording"`` and
  ``/outputs/<key>/{data, tick, sim_time, origin, spacing, ...}`` for the keys ``velocity``
  (n, nx, ny, nz, 3) m/s, ``density`` (n, nx, ny, nz) kg/m^3, ``surface`` (n, nx, ny) m and
  ``blade_force`` (n, nf) N.

:func:`open_input` returns a :class:`RunInput` or a :class:`RecordingInput`; both read one frame
at a time (files may be larger than memory) and raise ``ValueError`` saying what was expected
when a file is not one of these.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from granrom.core.dem.snapshot import Snapshot

RECORDING_FORMAT = "granrom-recording"
"""Root ``format`` attribute of a recording (the value ``granrom.clients.recorder`` writes)."""

EXPECTED = ("expected a granrom run (the snapshot file of `granrom simulate --out`, with /frames/NNNNNN "
            "groups), a state file (/frames/000000 and /state) or a service recording of "
            "`granrom client drive --out` (root attribute format='granrom-recording')")

_FRAME_ARRAYS = {"x": 2, "v": 2, "w": 2, "radius": 1, "mass": 1, "ids": 1, "flags": 1}
GRID_KEYS = ("velocity", "density", "surface")
RECORDING_KEYS = GRID_KEYS + ("blade_force",)


def _plain(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _open(path: Path) -> h5py.File:
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not an HDF5 file ({exc}); {EXPECTED}") from None


def open_input(path: str | Path, spec: Any = None) -> "RunInput | RecordingInput":
    """Open ``path`` as a run, state file or recording (see the module docstring).

    ``spec``: a scene spec to use instead of the one stored in a run or state file (needed for
    walls and fields when the file has none). Use the result as a context manager.
    """
    path = Path(path)
    f = _open(path)
    try:
        if _plain(f.attrs.get("format")) == RECORDING_FORMAT:
            return RecordingInput(path, f)
        if "frames" in f and isinstance(f["frames"], h5py.Group):
            return RunInput(path, f, spec)
        raise ValueError(f"{path}: not a granrom run or recording: {EXPECTED}; found top-level "
                         f"{sorted(f.keys()) or 'nothing'} and attributes {sorted(f.attrs.keys()) or 'none'}")
    except Exception:
        f.close()
        raise


class _Input:
    def __init__(self, path: Path, f: h5py.File) -> None:
        self.path, self.f = path, f
        self.attrs = {k: _plain(v) for k, v in f.attrs.items()}

    def close(self) -> None:
        self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RunInput(_Input):
    """A snapshot or state file.

    Attributes:
        kind: ``"run"`` or ``"state"``. names: frame group names in order.
        times: (n_frames,) frame times, s. spec: the scene spec (stored or given) or None.
    """

    def __init__(self, path: Path, f: h5py.File, spec: Any = None) -> None:
        super().__init__(path, f)
        self.kind = "state" if "state" in f else "run"
        frames = f["frames"]
        self.names = sorted(frames)
        if not self.names:
            raise ValueError(f"{path}: the run has no frames (empty /frames group)")
        try:
            self.times = np.array([float(frames[n].attrs["t"]) for n in self.names])
        except KeyError:
            raise ValueError(f"{path}: a frame has no time attribute 't'; {EXPECTED}") from None
        self.spec = spec if spec is not None else self._stored_spec()

    def _stored_spec(self):
        from granrom.core.scene.spec import spec_from_dict

        raw = self.attrs.get("scene_spec")
        if raw is None and "state" in self.f:
            extra = _plain(self.f["state"].attrs.get("extra", "{}"))
            raw = json.loads(extra or "{}").get("spec") if isinstance(extra, str) else None
        if raw is None:
            return None
        try:
            return spec_from_dict(json.loads(raw) if isinstance(raw, str) else raw)
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError(f"{self.path}: the stored scene spec is not valid ({exc}); pass --spec") from None

    def __len__(self) -> int:
        return len(self.names)

    def snapshot(self, i: int) -> Snapshot:
        """Frame ``i`` (checked: every particle array present with one row per particle)."""
        name = self.names[i]
        g = self.f["frames"][name]
        missing = [k for k in _FRAME_ARRAYS if k not in g]
        if missing:
            raise ValueError(f"{self.path}: frame {name} lacks {missing}; {EXPECTED}")
        n = g["ids"].shape[0]
        for k, nd in _FRAME_ARRAYS.items():
            want = (n, 3) if nd == 2 else (n,)
            if g[k].shape != want:
                raise ValueError(f"{self.path}: frame {name}: {k} has shape {g[k].shape}, expected {want}")
        if "body_position" not in g:  # snapshots of engines without bodies
            z = np.zeros((0, 3))
            return Snapshot(t=float(g.attrs["t"]), step=int(g.attrs.get("step", 0)), body_position=z,
                            body_velocity=z, body_reaction=z, body_contact_force=z,
                            **{k: g[k][()] for k in _FRAME_ARRAYS})
        return Snapshot.read(g)


@dataclass
class RecordingFrame:
    """One tick of a recording (arrays as received; None where that key was not received).

    Attributes:
        tick: loop tick. t: simulated time, s.
        origin, spacing: (3,) world lower corner of the grid and voxel size, m.
        velocity: (nx, ny, nz, 3) m/s. density: (nx, ny, nz) kg/m^3. surface: (nx, ny) m.
        blade_force: (nf,) N. flags: wire flags of the first key received.
    """

    tick: int
    t: float
    origin: np.ndarray
    spacing: np.ndarray
    velocity: np.ndarray | None
    density: np.ndarray | None
    surface: np.ndarray | None
    blade_force: np.ndarray | None
    flags: int


class RecordingInput(_Input):
    """A service recording; frames are the ticks, joined across keys by tick number.

    Attributes:
        keys: the data keys present. shape: (nx, ny, nz) of the voxel grid (nz = 0 when only
        the surface was recorded). ticks, times: (n_frames,) tick numbers and simulated times, s.
    """

    kind = "recording"

    def __init__(self, path: Path, f: h5py.File) -> None:
        super().__init__(path, f)
        out = f.get("outputs")
        self.keys = [k for k in RECORDING_KEYS if out is not None and k in out]
        if not any(k in self.keys for k in GRID_KEYS):
            raise ValueError(f"{path}: the recording has no velocity, density or surface outputs "
                             f"(found {self.keys or 'none'}); record with `granrom client drive --out`")
        rows: dict[int, dict[str, int]] = {}
        times: dict[int, float] = {}
        for k in self.keys:
            g = out[k]
            for col in ("data", "tick", "sim_time", "origin", "spacing"):
                if col not in g:
                    raise ValueError(f"{path}: outputs/{k} lacks '{col}'; {EXPECTED}")
            ticks, st = g["tick"][()], g["sim_time"][()]
            if not (g["data"].shape[0] == len(ticks) == len(st)):
                raise ValueError(f"{path}: outputs/{k}: data, tick and sim_time have different lengths")
            for r, (tk, tt) in enumerate(zip(ticks.tolist(), st.tolist())):
                rows.setdefault(int(tk), {})[k] = r
                times.setdefault(int(tk), float(tt))
        self.ticks = np.array(sorted(rows), dtype=np.int64)
        self.times = np.array([times[t] for t in self.ticks.tolist()])
        self._rows = [rows[t] for t in self.ticks.tolist()]
        self.shape = self._grid_shape(out)

    def _grid_shape(self, out: h5py.Group) -> tuple[int, int, int]:
        shape = None
        for k, nd in (("velocity", 5), ("density", 4)):
            if k in self.keys:
                s = out[k]["data"].shape
                if len(s) != nd or (nd == 5 and s[-1] != 3):
                    raise ValueError(f"{self.path}: outputs/{k}/data has shape {s}, expected "
                                     f"{'(n, nx, ny, nz, 3)' if nd == 5 else '(n, nx, ny, nz)'}")
                if shape is not None and tuple(s[1:4]) != shape:
                    raise ValueError(f"{self.path}: velocity and density grids differ: {shape} vs {tuple(s[1:4])}")
                shape = tuple(int(v) for v in s[1:4])
        if "surface" in self.keys:
            s = out["surface"]["data"].shape
            if len(s) != 3 or (shape is not None and tuple(s[1:3]) != shape[:2]):
                raise ValueError(f"{self.path}: outputs/surface/data has shape {s}, expected (n, nx, ny)"
                                 + (f" with (nx, ny) = {shape[:2]}" if shape else ""))
            if shape is None:
                shape = (int(s[1]), int(s[2]), 0)
        return shape

    def __len__(self) -> int:
        return len(self.ticks)

    @property
    def moving(self) -> bool:
        """True when the grid's world corner changes during the recording (a co-moving grid)."""
        out = self.f["outputs"]
        return any(float(np.ptp(out[k]["origin"][()], axis=0).max(initial=0.0)) > 0.0
                   for k in GRID_KEYS if k in self.keys and out[k]["origin"].shape[0])

    def frame(self, i: int) -> RecordingFrame:
        out = self.f["outputs"]
        rows = self._rows[i]

        def get(k: str, col: str = "data"):
            return out[k][col][rows[k]] if k in rows else None

        first = next(k for k in ("velocity", "density", "surface", "blade_force") if k in rows)
        grid_key = next((k for k in GRID_KEYS if k in rows), first)
        return RecordingFrame(tick=int(self.ticks[i]), t=float(self.times[i]),
                              origin=np.asarray(get(grid_key, "origin"), dtype=np.float64),
                              spacing=np.asarray(get(grid_key, "spacing"), dtype=np.float64),
                              velocity=get("velocity"), density=get("density"), surface=get("surface"),
                              blade_force=get("blade_force"),
                              flags=int(out[first]["flags"][rows[first]]) if "flags" in out[first] else 0)
