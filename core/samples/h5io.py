"""Sample files (HDF5): write atomically, append, and read a file or a folder of per-run files.

:func:`write_samples` writes a file atomically, :func:`append_samples` grows one, and
:func:`read_samples` / :func:`open_samples` / :func:`iter_chunks` read a file or a directory of
per-run files (``*.h5``, sorted by path), lazily if asked (:class:`SampleReader`). The layout is
documented in docs/dataset.md (readable with h5py alone).
"""
from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from granrom.core.fileio import atomic_path
from granrom.core.grid import GridSpec
from granrom.core.samples.sampleset import FIELDS, UNITS, SampleSet, check_compatible

FORMAT = "granrom.samples"
FORMAT_VERSION = 1
_CHUNK_BYTES = 1 << 20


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
        d.attrs["units"] = UNITS[name]
    import h5py

    r = h5.create_group("runs")
    ids = sorted(ss.runs)
    r.create_dataset("id", data=np.asarray(ids, dtype=np.int64), maxshape=(None,), chunks=(256,))
    r.create_dataset("params", data=[json.dumps(ss.runs[i], sort_keys=True, default=_json_default)
                                     for i in ids],
                     dtype=h5py.string_dtype(), maxshape=(None,), chunks=(256,))


def write_samples(path: str | os.PathLike, ss: SampleSet, *, overwrite: bool = False,
                  compression: str | None = "gzip") -> Path:
    """Write ``ss`` to a new HDF5 file, atomically (:func:`granrom.core.fileio.atomic_path`).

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
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as h5:
        _write_new(h5, ss, compression)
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
        check_compatible(meta, ss, f"append to {path}")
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
            check_compatible(first, fm, f"read {fm.path} with {first.path}")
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


