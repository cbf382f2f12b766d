"""A range-sensor client: publishes surface height maps so the service predicts from them.

Sources of surfaces (each a function ``t (s) -> (nx, ny) heights, m``, on a column grid):

* :class:`SyntheticPile` -- a triangular heap whose crest moves back and forth in x;
* :class:`RecordedSurface` -- the surface of a recorded resolved run: the snapshot file that
  ``granrom simulate`` writes (granrom.core.dem.snapshot), the height per column being the top of
  the highest particle (``granrom.core.cg.particle_surface_height``), frames played at their
  recorded times.

The map's cells are the service grid's columns (origin and spacing from its ``out/density``
output, or from the scene's default grid if the service publishes nothing yet), so the service
samples every column exactly.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from granrom.core.grid import GridSpec


@dataclass
class ColumnGrid:
    """Columns of the map: ``shape`` (nx, ny), lower corner ``origin`` (3,) m, cell ``spacing`` (3,) m,
    and the vertical range ``[z0, z1]`` m of the voxel grid."""

    shape: tuple[int, int]
    origin: tuple[float, float, float]
    spacing: tuple[float, float, float]
    z0: float
    z1: float

    def as_grid(self) -> GridSpec:
        nz = max(1, int(round((self.z1 - self.z0) / self.spacing[2]))) if self.spacing[2] > 0 else 1
        return GridSpec(origin=self.origin, extent=(self.shape[0] * self.spacing[0], self.shape[1] * self.spacing[1],
                                                    self.z1 - self.z0), shape=(self.shape[0], self.shape[1], nz))

    @classmethod
    def of(cls, grid: GridSpec, origin=None) -> "ColumnGrid":
        o = tuple(float(v) for v in (grid.origin if origin is None else origin))
        vs = tuple(float(v) for v in grid.voxel_size)
        return cls(tuple(grid.shape[:2]), o, vs, o[2], o[2] + float(grid.extent[2]))

    @classmethod
    def from_output(cls, out) -> "ColumnGrid":
        """From a received ``density`` (nx, ny, nz) or ``velocity`` (nx, ny, nz, 3) output."""
        shp = np.asarray(out.data).shape
        o, s = tuple(out.origin), tuple(out.spacing)
        if min(s) <= 0:
            raise ValueError(f"output {out.key} carries no grid spacing ({s})")
        if len(shp) < 3:
            raise ValueError(f"output {out.key} of shape {shp} has no vertical extent; use density or velocity")
        z1 = o[2] + shp[2] * s[2]
        return cls((int(shp[0]), int(shp[1])), o, s, o[2], z1)


class SyntheticPile:
    """A moving triangular heap over the columns: height ``base + H * max(0, 1 - |x - xc(t)| / w)``
    with ``xc(t) = x_mid + A sin(2 pi t / period)``; clipped to the grid.

    Args:
        cols: the column grid.
        fill: base level as a fraction of the grid height.
        peak: heap height as a fraction of the grid height.
        width: heap half-width as a fraction of the grid's x extent.
        amplitude: crest excursion as a fraction of the x extent.
        period: s.
    """

    def __init__(self, cols: ColumnGrid, fill: float = 0.2, peak: float = 0.5, width: float = 0.3,
                 amplitude: float = 0.25, period: float = 10.0) -> None:
        if period <= 0:
            raise ValueError(f"period must be > 0 s, got {period}")
        self.cols = cols
        nx = cols.shape[0]
        self.x = cols.origin[0] + (np.arange(nx) + 0.5) * cols.spacing[0]
        ex = nx * cols.spacing[0]
        self.x_mid = cols.origin[0] + 0.5 * ex
        hz = cols.z1 - cols.z0
        self.base = cols.z0 + fill * hz
        self.H = peak * hz
        self.w = width * ex
        self.A = amplitude * ex
        self.period = float(period)

    def __call__(self, t: float) -> np.ndarray:
        xc = self.x_mid + self.A * math.sin(2 * math.pi * t / self.period)
        h = self.base + self.H * np.clip(1.0 - np.abs(self.x - xc) / self.w, 0.0, None)
        h = np.clip(h, self.cols.z0, self.cols.z1)
        return np.repeat(h[:, None], self.cols.shape[1], axis=1).astype(np.float32)


class RecordedSurface:
    """Surfaces of a recorded resolved run (a snapshot HDF5 file), played at the recorded times
    (looping when ``loop``). Heights are computed once per frame at start."""

    def __init__(self, path, cols: ColumnGrid, loop: bool = True, max_frames: int | None = None) -> None:
        from granrom.core.cg.fields import particle_surface_height
        from granrom.core.dem.snapshot import read_snapshots

        grid = cols.as_grid()
        ts, hs = [], []
        for i, snap in enumerate(read_snapshots(path)):
            if max_frames is not None and i >= max_frames:
                break
            if len(snap.x) == 0:
                h = np.full(cols.shape, cols.z0)
            else:
                h = particle_surface_height(snap.x, snap.radius, grid, origin=np.asarray(cols.origin))
            ts.append(float(snap.t))
            hs.append(np.asarray(h, dtype=np.float32))
        if not hs:
            raise ValueError(f"{path}: no snapshot frames")
        self.t = np.asarray(ts) - ts[0]
        self.h = np.stack(hs)
        self.loop = bool(loop)
        self.duration = float(self.t[-1]) if len(self.t) > 1 else 0.0

    def __call__(self, t: float) -> np.ndarray:
        if self.duration > 0 and self.loop:
            t = t % (self.duration + 1e-9)
        i = max(0, int(np.searchsorted(self.t, t, side="right")) - 1)
        return self.h[i]


def run_sensor(client, source, cols: ColumnGrid, *, rate_hz: float = 10.0, duration: float | None = None,
               on_publish=None) -> int:
    """Publish ``source(t)`` at ``rate_hz`` (absolute deadlines) for ``duration`` s (None = until
    interrupted); returns the number of maps published."""
    if not rate_hz > 0:
        raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
    period = 1.0 / rate_hz
    t0 = time.perf_counter()
    nxt = t0
    n = 0
    origin = (cols.origin[0], cols.origin[1], 0.0)
    spacing = (cols.spacing[0], cols.spacing[1], 0.0)
    while True:
        now = time.perf_counter()
        if now < nxt:
            time.sleep(nxt - now)
        t = time.perf_counter() - t0
        if duration is not None and t >= duration:
            return n
        h = source(t)
        client.send_height_map(h, origin, spacing)
        n += 1
        if on_publish is not None:
            on_publish(n, t, h)
        nxt += period
        if time.perf_counter() > nxt:
            nxt += (int((time.perf_counter() - nxt) // period) + 1) * period
