"""VTK XML files for ParaView: particles, walls and surfaces as VTU (meshio), voxel fields as
VTI image data and time series as PVD collections (pyevtk). All binary; lengths in m, SI units.

Arrays written (docs/units.md has the conventions):

- particles (VTU, one vertex cell per particle; point data): ``velocity`` (n, 3) m/s,
  ``angular_velocity`` (n, 3) rad/s, ``radius`` m, ``mass`` kg, ``id`` int64, ``flags``
  uint8 (bits KINEMATIC 1, SLEEPING 2, REDUCED 4, OUTLET 8), ``reduced`` uint8 (1: set B, moved
  by the reduced model's field; 0: set A, resolved DEM).
- walls (VTU, one quad per wall; cell data): ``wall`` index, ``body`` index (-1 static),
  ``one_sided``, ``friction``, ``body_velocity`` (W, 3) m/s and ``body_reaction`` (W, 3) N of the
  wall's body (zero for static walls).
- bodies (VTU, one vertex per kinematic body at its reference point; point data): ``body``
  index, ``velocity`` (B, 3) m/s, ``reaction`` (B, 3) N (force of the carrier on the body),
  ``contact_force`` (B, 3) N (sum of the particle forces on its plates).
- fields (VTI, cell data: one cell per voxel, x fastest as VTK stores it): the arrays given,
  scalars (nx, ny, nz) or vectors (nx, ny, nz, 3) in granrom's C order.
- surface (VTU, one flat quad per grid column at the surface height; cell data ``height`` m).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from granrom.core.dem.state import REDUCED, Walls
from granrom.core.io.walls import wall_quads

EXTRA_HINT = "granrom export needs the 'export' extra: pip install 'granrom[export]'"


def _meshio():
    try:
        import meshio
    except ImportError:
        raise ImportError(f"meshio is not installed; {EXTRA_HINT}") from None
    return meshio


def _pyevtk():
    try:
        from pyevtk import hl, vtk
    except ImportError:
        raise ImportError(f"pyevtk is not installed; {EXTRA_HINT}") from None
    return hl, vtk


def write_particles(path: str | Path, snap: Any) -> Path:
    """Particles of a :class:`~granrom.core.dem.snapshot.Snapshot` as a binary VTU file."""
    meshio = _meshio()
    n = len(snap.ids)
    flags = np.asarray(snap.flags, dtype=np.uint8)
    mesh = meshio.Mesh(
        np.asarray(snap.x, dtype=np.float64).reshape(n, 3),
        [("vertex", np.arange(n, dtype=np.int64).reshape(n, 1))],
        point_data={"velocity": np.asarray(snap.v, dtype=np.float64).reshape(n, 3),
                    "angular_velocity": np.asarray(snap.w, dtype=np.float64).reshape(n, 3),
                    "radius": np.asarray(snap.radius, dtype=np.float64), "mass": np.asarray(snap.mass, dtype=np.float64),
                    "id": np.asarray(snap.ids, dtype=np.int64), "flags": flags,
                    "reduced": ((flags & REDUCED) != 0).astype(np.uint8)})
    meshio.write(os.fspath(path), mesh, file_format="vtu", binary=True)
    return Path(path)


def write_walls(path: str | Path, walls: Walls, snap: Any, box: np.ndarray) -> Path:
    """Walls and plates at the frame's body positions (``snap.body_position`` (B, 3) m) as quads
    cut to ``box`` ((2, 3) m), a binary VTU file."""
    meshio = _meshio()
    bp = np.asarray(snap.body_position, dtype=np.float64).reshape(-1, 3)
    pts, quads = wall_quads(walls, bp, box)
    body = np.asarray(walls.body, dtype=np.int64)
    bvel = np.zeros((walls.count, 3))
    brea = np.zeros((walls.count, 3))
    on = body >= 0
    if on.any():
        bvel[on] = np.asarray(snap.body_velocity, dtype=np.float64).reshape(-1, 3)[body[on]]
        brea[on] = np.asarray(snap.body_reaction, dtype=np.float64).reshape(-1, 3)[body[on]]
    cd = {"wall": np.arange(walls.count, dtype=np.int32), "body": body.astype(np.int32),
          "one_sided": np.asarray(walls.one_sided, dtype=np.uint8),
          "friction": np.asarray(walls.friction, dtype=np.float64), "body_velocity": bvel, "body_reaction": brea}
    mesh = meshio.Mesh(pts, [("quad", quads)], cell_data={k: [v] for k, v in cd.items()})
    meshio.write(os.fspath(path), mesh, file_format="vtu", binary=True)
    return Path(path)


def write_bodies(path: str | Path, snap: Any) -> Path:
    """The kinematic bodies of a snapshot (reference points, velocity, reaction) as a binary VTU."""
    meshio = _meshio()
    pos = np.asarray(snap.body_position, dtype=np.float64).reshape(-1, 3)
    b = len(pos)
    pd = {"body": np.arange(b, dtype=np.int32),
          "velocity": np.asarray(snap.body_velocity, dtype=np.float64).reshape(b, 3),
          "reaction": np.asarray(snap.body_reaction, dtype=np.float64).reshape(b, 3),
          "contact_force": np.asarray(snap.body_contact_force, dtype=np.float64).reshape(b, 3)}
    mesh = meshio.Mesh(pos, [("vertex", np.arange(b, dtype=np.int64).reshape(b, 1))], point_data=pd)
    meshio.write(os.fspath(path), mesh, file_format="vtu", binary=True)
    return Path(path)


def write_surface(path: str | Path, origin: np.ndarray, spacing: np.ndarray, height: np.ndarray) -> Path:
    """A height map (nx, ny) of world z (m) over the grid columns (lower corner ``origin`` (3,),
    column size ``spacing[:2]``, m) as one flat quad per column at its height, a binary VTU."""
    meshio = _meshio()
    h = np.asarray(height, dtype=np.float64)
    if h.ndim != 2:
        raise ValueError(f"surface must be (nx, ny), got shape {h.shape}")
    nx, ny = h.shape
    o, d = np.asarray(origin, dtype=np.float64), np.asarray(spacing, dtype=np.float64)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x0, y0 = (o[0] + i * d[0]).ravel(), (o[1] + j * d[1]).ravel()
    x1, y1 = x0 + d[0], y0 + d[1]
    z = h.ravel()
    pts = np.stack([np.stack(c, -1) for c in ((x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z))], 1).reshape(-1, 3)
    quads = np.arange(4 * nx * ny, dtype=np.int64).reshape(-1, 4)
    mesh = meshio.Mesh(pts, [("quad", quads)], cell_data={"height": [z.copy()]})
    meshio.write(os.fspath(path), mesh, file_format="vtu", binary=True)
    return Path(path)


def write_image(path: str | Path, origin: np.ndarray, spacing: np.ndarray, arrays: dict[str, np.ndarray]) -> Path:
    """Voxel fields as VTI image data (one cell per voxel; lower corner ``origin`` (3,) m, voxel
    size ``spacing`` (3,) m). ``arrays``: name -> (nx, ny, nz) scalars or (nx, ny, nz, 3) vectors
    in granrom's C voxel order; bool arrays are written as uint8."""
    hl, _ = _pyevtk()
    path = Path(path)
    if path.suffix != ".vti":
        raise ValueError(f"an image data file ends in .vti, got {path.name}")
    cell: dict[str, Any] = {}
    shape = None
    for name, a in arrays.items():
        a = np.asarray(a)
        if a.dtype == np.bool_:
            a = a.astype(np.uint8)
        s = a.shape[:3]
        if shape is not None and s != shape:
            raise ValueError(f"field {name} has grid shape {s}, the others {shape}")
        shape = s
        if a.ndim == 4 and a.shape[3] == 3:
            cell[name] = tuple(np.ascontiguousarray(a[..., c]) for c in range(3))
        elif a.ndim == 3:
            cell[name] = np.ascontiguousarray(a)
        else:
            raise ValueError(f"field {name} must be (nx, ny, nz) or (nx, ny, nz, 3), got {a.shape}")
    if not cell:
        raise ValueError("write_image needs at least one array")
    hl.imageToVTK(os.fspath(path.with_suffix("")), origin=tuple(float(v) for v in origin),
                  spacing=tuple(float(v) for v in spacing), cellData=cell)
    return path


def write_pvd(path: str | Path, entries: list[tuple[str | Path, float]]) -> Path:
    """A ParaView collection (.pvd) indexing ``entries`` (file, time s); file names are stored
    relative to the .pvd's folder."""
    _, vtk = _pyevtk()
    path = Path(path)
    if path.suffix != ".pvd":
        raise ValueError(f"a collection file ends in .pvd, got {path.name}")
    g = vtk.VtkGroup(os.fspath(path.with_suffix("")))
    for f, t in entries:
        g.addFile(os.fspath(f), sim_time=repr(float(t)))
    g.save()
    return path
