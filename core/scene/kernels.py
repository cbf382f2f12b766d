"""Numba kernels of the scenes (pure functions on particle arrays, ``nogil``): the outlet's capture
and advance (no allocation) and the packing's random sequential addition.

Orchestration is in :mod:`granrom.core.scene.outlet` (exit-time records, removal, triggers) and
:mod:`granrom.core.scene.packing` (candidates, regions, levels).
Rows ``0..n-1`` are live; ``flags`` is the (cap,) uint8 particle flag array and the bits are
passed in as ints.
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT


@numba.njit(**JIT)
def capture(x: np.ndarray, v: np.ndarray, w: np.ndarray, flags: np.ndarray, mass: np.ndarray, n: int,
            z_outlet: float, x_centre: float, half_width: float, z_sink: float, velocity: float,
            outlet_bits: int, outlet_bit: int, captured: np.ndarray, gone: np.ndarray):
    """Capture particles entering the outlet and mark those below the sink.

    A live row not yet in the outlet with ``x[i, 2] < z_outlet`` and ``|x[i, 0] - x_centre| <
    half_width`` gets ``flags |= outlet_bits`` and its row is written to ``captured`` (cap,)
    int64; every outlet row gets ``v = (0, 0, -velocity)`` (m/s) and ``w = 0``; ``gone[i]``
    (cap,) bool is set for the outlet rows below ``z_sink`` (m) and cleared for the others.

    Returns ``(n_captured, n_gone, mass_gone)`` (kg).
    """
    nc = 0
    ng = 0
    mg = 0.0
    for i in range(n):
        fl = int(flags[i])
        inq = (fl & outlet_bit) != 0
        if not inq and x[i, 2] < z_outlet and abs(x[i, 0] - x_centre) < half_width:
            flags[i] = np.uint8(fl | outlet_bits)
            captured[nc] = i
            nc += 1
            inq = True
        g = False
        if inq:
            v[i, 0] = 0.0
            v[i, 1] = 0.0
            v[i, 2] = -velocity
            w[i, 0] = 0.0
            w[i, 1] = 0.0
            w[i, 2] = 0.0
            if x[i, 2] < z_sink:
                g = True
                ng += 1
                mg += mass[i]
        gone[i] = g
    return nc, ng, mg


@numba.njit(**JIT)
def advance_flagged(x: np.ndarray, v: np.ndarray, flags: np.ndarray, n: int, bit: int, dt: float) -> None:
    """``x[i] += v[i] * dt`` for the live rows with ``flags & bit`` (outlet particles moved as
    kinematic pistons when no engine integrates them); dt in s."""
    for i in range(n):
        if int(flags[i]) & bit:
            x[i, 0] += v[i, 0] * dt
            x[i, 1] += v[i, 1] * dt
            x[i, 2] += v[i, 2] * dt


@numba.njit(**JIT)
def _cell_of(x, lo, cell, dims):
    i = int((x[0] - lo[0]) / cell)
    j = int((x[1] - lo[1]) / cell)
    k = int((x[2] - lo[2]) / cell)
    i = min(max(i, 0), dims[0] - 1)
    j = min(max(j, 0), dims[1] - 1)
    k = min(max(k, 0), dims[2] - 1)
    return i, j, k


@numba.njit(**JIT)
def rsa_insert(cand, owner, radius, placed, pos, head, nxt, lo, cell, dims, gap):
    """Accept candidates in order (nogil kernel).

    Args:
        cand: (m, 3) candidate centres, m. owner: (m,) int64 sphere index of each candidate.
        radius: (n,) radii, m. placed: (n,) uint8, 1 = already placed (updated).
        pos: (n, 3) centres of placed spheres (updated).
        head: (nc,) int64 first sphere in each cell (-1 = none), nxt: (n,) int64 linked list
            (both updated). lo: (3,) cell-grid corner, cell: cell side (>= largest diameter), m;
            dims: (3,) int64 cells per axis.
        gap: extra clearance between spheres, m.

    Returns:
        number of spheres placed in this call.
    """
    count = 0
    for c in range(cand.shape[0]):
        a = owner[c]
        if placed[a]:
            continue
        x = cand[c]
        ra = radius[a]
        ci, cj, ck = _cell_of(x, lo, cell, dims)
        ok = True
        for di in range(-1, 2):
            ii = ci + di
            if ii < 0 or ii >= dims[0]:
                continue
            for dj in range(-1, 2):
                jj = cj + dj
                if jj < 0 or jj >= dims[1]:
                    continue
                for dk in range(-1, 2):
                    kk = ck + dk
                    if kk < 0 or kk >= dims[2]:
                        continue
                    b = head[(ii * dims[1] + jj) * dims[2] + kk]
                    while b >= 0:
                        dx = pos[b, 0] - x[0]
                        dy = pos[b, 1] - x[1]
                        dz = pos[b, 2] - x[2]
                        s = ra + radius[b] + gap
                        if dx * dx + dy * dy + dz * dz < s * s:
                            ok = False
                            break
                        b = nxt[b]
                    if not ok:
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            pos[a, 0] = x[0]
            pos[a, 1] = x[1]
            pos[a, 2] = x[2]
            placed[a] = 1
            cid = (ci * dims[1] + cj) * dims[2] + ck
            nxt[a] = head[cid]
            head[cid] = a
            count += 1
    return count
