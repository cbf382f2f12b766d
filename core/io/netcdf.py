"""Voxel fields over time as one CF-1.8 netCDF-4 file (written with h5netcdf on h5py), for
xarray, ParaView's NetCDF CF reader, VisIt or MATLAB.

Layout: dimensions ``time`` (unlimited), ``z``, ``y``, ``x`` (voxels) and ``vector`` (3);
coordinate variables ``time`` (s, simulated), ``x``, ``y``, ``z`` (voxel centres, m, in the
frame named by their ``frame`` attribute); ``grid_origin(time, vector)``: the world lower corner
of the grid in each frame, m (it moves with a co-moving grid). Field variables are
``(time, z, y, x)`` (CF order, x fastest: the transpose of granrom's (nx, ny, nz) C order),
vectors split per component (``velocity_x``, ``velocity_y``, ``velocity_z``); the surface is
``surface_height(time, y, x)``; forces ``<name>(time, component)``. Each variable carries
``units`` and ``long_name``; frames without a variable (a sample a recording lacks) read as
NaN. Text attributes are fixed-length (netCDF ``NC_CHAR``), as the netCDF-C readers of VTK and
ParaView need; the spatial coordinates have no ``axis`` attribute (VTK would take X/Y as
longitude/latitude), the time coordinate has ``axis = "T"``. In ParaView (NetCDF CF reader)
pick the Dimensions ``(z, y, x)`` for the voxel fields or ``(y, x)`` for the surface.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from granrom.core.io.vtk import EXTRA_HINT

FIELD_INFO = {
    "mass_density": ("kg m-3", "coarse-grained mass density"),
    "density": ("kg m-3", "mass density"),
    "velocity": ("m s-1", "coarse-grained velocity (world frame)"),
    "temperature": ("m2 s-2", "granular temperature (mass-weighted <|v - u|^2>)"),
    "occupancy": ("1", "occupancy H(P): mass density above the threshold"),
}


def _text(v: Any) -> np.bytes_:
    """A fixed-length text attribute (NC_CHAR; h5py writes str as variable-length NC_STRING)."""
    return np.bytes_(str(v).encode("utf-8"))


def _set(attrs: Any, **kv: Any) -> None:
    for k, v in kv.items():
        attrs[k] = v if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) else _text(v)


def _h5netcdf():
    try:
        import h5netcdf
    except ImportError:
        raise ImportError(f"h5netcdf is not installed; {EXTRA_HINT}") from None
    return h5netcdf


class NetCDFFields:
    """Appends frames of voxel fields to a netCDF file (a context manager).

    Args:
        path: file to create (overwritten).
        centres: (xc (nx,), yc (ny,), zc (nz,)) voxel centre coordinates, m; ``zc`` may be empty
            when only a surface is written.
        frame: what the coordinates are relative to (e.g. ``"world"``, ``"body:blade"``).
        attrs: global attributes (JSON-able scalars or strings).
    """

    def __init__(self, path: str | Path, centres: tuple[np.ndarray, np.ndarray, np.ndarray], frame: str = "world",
                 attrs: dict[str, Any] | None = None) -> None:
        h5netcdf = _h5netcdf()
        self.path = Path(path)
        self.f = h5netcdf.File(os.fspath(self.path), "w")
        self.n = 0
        xc, yc, zc = (np.asarray(c, dtype=np.float64).reshape(-1) for c in centres)
        self.shape = (len(xc), len(yc), len(zc))
        f = self.f
        _set(f.attrs, Conventions="CF-1.8", source="granrom export", **(attrs or {}))
        dims = {"time": None, "x": len(xc), "y": len(yc), "vector": 3}
        if len(zc):
            dims["z"] = len(zc)
        f.dimensions = dims
        t = f.create_variable("time", ("time",), "f8", chunks=(1024,))
        _set(t.attrs, units="s", long_name="simulated time", axis="T")
        for name, c in (("x", xc), ("y", yc), ("z", zc)):
            if name == "z" and not len(zc):
                continue
            v = f.create_variable(name, (name,), "f8", data=c)
            _set(v.attrs, units="m", long_name=f"{name} of the voxel centres", frame=frame)
        self._vars: dict[str, Any] = {}

    def _var(self, name: str, dims: tuple[str, ...], dtype: str, units: str, long_name: str):
        v = self._vars.get(name)
        if v is None:
            # one frame per chunk for grids, many for per-frame numbers and force vectors
            sizes = {"time": 1 if len(dims) > 2 else 1024, **{d: self.f.dimensions[d].size for d in dims if d != "time"}}
            # frames without this variable (a sample the recorder did not get) read as NaN
            fill = {"fillvalue": np.nan} if dtype in ("f4", "f8") else {}
            v = self.f.create_variable(name, dims, dtype, chunks=tuple(sizes[d] for d in dims), **fill)
            _set(v.attrs, units=units, long_name=long_name)
            if self.n:
                self.f.resize_dimension("time", self.n)
            self._vars[name] = v
        return v

    def append(self, t: float, origin: np.ndarray, fields: dict[str, np.ndarray] | None = None,
               surface: np.ndarray | None = None, forces: dict[str, np.ndarray] | None = None, **scalars: float) -> None:
        """Add one frame at time ``t`` (s) with the grid's world lower corner ``origin`` (3,) m.

        Args:
            fields: name -> (nx, ny, nz) scalars or (nx, ny, nz, 3) vectors (C order); known
                names get their units from :data:`FIELD_INFO`; bool arrays are stored as int8.
            surface: (nx, ny) surface height, world z, m.
            forces: name -> (nf,) N (e.g. the blade force).
            scalars: per-frame numbers (e.g. ``step``, ``tick``), stored as ``name(time)``.
        """
        k = self.n
        self.n += 1
        self.f.resize_dimension("time", self.n)
        self.f["time"][k] = float(t)
        nx, ny, nz = self.shape
        for name, a in (fields or {}).items():
            a = np.asarray(a)
            units, long_name = FIELD_INFO.get(name, ("1", name))
            if a.shape[:3] != (nx, ny, nz):
                raise ValueError(f"field {name} has grid shape {a.shape[:3]}, the file {(nx, ny, nz)}")
            dims = ("time", "z", "y", "x")
            if a.ndim == 4:
                for c, axis in enumerate("xyz"):
                    self._var(f"{name}_{axis}", dims, "f4", units, f"{long_name}, {axis} component")[k] = a[..., c].T
            else:
                dt = "i1" if a.dtype == np.bool_ else ("f4" if a.dtype.kind == "f" else a.dtype.str)
                self._var(name, dims, dt, units, long_name)[k] = a.T.astype(dt)
        if surface is not None:
            s = np.asarray(surface)
            if s.shape != (nx, ny):
                raise ValueError(f"surface has shape {s.shape}, the file's columns {(nx, ny)}")
            self._var("surface_height", ("time", "y", "x"), "f4", "m", "surface height (world z) per column")[k] = s.T
        for name, a in (forces or {}).items():
            a = np.asarray(a, dtype=np.float64).reshape(-1)
            dim = f"{name}_component"
            if dim not in self.f.dimensions:
                self.f.dimensions[dim] = len(a)
            self._var(name, ("time", dim), "f8", "N", f"{name} (world frame)")[k] = a
        for name, val in scalars.items():
            self._var(name, ("time",), "f8" if isinstance(val, float) else "i8", "1", name)[k] = val
        self._var("grid_origin", ("time", "vector"), "f8", "m", "world lower corner of the grid")[k] = \
            np.asarray(origin, dtype=np.float64).reshape(3)

    def close(self) -> None:
        if self.f is not None:
            self.f.close()
            self.f = None

    def __enter__(self) -> "NetCDFFields":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
