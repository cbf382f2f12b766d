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


def _faces(c: np.ndarray, occ: np.ndarray, a: int) -> np.ndarray:
    """Normal velocity on the (n_a + 1) faces along axis ``a``: the mean between two occupied
    voxels, else the occupied voxel's own value (0 between two empty voxels)."""
    cz = np.where(occ, c, 0.0)
    shape = list(c.shape)
    shape[a] += 1
    uf = np.zeros(shape)
    lo, hi = _along(a, slice(0, -1)), _along(a, slice(1, None))
    inner = np.where(occ[lo] & occ[hi], 0.5 * (cz[lo] + cz[hi]), cz[lo] + cz[hi])  # one side is 0 if empty
    uf[_along(a, slice(1, -1))] = inner
    uf[_along(a, slice(0, 1))] = cz[_along(a, slice(0, 1))]
    uf[_along(a, slice(-1, None))] = cz[_along(a, slice(-1, None))]
    return uf


def _divergence_of_faces(faces: list[np.ndarray], occ: np.ndarray, h: np.ndarray) -> np.ndarray:
    d = np.zeros(occ.shape)
    for a, uf in enumerate(faces):
        d += (uf[_along(a, slice(1, None))] - uf[_along(a, slice(0, -1))]) / h[a]
    return np.where(occ, d, 0.0)


def divergence(u: np.ndarray, occ: np.ndarray, h) -> np.ndarray:
    """Face-flux divergence (1/s) of ``u`` in each occupied voxel (0 elsewhere), with the face
    velocities of the module doc; shape (nx, ny, nz)."""
    occ = np.asarray(occ, dtype=bool)
    return _divergence_of_faces([_faces(u[..., a], occ, a) for a in range(3)], occ, np.asarray(h, np.float64))


def _system(occ: np.ndarray, h: np.ndarray):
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

    def __init__(self, h) -> None:
        self.h = np.asarray(h, dtype=np.float64)
        self._key: bytes | None = None
        self._sys = None
        self.factorisations = 0

    def __call__(self, u: np.ndarray, occ: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        occ = np.asarray(occ, dtype=bool)
        key = occ.tobytes() + bytes(str(occ.shape), "ascii")
        if key != self._key:
            self._sys = _system(occ, self.h) if occ.any() else None
            self._key = key
            self.factorisations += 1
        return _apply(u, occ, self.h, self._sys, out)


def divergence_free(u: np.ndarray, occ: np.ndarray, h, out: np.ndarray | None = None) -> np.ndarray:
    """The field ``u`` with its divergence over the occupied voxels removed (module doc).

    Returns ``out`` (a new array unless given; may be ``u`` itself)."""
    occ = np.asarray(occ, dtype=bool)
    h = np.asarray(h, dtype=np.float64)
    return _apply(u, occ, h, _system(occ, h) if occ.any() else None, out)


def _apply(u, occ, h, system, out):
    u = np.asarray(u, dtype=np.float64)
    res = np.array(u, copy=True)
    if system is not None:
        cells, lu = system
        faces = [_faces(u[..., a], occ, a) for a in range(3)]
        p = np.zeros(occ.shape)
        p.reshape(-1)[cells] = lu.solve(_divergence_of_faces(faces, occ, h).reshape(-1)[cells])
        for a, uf in enumerate(faces):
            lo, hi = _along(a, slice(0, -1)), _along(a, slice(1, None))
            touch = occ[lo] | occ[hi]  # interior faces next to an occupied voxel
            uf[_along(a, slice(1, -1))] -= np.where(touch, (p[hi] - p[lo]) / h[a], 0.0)
            res[..., a] = np.where(occ, 0.5 * (uf[lo] + uf[hi]), u[..., a])
    if out is None:
        return res
    out[...] = res
    return out
