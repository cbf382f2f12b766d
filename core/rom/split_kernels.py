"""Numba kernels of the adaptive split (paper 3.5) and the reduced-set bookkeeping.

Pure functions on arrays, ``nogil``, writing into preallocated outputs; orchestration is in
:mod:`granrom.core.rom.adaptive` and :mod:`granrom.core.rom.reduced`. Conventions as in
:mod:`granrom.core.rom.interp` (grid ``origin``/``h``/``shape``, live rows ``0..n-1``, uint8
``mask`` rows, particle ``flags`` bits passed in as ints).
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT, JIT_PARALLEL

@numba.njit(**JIT_PARALLEL)
def relative_speed(v: np.ndarray, u: np.ndarray, n: int, out: np.ndarray) -> None:
    """``out[a] = |v[a] - u[a]|`` (m/s) for the live rows."""
    for a in numba.prange(n):
        d0 = v[a, 0] - u[a, 0]
        d1 = v[a, 1] - u[a, 1]
        d2 = v[a, 2] - u[a, 2]
        out[a] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@numba.njit(**JIT_PARALLEL)
def settled_mask(v: np.ndarray, u: np.ndarray, flags: np.ndarray, n: int, speed: float, reduced_bit: int,
                 outlet_bit: int, out: np.ndarray) -> None:
    """``out[a] = 1`` for particles that belong to the bulk: reduced ones, and resolved ones
    moving with the field to within ``speed`` (m/s); outlet particles excluded."""
    for a in numba.prange(n):
        fl = int(flags[a])
        if fl & outlet_bit:
            out[a] = 0
        elif fl & reduced_bit:
            out[a] = 1
        else:
            d0 = v[a, 0] - u[a, 0]
            d1 = v[a, 1] - u[a, 1]
            d2 = v[a, 2] - u[a, 2]
            out[a] = 1 if d0 * d0 + d1 * d1 + d2 * d2 <= speed * speed else 0


@numba.njit(**JIT_PARALLEL)
def classify(x: np.ndarray, v: np.ndarray, w: np.ndarray, f: np.ndarray, mass: np.ndarray, radius: np.ndarray,
             flags: np.ndarray,
             n: int, u: np.ndarray, inside: np.ndarray, origin: np.ndarray, h: np.ndarray, shape: np.ndarray,
             surface: np.ndarray, use_depth: bool, depth: float, threshold: float, impulse_speed: float,
             impulse_dt: float, occ: np.ndarray, need_support: bool, outside_rest: bool, rest_threshold: float,
             reduced_bits: int, reduced_bit: int,
             outlet_bit: int) -> None:
    """Adaptive split into resolved (A) and reduced (B) sets (paper 3.5), in place on ``flags``.

    Per live particle ``a`` (outlet particles untouched), with ``u[a]`` the field at its
    position and ``inside[a]`` whether it lies in the grid:

    - outside the grid: resolved; with ``outside_rest`` (zero field outside) it turns reduced
      (frozen, u = 0) once ``|v| <= rest_threshold`` (m/s) and stays so while outside;
    - inside, within ``depth`` (m) below ``surface`` (nx, ny) of its column (``use_depth``):
      resolved;
    - inside, resolved: turns reduced when ``|v - u| <= threshold`` (m/s) and it is supported
      (the voxel below its lowest point is occupied in ``occ`` (nx, ny, nz), or it is in the
      bottom layer; checked only with ``need_support``) -- a particle momentarily at rest in
      the air stays resolved;
    - inside, reduced: turns resolved when the last contact impulse ``|f| impulse_dt / m``
      exceeds ``impulse_speed`` (m/s; <= 0 disables) and it lacks that support.

    Reduced particles get ``flags |= reduced_bits`` (REDUCED | KINEMATIC) and ``v = u``, ``w = 0``;
    particles turning resolved get those bits cleared and start from ``v = u``.
    """
    for a in numba.prange(n):
        fl = int(flags[a])
        if fl & outlet_bit:
            continue
        was_b = (fl & reduced_bit) != 0
        to_b = False
        if inside[a] == 0:
            if outside_rest:
                if was_b:
                    to_b = True
                else:
                    sp = np.sqrt(v[a, 0] ** 2 + v[a, 1] ** 2 + v[a, 2] ** 2)
                    to_b = sp <= rest_threshold
        else:
            i = min(max(int(np.floor((x[a, 0] - origin[0]) / h[0])), 0), shape[0] - 1)
            j = min(max(int(np.floor((x[a, 1] - origin[1]) / h[1])), 0), shape[1] - 1)
            # support: the voxel under the one holding the particle's lowest point is occupied
            # (or that point is in the bottom layer); the particle's own box cannot reach it
            kb = int(np.floor((x[a, 2] - radius[a] - origin[2]) / h[2]))
            supported = (not need_support) or kb <= 0 or kb > shape[2] or occ[i, j, kb - 1]
            if use_depth and surface[i, j] - x[a, 2] < depth:
                to_b = False
            elif was_b:
                to_b = True
                if impulse_speed > 0.0 and mass[a] > 0.0:
                    fm = np.sqrt(f[a, 0] ** 2 + f[a, 1] ** 2 + f[a, 2] ** 2)
                    if fm * impulse_dt / mass[a] > impulse_speed:
                        to_b = supported
            else:
                d0 = v[a, 0] - u[a, 0]
                d1 = v[a, 1] - u[a, 1]
                d2 = v[a, 2] - u[a, 2]
                to_b = supported and d0 * d0 + d1 * d1 + d2 * d2 <= threshold * threshold
        if to_b:
            flags[a] = np.uint8(fl | reduced_bits)
            v[a, 0] = u[a, 0]
            v[a, 1] = u[a, 1]
            v[a, 2] = u[a, 2]
            w[a, 0] = 0.0
            w[a, 1] = 0.0
            w[a, 2] = 0.0
        elif was_b:
            flags[a] = np.uint8(fl & ~reduced_bits)
            v[a, 0] = u[a, 0]
            v[a, 1] = u[a, 1]
            v[a, 2] = u[a, 2]


@numba.njit(**JIT_PARALLEL)
def copy_masked(dst: np.ndarray, src: np.ndarray, mask: np.ndarray, n: int) -> None:
    """``dst[a] = src[a]`` (rows of (cap, 3)) where ``mask[a] == 1``."""
    for a in numba.prange(n):
        if mask[a] != 0:
            dst[a, 0] = src[a, 0]
            dst[a, 1] = src[a, 1]
            dst[a, 2] = src[a, 2]


@numba.njit(**JIT)
def surface_height(x: np.ndarray, radius: np.ndarray, mask: np.ndarray, n: int, origin: np.ndarray,
                   h: np.ndarray, shape: np.ndarray, base: float, out: np.ndarray) -> None:
    """Tracked surface: ``out`` (nx, ny) = max(z + r) of the masked particles per grid column
    (m, world); particles outside the columns are ignored; empty columns get ``base``."""
    out[:, :] = base
    for a in range(n):
        if mask[a] == 0:
            continue
        i = int(np.floor((x[a, 0] - origin[0]) / h[0]))
        j = int(np.floor((x[a, 1] - origin[1]) / h[1]))
        if i < 0 or j < 0 or i >= shape[0] or j >= shape[1]:
            continue
        top = x[a, 2] + radius[a]
        if top > out[i, j]:
            out[i, j] = top


@numba.njit(**JIT_PARALLEL)
def mark_reduced(flags: np.ndarray, n: int, outlet_bit: int, reduced_bit: int, mask: np.ndarray) -> None:
    """Fully reduced, no engine: every live row not in the outlet gets ``reduced_bit`` and
    ``mask = 1``; outlet rows lose ``reduced_bit`` and get ``mask = 0``."""
    for a in numba.prange(n):
        fl = int(flags[a])
        if fl & outlet_bit:
            flags[a] = np.uint8(fl & ~reduced_bit)
            mask[a] = 0
        else:
            flags[a] = np.uint8(fl | reduced_bit)
            mask[a] = 1
