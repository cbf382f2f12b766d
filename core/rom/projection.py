"""Volume-preserving correction of a predicted voxel velocity field (issue 15's packing lever).

The ridge model's field need not conserve volume: where its divergence is negative the reduced
particles advected by it pack ever closer (they have no contacts), and the surface an operator
sees sinks. :func:`divergence_free` removes the divergence of the field over the occupied voxels
by a pressure projection on the voxel grid (the incompressible-flow projection of a
marker-and-cell scheme):

- face velocities: the mean of the two voxels' normal components between two occupied voxels;
  the occupied voxel's own component on a face to an empty voxel (the free surface) or to the
  grid's boundary;
- ``laplace(p) = div(u*)`` over the occupied voxels, with ``p = 0`` in empty voxels (free
  surface: the flux through it is free) and no correction on the grid's boundary faces (the
  predicted flux through them, e.g. the outflow through an outlet at the bottom, is kept);
- ``u = u* - grad(p)`` on the faces, then each occupied voxel's component is the mean of its two
  faces. Empty voxels keep the predicted field.
- optionally (``bottom_flux``, (nx, ny) m/s, NaN = keep): the normal velocity through the
  grid's bottom faces, e.g. ``-j`` times the opened fraction of a face over the outlet, whose
  piston sets the outflow;
- optionally (``solid``, :func:`solid_voxels`): voxels inside the scene's walls are closed, as
  the grid's boundary, but with no flux: a face between an occupied voxel and a wall voxel
  carries zero normal velocity (no penetration) instead of the predicted one, so the material
  that the model moves into a wall is turned along it instead of treated as leaving through a
  free surface.

A region of occupied voxels with no free-surface face (a full grid) has a pressure fixed only up
to a constant: a small diagonal shift (``1e-9`` of the largest diagonal) picks one. Shapes:
``u`` (nx, ny, nz, 3) m/s, ``occ`` (nx, ny, nz) bool, ``h`` (3,) m. Pure numpy/scipy; a grid of
a few hundred voxels costs about a millisecond.
"""
from __future__ import annotations

import numpy as np


def _along(a: int, s: slice) -> tuple:
    """Index ``s`` along axis ``a`` of a 3-D array, everything along the others."""
    return tuple(s if k == a else slice(None) for k in range(3))


def _faces(c: np.ndarray, occ: np.ndarray, a: int, solid: np.ndarray | None = None) -> np.ndarray:
    """Normal velocity on the (n_a + 1) faces along axis ``a``: the mean between two occupied
    voxels, else the occupied voxel's own value (0 between two empty voxels), 0 on a face to a
    ``solid`` voxel (a wall: no flux through it)."""
    cz = np.where(occ, c, 0.0)
    shape = list(c.shape)
    shape[a] += 1
    uf = np.zeros(shape)
    lo, hi = _along(a, slice(0, -1)), _along(a, slice(1, None))
    inner = np.where(occ[lo] & occ[hi], 0.5 * (cz[lo] + cz[hi]), cz[lo] + cz[hi])  # one side is 0 if empty
    if solid is not None:
        inner = np.where(solid[lo] | solid[hi], 0.0, inner)
    uf[_along(a, slice(1, -1))] = inner
    uf[_along(a, slice(0, 1))] = cz[_along(a, slice(0, 1))]
    uf[_along(a, slice(-1, None))] = cz[_along(a, slice(-1, None))]
    return uf


def _divergence_of_faces(faces: list[np.ndarray], occ: np.ndarray, h: np.ndarray) -> np.ndarray:
    d = np.zeros(occ.shape)
    for a, uf in enumerate(faces):
        d += (uf[_along(a, slice(1, None))] - uf[_along(a, slice(0, -1))]) / h[a]
    return np.where(occ, d, 0.0)


def divergence(u: np.ndarray, occ: np.ndarray, h, solid: np.ndarray | None = None) -> np.ndarray:
    """Face-flux divergence (1/s) of ``u`` in each occupied voxel (0 elsewhere), with the face
    velocities of the module doc; shape (nx, ny, nz)."""
    occ = np.asarray(occ, dtype=bool)
    return _divergence_of_faces([_faces(u[..., a], occ, a, solid) for a in range(3)], occ, np.asarray(h, np.float64))


def solid_voxels(grid, walls) -> np.ndarray:
    """(nx, ny, nz) bool: the voxels whose centre lies behind a one-sided wall by more than half
    the voxel's shortest side, within the wall's rectangle (e.g. the hopper's inclined walls).
    ``grid`` a world-frame :class:`~granrom.core.grid.GridSpec`, ``walls`` the scene's
    :class:`~granrom.core.dem.state.Walls`."""
    c = grid.centres()  # (nv, 3), flat voxel order
    tol = 0.5 * float(np.min(grid.voxel_size))
    solid = np.zeros(c.shape[0], dtype=bool)
    for w in range(len(walls.normal)):
        if not walls.one_sided[w]:
            continue
        d = c - walls.point[w]
        dn = d @ walls.normal[w]
        a = d @ walls.axis_u[w]
        b = d @ walls.axis_v[w]
        solid |= (dn < -tol) & (np.abs(a) <= walls.half_u[w]) & (np.abs(b) <= walls.half_v[w])
    return solid.reshape(grid.shape)


def _system(occ: np.ndarray, h: np.ndarray, solid: np.ndarray | None = None):
    """The occupied voxels' flat indices and the LU factors of their pressure Laplacian."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import splu

    shape = occ.shape
    cells = np.flatnonzero(occ.reshape(-1))
    index = np.full(occ.size, -1, dtype=np.int64)
    index[cells] = np.arange(cells.size)
    index = index.reshape(shape)
    rows, cols, vals = [], [], []
    diag = np.zeros(cells.size)
    coords = np.array(np.unravel_index(cells, shape)).T  # (m, 3)
    for a in range(3):
        w = 1.0 / (h[a] * h[a])
        for step in (-1, 1):
            nb = coords.copy()
            nb[:, a] += step
            # a face on the grid's boundary gets no correction (the predicted flux is kept);
            # an occupied neighbour couples, an empty one has p = 0 (free surface)
            inside = (nb[:, a] >= 0) & (nb[:, a] < shape[a])
            if solid is not None:
                # a face to a wall voxel is closed, as the grid's boundary: no correction
                ins = np.flatnonzero(inside)
                inside[ins] = ~solid[nb[ins, 0], nb[ins, 1], nb[ins, 2]]
            nb_idx = np.full(cells.size, -1, dtype=np.int64)
            ins = np.flatnonzero(inside)
            nb_idx[ins] = index[nb[ins, 0], nb[ins, 1], nb[ins, 2]]
            diag[inside] -= w
            m = nb_idx >= 0
            rows.append(np.flatnonzero(m))
            cols.append(nb_idx[m])
            vals.append(np.full(int(m.sum()), w))
    shift = 1e-9 * float(np.abs(diag).max() or 1.0)
    ar = np.arange(cells.size)
    A = coo_matrix((np.concatenate(vals + [diag - shift]), (np.concatenate(rows + [ar]), np.concatenate(cols + [ar]))),
                   shape=(cells.size, cells.size)).tocsc()
    return cells, splu(A)


class DivergenceFree:
    """:func:`divergence_free` with the factorised system of the last occupancy kept (the
    occupancy changes slowly between predictions; only the right-hand side changes)."""

    def __init__(self, h, solid: np.ndarray | None = None) -> None:
        self.h = np.asarray(h, dtype=np.float64)
        self.solid = None if solid is None else np.asarray(solid, dtype=bool)
        self._key: bytes | None = None
        self._sys = None
        self.factorisations = 0

    def __call__(self, u: np.ndarray, occ: np.ndarray, out: np.ndarray | None = None,
                 bottom_flux: np.ndarray | None = None) -> np.ndarray:
        occ = np.asarray(occ, dtype=bool)
        if self.solid is not None:
            occ = occ & ~self.solid if (occ & self.solid).any() else occ
        key = occ.tobytes() + bytes(str(occ.shape), "ascii")
        if key != self._key:
            self._sys = _system(occ, self.h, self.solid) if occ.any() else None
            self._key = key
            self.factorisations += 1
        return _apply(u, occ, self.h, self._sys, out, self.solid, bottom_flux)


def divergence_free(u: np.ndarray, occ: np.ndarray, h, out: np.ndarray | None = None,
                    solid: np.ndarray | None = None) -> np.ndarray:
    """The field ``u`` with its divergence over the occupied voxels removed (module doc).
    ``solid`` (nx, ny, nz) bool: wall voxels (:func:`solid_voxels`); faces to them carry no flux
    and get no correction (an occupied solid voxel counts as solid).

    Returns ``out`` (a new array unless given; may be ``u`` itself)."""
    occ = np.asarray(occ, dtype=bool)
    if solid is not None:
        solid = np.asarray(solid, dtype=bool)
        occ = occ & ~solid
    h = np.asarray(h, dtype=np.float64)
    return _apply(u, occ, h, _system(occ, h, solid) if occ.any() else None, out, solid)


def _apply(u, occ, h, system, out, solid=None, bottom_flux=None):
    u = np.asarray(u, dtype=np.float64)
    res = np.array(u, copy=True)
    if system is not None:
        cells, lu = system
        faces = [_faces(u[..., a], occ, a, solid) for a in range(3)]
        if bottom_flux is not None:
            # the grid's bottom faces under occupied voxels: the given normal velocity where finite
            bf = faces[2][:, :, 0]
            set_ = np.isfinite(bottom_flux) & occ[:, :, 0]
            bf[set_] = bottom_flux[set_]
        p = np.zeros(occ.shape)
        p.reshape(-1)[cells] = lu.solve(_divergence_of_faces(faces, occ, h).reshape(-1)[cells])
        for a, uf in enumerate(faces):
            lo, hi = _along(a, slice(0, -1)), _along(a, slice(1, None))
            touch = occ[lo] | occ[hi]  # interior faces next to an occupied voxel
            if solid is not None:
                touch &= ~(solid[lo] | solid[hi])  # closed wall faces stay at zero flux
            uf[_along(a, slice(1, -1))] -= np.where(touch, (p[hi] - p[lo]) / h[a], 0.0)
            res[..., a] = np.where(occ, 0.5 * (uf[lo] + uf[hi]), u[..., a])
    if out is None:
        return res
    out[...] = res
    return out
