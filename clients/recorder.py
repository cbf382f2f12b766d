"""Record everything a client receives (and the controls it sends) to HDF5, and read it back.

Layout (all times in s; ``t_recv``/``t_sent`` relative to the recording start, this machine's
monotonic clock)::

    /                      attrs: format="granrom-recording", version=1, plus caller metadata
    /outputs/<key>/data    (n, ...) the arrays as received (velocity (n, nx, ny, nz, 3) m/s,
                           density (n, nx, ny, nz) kg/m^3, surface (n, nx, ny) m, blade_force (n, nf) N)
    /outputs/<key>/tick, sim_time, control_seq, flags, t_recv  (n,)
    /outputs/<key>/origin, spacing                             (n, 3) m
    /controls/seq, t_sent, t_profile (n,); /controls/values/<name> (n,) SI units
    /events/status, /events/error   (n,) JSON strings; /events/<kind>_t_recv (n,)
    /summary               attrs: the run summary (JSON string under "json")

Rows are buffered and appended in blocks to chunked, resizable datasets; :meth:`close` flushes.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import h5py
import numpy as np

from granrom.clients.session import DATA_KEYS, EVENT_KEYS, Output

FORMAT = "granrom-recording"
_STR = h5py.string_dtype()


class _Column:
    """A resizable dataset appended to in blocks."""

    def __init__(self, group: h5py.Group, name: str, row_shape: tuple, dtype, block: int) -> None:
        self.group, self.name, self.row_shape, self.dtype, self.block = group, name, tuple(row_shape), dtype, block
        self.buf: list = []
        self.ds = None

    def add(self, row) -> None:
        self.buf.append(row)
        if len(self.buf) >= self.block:
            self.flush()

    def flush(self) -> None:
        if not self.buf:
            return
        if self.dtype is _STR:
            a = np.array(self.buf, dtype=object)
        else:
            a = np.asarray(self.buf, dtype=self.dtype).reshape((len(self.buf),) + self.row_shape)
        if self.ds is None:
            chunk_rows = max(1, min(self.block, (1 << 20) // max(1, int(np.prod(self.row_shape or (1,))) * 8)))
            self.ds = self.group.create_dataset(self.name, shape=(0,) + self.row_shape, maxshape=(None,) + self.row_shape,
                                                dtype=self.dtype, chunks=(chunk_rows,) + self.row_shape)
        n = self.ds.shape[0]
        self.ds.resize(n + len(a), axis=0)
        self.ds[n:] = a
        self.buf = []


class Recorder:
    """Writes a recording file (context manager).

    Args:
        path: the HDF5 file to create (overwritten).
        meta: JSON-able attributes for the root group (scene, profile, mode, endpoints...).
        block: rows buffered per column before an append.
    """

    def __init__(self, path: str | Path, meta: dict | None = None, block: int = 64) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.f = h5py.File(self.path, "w")
        self.f.attrs["format"] = FORMAT
        self.f.attrs["version"] = 1
        for k, v in (meta or {}).items():
            self.f.attrs[k] = v if isinstance(v, (int, float, str)) else json.dumps(v)
        self.block = int(block)
        self.t0 = time.perf_counter()
        self._cols: dict[tuple[str, str], _Column] = {}
        self.counts: dict[str, int] = {}

    def _col(self, group: str, name: str, row_shape, dtype) -> _Column:
        key = (group, name)
        c = self._cols.get(key)
        if c is None:
            c = self._cols[key] = _Column(self.f.require_group(group), name, row_shape, dtype, self.block)
        elif tuple(row_shape) != c.row_shape:
            raise ValueError(f"{group}/{name}: row shape changed from {c.row_shape} to {tuple(row_shape)}")
        return c

    def add_output(self, o: Output) -> None:
        """Append one received output."""
        self.counts[o.key] = self.counts.get(o.key, 0) + 1
        if o.key in EVENT_KEYS:
            self._col("events", o.key, (), _STR).add(json.dumps(o.data))
            self._col("events", f"{o.key}_t_recv", (), "f8").add(o.t_recv - self.t0)
            return
        if o.key not in DATA_KEYS:
            return
        g = f"outputs/{o.key}"
        a = np.asarray(o.data)
        self._col(g, "data", a.shape, a.dtype).add(a)
        for name, v, dt in (("tick", o.tick, "i8"), ("sim_time", o.sim_time, "f8"), ("control_seq", o.control_seq, "i8"),
                            ("flags", o.flags, "u4"), ("t_recv", o.t_recv - self.t0, "f8")):
            self._col(g, name, (), dt).add(v)
        self._col(g, "origin", (3,), "f8").add(o.origin)
        self._col(g, "spacing", (3,), "f8").add(o.spacing)

    def add_control(self, seq: int, t_sent: float, t_profile: float, controls: dict[str, float]) -> None:
        """Append one sent control message (``t_sent``: perf_counter s; ``t_profile``: profile time s)."""
        self._col("controls", "seq", (), "i8").add(seq)
        self._col("controls", "t_sent", (), "f8").add(t_sent - self.t0)
        self._col("controls", "t_profile", (), "f8").add(t_profile)
        for k, v in controls.items():
            self._col("controls/values", k, (), "f8").add(v)

    def set_summary(self, summary: dict) -> None:
        self.f.require_group("summary").attrs["json"] = json.dumps(summary)

    def close(self) -> None:
        if self.f is None:
            return
        for c in self._cols.values():
            c.flush()
        self.f.close()
        self.f = None

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_recording(path: str | Path) -> dict:
    """A recording as plain numpy: ``{"attrs", "outputs": {key: {col: array}}, "controls", "events", "summary"}``."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path}: not a granrom recording (attribute format={f.attrs.get('format')!r})")
        out = {"attrs": dict(f.attrs), "outputs": {}, "controls": {}, "events": {}, "summary": {}}
        for key, g in f.get("outputs", {}).items():
            out["outputs"][key] = {name: ds[()] for name, ds in g.items()}
        c = f.get("controls")
        if c is not None:
            for name, ds in c.items():
                if isinstance(ds, h5py.Dataset):
                    out["controls"][name] = ds[()]
            out["controls"]["values"] = {k: v[()] for k, v in c.get("values", {}).items()}
        for name, ds in f.get("events", {}).items():
            v = ds[()]
            out["events"][name] = [json.loads(x) for x in v] if ds.dtype.kind == "O" else v
        s = f.get("summary")
        if s is not None and "json" in s.attrs:
            out["summary"] = json.loads(s.attrs["json"])
        return out
