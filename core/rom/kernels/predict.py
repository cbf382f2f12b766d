"""Kernels of the runtime predictor (:mod:`granrom.core.rom.predictor`), numba ``nogil``, and
their numpy equivalents (used with ``NUMBA_DISABLE_JIT=1``). Outputs are float64.

``basis_t`` (p * nc, w): coefficient columns of voxel i and control entry k at row
``i * nc + k``; ``S`` (nc, w) the per-control sums over the occupied voxels; ``jp`` (nc,) the
control entries; ``intercept`` (t,); ``left_t`` (r, t) the low-rank left factor transposed.
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT

@numba.njit(**JIT)
def accumulate_columns(basis_t: np.ndarray, voxels: np.ndarray, signs: np.ndarray, S: np.ndarray) -> None:
    """S[k, :] += signs[a] * basis_t[voxels[a] * nc + k, :] for every a and k (nc = S.shape[0]).

    basis_t: (p, w) float32 (transposed coefficients, w = t, or the low-rank R^T, w = r);
    voxels: (m,) int64; signs: (m,) float64 (+1 / -1); S: (nc, w) float64, updated in place.
    """
    nc = S.shape[0]
    w = S.shape[1]
    for a in range(voxels.shape[0]):
        base = voxels[a] * nc
        sg = signs[a]
        for k in range(nc):
            row = basis_t[base + k]
            Sk = S[k]
            for j in range(w):
                Sk[j] += sg * row[j]


@numba.njit(**JIT)
def combine_full(S: np.ndarray, jp: np.ndarray, intercept: np.ndarray, out: np.ndarray) -> None:
    """out (t,) = intercept (t,) + sum_k jp[k] S[k] with S (nc, t)."""
    for j in range(out.shape[0]):
        out[j] = intercept[j]
    for k in range(S.shape[0]):
        w = jp[k]
        Sk = S[k]
        for j in range(out.shape[0]):
            out[j] += w * Sk[j]


@numba.njit(**JIT)
def combine_lowrank(S: np.ndarray, jp: np.ndarray, left_t: np.ndarray, intercept: np.ndarray, z: np.ndarray,
                    out: np.ndarray) -> None:
    """z (r,) = sum_k jp[k] S[k]; out (t,) = intercept + left_t.T @ z, left_t (r, t) = L^T.

    Written as r axpy passes over contiguous rows of L^T (vectorises without fastmath).
    """
    r = z.shape[0]
    for q in range(r):
        z[q] = 0.0
    for k in range(S.shape[0]):
        w = jp[k]
        for q in range(r):
            z[q] += w * S[k, q]
    for j in range(out.shape[0]):
        out[j] = intercept[j]
    for q in range(r):
        zq = z[q]
        row = left_t[q]
        for j in range(out.shape[0]):
            out[j] += zq * row[j]


def accumulate_numpy(basis_t, voxels, signs, S):
    nc, w = S.shape
    if voxels.size:
        S += np.einsum("a,akw->kw", signs, basis_t.reshape(-1, nc, w)[voxels].astype(np.float64))


def combine_full_numpy(S, jp, intercept, out):
    out[:] = intercept + jp @ S


def combine_lowrank_numpy(S, jp, left_t, intercept, z, out):
    z[:] = jp @ S
    out[:] = intercept + z @ left_t.astype(np.float64)
