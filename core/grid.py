"""Voxel grid specification shared by coarse-graining, datasets, the predictor and the wire.

A grid is an axis-aligned box ``[origin, origin + extent]`` (m) divided into
``shape = (nx, ny, nz)`` voxels of size ``extent / shape``. Voxel ``(i, j, k)`` has centre
``origin + (i + 0.5, j + 0.5, k + 0.5) * voxel_size``.

Flat voxel order is C order over ``(nx, ny, nz)``: ``flat = (i * ny + j) * nz + k``. Every
per-voxel array in granrom (density ``(nv,)``, velocity ``(nv, 3)``, occupancy ``(nv,)``) uses
this order; reshaping a flat array to ``shape`` (``(nx, ny, nz)`` or ``(nx, ny, nz, 3)``) is a
plain ``reshape``.

``frame`` is ``"world"`` for a fixed grid (the pile), or ``"body:<name>"`` for a grid that moves
with a body (the blade's co-moving grid). For a body frame, ``origin`` is the grid's lower corner
relative to the body's reference point, axes stay parallel to the world axes, and every sampled
quantity (velocity, force) is in world coordinates, as in the paper.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass(frozen=True)
class GridSpec:
    """A regular voxel grid.

    Attributes:
        origin: (3,) lower corner, m (relative to the body for a body frame).
        extent: (3,) side lengths L = (Lx, Ly, Lz), m.
        shape: (3,) voxel counts (nx, ny, nz).
        frame: ``"world"`` or ``"body:<name>"``.
    """

    origin: tuple[float, float, float]
    extent: tuple[float, float, float]
    shape: tuple[int, int, int]
    frame: str = field(default="world")

    def __post_init__(self) -> None:
        o = tuple(float(v) for v in self.origin)
        e = tuple(float(v) for v in self.extent)
        s = tuple(int(v) for v in self.shape)
        if len(o) != 3 or len(e) != 3 or len(s) != 3:
            raise ValueError("GridSpec origin, extent and shape must each have 3 entries")
        if not all(np.isfinite(o)) or not all(np.isfinite(e)):
            raise ValueError(f"GridSpec origin/extent must be finite, got {o}, {e}")
        if min(e) <= 0:
            raise ValueError(f"GridSpec extent must be positive, got {e}")
        if min(s) < 1:
            raise ValueError(f"GridSpec shape must be >= 1 per axis, got {s}")
        if not (self.frame == "world" or self.frame.startswith("body:")):
            raise ValueError(f"GridSpec frame must be 'world' or 'body:<name>', got {self.frame!r}")
        object.__setattr__(self, "origin", o)
        object.__setattr__(self, "extent", e)
        object.__setattr__(self, "shape", s)

    # -- derived -------------------------------------------------------------------------
    @property
    def n_voxels(self) -> int:
        """Number of voxels nv = nx * ny * nz."""
        return int(self.shape[0] * self.shape[1] * self.shape[2])

    @property
    def voxel_size(self) -> np.ndarray:
        """(3,) voxel side lengths, m."""
        return np.asarray(self.extent) / np.asarray(self.shape)

    @property
    def voxel_volume(self) -> float:
        """Volume of one voxel, m^3."""
        return float(np.prod(self.voxel_size))

    @property
    def body(self) -> str | None:
        """Name of the body the grid moves with, or None for a world grid."""
        return self.frame[5:] if self.frame.startswith("body:") else None

    def world_origin(self, body_position: np.ndarray | None = None) -> np.ndarray:
        """(3,) world-frame lower corner; ``body_position`` (3,) is required for a body frame."""
        o = np.asarray(self.origin, dtype=np.float64)
        if self.body is None:
            return o
        if body_position is None:
            raise ValueError(f"grid in frame {self.frame!r} needs the body position")
        return o + np.asarray(body_position, dtype=np.float64)

    def centres(self, body_position: np.ndarray | None = None) -> np.ndarray:
        """(nv, 3) voxel centres in world coordinates, flat C order, m."""
        h = self.voxel_size
        idx = np.indices(self.shape).reshape(3, -1).T
        return self.world_origin(body_position) + (idx + 0.5) * h

    # -- serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "GridSpec":
        return cls(origin=tuple(d["origin"]), extent=tuple(d["extent"]), shape=tuple(d["shape"]),
                   frame=d.get("frame", "world"))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, s: str) -> "GridSpec":
        return cls.from_dict(json.loads(s))


def grid_of(obj) -> GridSpec:
    """The :class:`GridSpec` of ``obj``: anything with a ``grid`` attribute (a model file's
    :class:`~granrom.core.rom.modelfile.RomModel`, a predictor's model) holding a GridSpec or its
    dict; raises ValueError without one."""
    g = getattr(obj, "grid", None)
    if isinstance(g, GridSpec):
        return g
    if isinstance(g, dict):
        return GridSpec.from_dict(g)
    raise ValueError(f"{type(obj).__name__} has no grid")
