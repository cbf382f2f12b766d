"""``granrom export vtk``: a run, state file or recording to ParaView files and netCDF.

Output folder layout (``NNNNNN`` = the frame's index in the input file)::

    DIR/particles.pvd   DIR/particles/particles_NNNNNN.vtu   (runs and state files)
    DIR/walls.pvd       DIR/walls/walls_NNNNNN.vtu           (when the scene spec is known)
    DIR/bodies.pvd      DIR/bodies/bodies_NNNNNN.vtu         (kinematic bodies, if any)
    DIR/fields.pvd      DIR/fields/fields_NNNNNN.vti         (voxel fields; fields="vti"/"both")
    DIR/surface.pvd     DIR/surface/surface_NNNNNN.vtu       (surface height per grid column)
    DIR/fields.nc                                            (all frames; fields="netcdf"/"both")

For runs the fields are coarse-grained from the particles (:func:`granrom.core.cg.coarse_grain`,
the scene's grid at the frame's body position; outlet particles left out as in the campaigns):
``mass_density`` kg/m^3, ``velocity`` m/s, ``temperature`` m^2/s^2, ``occupancy``; the surface
is the top of the highest particle per column. For recordings they are the arrays the service
sent: ``density``, ``velocity``, ``surface`` and ``blade_force``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from granrom.core.io import vtk
from granrom.core.io.inputs import RecordingInput, RunInput, open_input
from granrom.core.io.walls import bounding_box, finite_corners, placed_points, scene_walls

FIELD_FORMATS = ("both", "vti", "netcdf", "none")


@dataclass
class ExportResult:
    """What an export wrote.

    Attributes:
        kind: input kind (``run``, ``state``, ``recording``). frames: frames exported.
        series: name -> list of (file, t s) per frame; pvd: name -> the .pvd index.
        netcdf: the netCDF file or None. notes: what was skipped and why.
    """

    kind: str
    out_dir: Path
    frames: int = 0
    series: dict[str, list[tuple[Path, float]]] = field(default_factory=dict)
    pvd: dict[str, Path] = field(default_factory=dict)
    netcdf: Path | None = None
    notes: list[str] = field(default_factory=list)

    def add(self, name: str, path: Path, t: float) -> None:
        self.series.setdefault(name, []).append((path, t))

    def summary(self) -> str:
        lines = [f"exported {self.frames} frame(s) of a {self.kind} to {self.out_dir}"]
        for name, p in self.pvd.items():
            lines.append(f"  {p.name:<14} {len(self.series[name])} {name} file(s)")
        if self.netcdf is not None:
            lines.append(f"  {self.netcdf.name:<14} fields of all frames (netCDF, CF-1.8)")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _frames(n: int, every: int) -> list[int]:
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    return list(range(0, n, every))


def _bar(items: list[int], progress: bool, desc: str):
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="frame", disable=not progress or len(items) < 2)


def export(path: str | Path, out_dir: str | Path, *, spec: Any = None, fields: str = "both", every: int = 1,
           method: str = "heaviside", progress: bool = True) -> ExportResult:
    """Export ``path`` (run, state file or recording) into ``out_dir`` (see the module docstring).

    Args:
        spec: scene spec replacing the one stored in a run/state file (walls and grid).
        fields: ``"both"`` (VTI and netCDF), ``"vti"``, ``"netcdf"`` or ``"none"``.
        every: export every ``every``-th frame.
        method: coarse-graining of runs, ``"heaviside"`` or ``"gaussian"``.
        progress: show a progress bar (tqdm) on stderr.
    """
    if fields not in FIELD_FORMATS:
        raise ValueError(f"fields must be one of {FIELD_FORMATS}, got {fields!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open_input(path, spec=spec) as inp:
        if isinstance(inp, RecordingInput):
            if spec is not None:
                raise ValueError(f"{path} is a recording: its grid comes with the data, --spec does not apply")
            res = _export_recording(inp, out, fields, every, progress)
        else:
            res = _export_run(inp, out, fields, every, method, progress)
    for name, entries in res.series.items():
        res.pvd[name] = vtk.write_pvd(out / f"{name}.pvd", entries)
    return res


def _file(out: Path, name: str, i: int, ext: str) -> Path:
    d = out / name
    d.mkdir(exist_ok=True)
    return (d / f"{name}_{i:06d}.{ext}").resolve()


# ---------------------------------------------------------------------------------------- runs
def _export_run(inp: RunInput, out: Path, fields: str, every: int, method: str, progress: bool) -> ExportResult:
    from granrom.core.cg import METHODS

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    res = ExportResult(kind=inp.kind, out_dir=out)
    idx = _frames(len(inp), every)
    spec = inp.spec
    walls = grid = box = None
    if spec is None:
        res.notes.append(f"{inp.path.name} holds no scene spec: walls and fields skipped "
                         "(give one with --spec pile|blade|FILE [--scale S])")
    else:
        walls, grid = scene_walls(spec), spec.grid()
        first, last = inp.snapshot(idx[0]), inp.snapshot(idx[-1])
        # corners of the plates, the points of the planes (the box walls), the grid and particles
        box = bounding_box(*(finite_corners(walls, s.body_position) for s in (first, last)),
                           *(placed_points(walls, s.body_position) for s in (first, last)),
                           *(_grid_box(grid, s) for s in (first, last)),
                           *(s.x + sg * s.radius[:, None] for s in (first, last) for sg in (-1, 1)))
    nc = None
    if grid is not None and fields in ("both", "netcdf"):
        from granrom.core.io.netcdf import NetCDFFields

        centres = _centres(np.asarray(grid.origin), grid.voxel_size, grid.shape)
        nc = NetCDFFields(out / "fields.nc", centres, frame=grid.frame,
                          attrs={"granrom_input": inp.path.name, "granrom_kind": inp.kind,
                                 "scene": str(inp.attrs.get("scene", getattr(spec, "scene", ""))),
                                 "coarse_graining": method, "grid": grid.to_json()})
        res.netcdf = nc.path
    try:
        for i in _bar(idx, progress, f"export {inp.path.name}"):
            snap = inp.snapshot(i)
            res.add("particles", vtk.write_particles(_file(out, "particles", i, "vtu"), snap), snap.t)
            if walls is not None:
                res.add("walls", vtk.write_walls(_file(out, "walls", i, "vtu"), walls, snap, box), snap.t)
            if len(snap.body_position):
                res.add("bodies", vtk.write_bodies(_file(out, "bodies", i, "vtu"), snap), snap.t)
            if grid is not None and fields != "none":
                origin, arrays, surface = _coarse_grain(snap, grid, method)
                if fields in ("both", "vti"):
                    res.add("fields", vtk.write_image(_file(out, "fields", i, "vti"), origin, grid.voxel_size, arrays),
                            snap.t)
                res.add("surface", vtk.write_surface(_file(out, "surface", i, "vtu"), origin, grid.voxel_size, surface),
                        snap.t)
                if nc is not None:
                    nc.append(snap.t, origin, arrays, surface, step=int(snap.step))
            res.frames += 1
    finally:
        if nc is not None:
            nc.close()
    return res


def _body_position(grid, snap) -> np.ndarray | None:
    if grid.body is None:
        return None
    if grid.body not in snap.body_names:
        raise ValueError(f"the grid moves with body {grid.body!r} but the frame has bodies {snap.body_names}")
    return np.asarray(snap.body_position[snap.body_names.index(grid.body)])


def _grid_box(grid, snap) -> np.ndarray:
    o = grid.world_origin(_body_position(grid, snap))
    return np.stack([o, o + np.asarray(grid.extent)])


def _centres(origin: np.ndarray, spacing: np.ndarray, shape) -> tuple[np.ndarray, ...]:
    return tuple(origin[a] + (np.arange(shape[a]) + 0.5) * spacing[a] for a in range(3))


def _coarse_grain(snap, grid, method: str) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """(world origin (3,) m, fields reshaped to the grid, surface (nx, ny) m) of one frame."""
    from granrom.core.cg import coarse_grain, particle_surface_height
    from granrom.core.dem.state import OUTLET

    origin = grid.world_origin(_body_position(grid, snap))
    keep = (np.asarray(snap.flags) & OUTLET) == 0
    x, r = snap.x[keep], snap.radius[keep]
    cg = coarse_grain(x, snap.v[keep], snap.mass[keep], r, grid, origin=origin, method=method)
    s = grid.shape
    arrays = {"mass_density": cg.mass_density.reshape(s), "velocity": cg.velocity.reshape(s + (3,)),
              "temperature": cg.temperature.reshape(s), "occupancy": cg.occupancy.reshape(s)}
    return origin, arrays, particle_surface_height(x, r, grid, origin=origin)


# ---------------------------------------------------------------------------------- recordings
def _export_recording(inp: RecordingInput, out: Path, fields: str, every: int, progress: bool) -> ExportResult:
    res = ExportResult(kind="recording", out_dir=out)
    idx = _frames(len(inp), every)
    if not idx:
        raise ValueError(f"{inp.path}: the recording has no frames")
    nx, ny, nz = inp.shape
    f0 = inp.frame(idx[0])
    moving = inp.moving
    base = np.zeros(3) if moving else f0.origin
    nc = None
    if fields in ("both", "netcdf"):
        from granrom.core.io.netcdf import NetCDFFields

        xc, yc, zc = _centres(base, f0.spacing, (nx, ny, max(nz, 1)))
        nc = NetCDFFields(out / "fields.nc", (xc, yc, zc if nz else np.zeros(0)),
                          frame="grid lower corner (grid_origin)" if moving else "world",
                          attrs={"granrom_input": inp.path.name, "granrom_kind": "recording",
                                 **{f"recording_{k}": v for k, v in inp.attrs.items()
                                    if isinstance(v, (int, float, str)) and k not in ("format", "version")}})
        res.netcdf = nc.path
    if nz == 0:
        res.notes.append("the recording has no voxel fields (only the surface)")
    try:
        for i in _bar(idx, progress, f"export {inp.path.name}"):
            fr = inp.frame(i)
            arrays = {}
            if fr.density is not None:
                arrays["density"] = np.asarray(fr.density)
            if fr.velocity is not None:
                arrays["velocity"] = np.asarray(fr.velocity)
            if arrays and fields in ("both", "vti"):
                res.add("fields", vtk.write_image(_file(out, "fields", i, "vti"), fr.origin, fr.spacing, arrays), fr.t)
            if fr.surface is not None:
                res.add("surface", vtk.write_surface(_file(out, "surface", i, "vtu"), fr.origin, fr.spacing,
                                                     fr.surface), fr.t)
            if nc is not None:
                forces = {"blade_force": fr.blade_force} if fr.blade_force is not None else None
                nc.append(fr.t, fr.origin, arrays if nz else None, fr.surface, forces, tick=int(fr.tick),
                          flags=int(fr.flags))
            res.frames += 1
    finally:
        if nc is not None:
            nc.close()
    return res
