"""Numba kernels for coarse-graining particles onto a regular voxel grid.

Pure functions on arrays; the orchestration (validation, workspaces, fields) is in
:mod:`granrom.core.cg`. Every kernel is ``nogil`` (the 60 Hz loop calls the Heaviside kernel
from its own thread) and writes into caller-provided output arrays, so a call allocates nothing
(the Gaussian kernel allocates three tiny per-axis scratch arrays). All are serial except
:func:`heaviside_deposit_parallel` (per-chunk scratch sums, for large particle counts).

Conventions (see :mod:`granrom.core.grid`): the grid's world lower corner is ``o`` (3,) m, the
voxel size ``h`` (3,) m, the shape ``(nx, ny, nz)``, and the flat voxel index is
``(i * ny + j) * nz + k``. Outputs are per-voxel *sums* (mass in kg, momentum in kg m/s,
m |v - u|^2 in J*2 = kg m^2/s^2, m v'v' in kg m^2/s^2); dividing by the voxel volume gives
densities, which the caller does.

Weights:

- ``heaviside``: particle ``a``'s bounding box ``[x_a - r_a, x_a + r_a]^3`` is intersected with
  each voxel; the weight is the overlap volume divided by the box volume ``(2 r_a)^3``
  (a product of three per-axis overlap fractions). Parts of the box outside the grid are
  dropped. A particle with ``r_a = 0`` is a point: weight 1 in the voxel that contains it
  (half-open voxels ``[lo, hi)``; the grid's upper faces are excluded).
- ``gaussian``: weight ``exp(-d^2 / 2R^2) / S_a`` for each voxel centre at distance
  ``d <= 3R`` from ``x_a``, where ``S_a`` sums ``exp(-d^2/2R^2)`` over *all* lattice centres
  within ``3R`` (the grid's lattice continued beyond its faces). So a particle whose cut-off
  sphere lies inside the grid deposits exactly its mass, and the share of the kernel that lies
  outside the grid is dropped. If no lattice centre lies within ``3R`` (R much smaller than the
  voxels), the particle falls back to the nearest-centre voxel with weight 1.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from granrom.core.jitflags import JIT, JIT_PARALLEL


@numba.njit(**JIT)
def _axis_range(lo: float, hi: float, n: int) -> tuple[int, int]:
    """Voxel index range [i0, i1] (inclusive, clipped to [0, n-1]) touched by [lo, hi] in voxel units."""
    i0 = int(math.floor(lo))
    i1 = int(math.floor(hi))  # a box ending exactly on a face gets a zero overlap there
    if i0 < 0:
        i0 = 0
    if i1 > n - 1:
        i1 = n - 1
    return i0, i1


@numba.njit(**JIT)
def _overlap(lo: float, hi: float, i: int) -> float:
    """Fraction of the interval [lo, hi] (voxel units, hi > lo) that lies in voxel [i, i+1]."""
    a = lo if lo > i else float(i)
    b = hi if hi < i + 1.0 else i + 1.0
    if b <= a:
        return 0.0
    return (b - a) / (hi - lo)


@numba.njit(**JIT)
def _box(xa, r, o, ih, n):
    """Box [xa - r, xa + r] on one axis in voxel units (lo, hi) and its clipped index range.

    A point (r = 0) gets the degenerate interval lo == hi and the voxel that contains it
    (half-open voxels); :func:`_frac` then gives it weight 1.
    """
    c = (xa - o) * ih
    lo = c - r * ih
    hi = c + r * ih
    if hi > lo:
        i0, i1 = _axis_range(lo, hi, n)
    else:
        i0 = int(math.floor(c))
        i1 = i0
        if i0 < 0 or i0 >= n:
            i1 = i0 - 1
    return lo, hi, i0, i1


@numba.njit(**JIT)
def _frac(lo, hi, i):
    """Share of [lo, hi] in voxel i (1 for a point, which is only asked about its own voxel)."""
    if hi > lo:
        return _overlap(lo, hi, i)
    return 1.0


@numba.njit(**JIT)
def _deposit_rows(x, v, mass, radius, o, ihx, ihy, ihz, nx, ny, nz, a0, a1, acc):
    """Add particles a0..a1-1 to ``acc`` (see :func:`heaviside_deposit`); ih* = 1 / voxel size."""
    for a in range(a0, a1):
        r = radius[a]
        lx, hx, i0, i1 = _box(x[a, 0], r, o[0], ihx, nx)
        if i0 > i1:
            continue
        ly, hy, j0, j1 = _box(x[a, 1], r, o[1], ihy, ny)
        if j0 > j1:
            continue
        lz, hz, k0, k1 = _box(x[a, 2], r, o[2], ihz, nz)
        if k0 > k1:
            continue
        ma = mass[a]
        vx = v[a, 0]
        vy = v[a, 1]
        vz = v[a, 2]
        e = vx * vx + vy * vy + vz * vz
        for i in range(i0, i1 + 1):
            wx = _frac(lx, hx, i) * ma
            for j in range(j0, j1 + 1):
                wxy = wx * _frac(ly, hy, j)
                base = (i * ny + j) * nz
                for k in range(k0, k1 + 1):
                    w = wxy * _frac(lz, hz, k)
                    f = base + k
                    acc[f, 0] += w
                    acc[f, 1] += w * vx
                    acc[f, 2] += w * vy
                    acc[f, 3] += w * vz
                    acc[f, 4] += w * e


@numba.njit(**JIT)
def heaviside_deposit(x, v, mass, radius, o, h, nx, ny, nz, acc):
    """Single pass of the Heaviside scheme: per-voxel sums of mass, momentum and m |v|^2.

    Args:
        x: (n, 3) positions, m. v: (n, 3) velocities, m/s.
        mass: (n,) kg. radius: (n,) m (>= 0).
        o: (3,) world lower corner, m. h: (3,) voxel size, m. nx, ny, nz: grid shape.
        acc: (nv, 5) output, overwritten: columns sum_a w_ai m_a (kg), sum_a w_ai m_a v_a
            (3 columns, kg m/s), sum_a w_ai m_a |v_a|^2 (kg m^2/s^2).
    """
    acc[:] = 0.0
    _deposit_rows(x, v, mass, radius, o, 1.0 / h[0], 1.0 / h[1], 1.0 / h[2], nx, ny, nz, 0, x.shape[0], acc)


@numba.njit(**JIT_PARALLEL)
def heaviside_deposit_parallel(x, v, mass, radius, o, h, nx, ny, nz, acc, part):
    """:func:`heaviside_deposit` over ``part.shape[0]`` contiguous chunks of the particles in
    parallel (``prange``), each into its own slice of ``part`` (nt, nv, 5) (scratch, overwritten),
    then summed into ``acc`` in chunk order. No two chunks write the same memory; the result
    differs from the serial kernel only by the order of the sums (round-off), and is the same for
    the same chunk count."""
    nt = part.shape[0]
    n = x.shape[0]
    ihx = 1.0 / h[0]
    ihy = 1.0 / h[1]
    ihz = 1.0 / h[2]
    for t in numba.prange(nt):
        pt = part[t]
        pt[:] = 0.0
        _deposit_rows(x, v, mass, radius, o, ihx, ihy, ihz, nx, ny, nz, (n * t) // nt, (n * (t + 1)) // nt, pt)
    acc[:] = 0.0
    for t in range(nt):
        for f in range(acc.shape[0]):
            for c in range(5):
                acc[f, c] += part[t, f, c]


@numba.njit(**JIT)
def heaviside_fluctuation(x, v, mass, radius, o, h, nx, ny, nz, u, t_out, s_out):
    """Second Heaviside pass: sums of m |v_a - u_i|^2 and m v' v'^T per voxel (v' = v_a - u_i).

    Args:
        u: (nv, 3) voxel velocity from the first pass, m/s.
        t_out: (nv,) output, overwritten: sum_a w_ai m_a |v'|^2, kg m^2/s^2.
        s_out: (nv, 3, 3) output, overwritten: sum_a w_ai m_a v' v'^T, kg m^2/s^2.
        Other arguments as :func:`heaviside_deposit`.
    """
    t_out[:] = 0.0
    s_out[:] = 0.0
    ihx = 1.0 / h[0]
    ihy = 1.0 / h[1]
    ihz = 1.0 / h[2]
    for a in range(x.shape[0]):
        r = radius[a]
        lx, hx, i0, i1 = _box(x[a, 0], r, o[0], ihx, nx)
        if i0 > i1:
            continue
        ly, hy, j0, j1 = _box(x[a, 1], r, o[1], ihy, ny)
        if j0 > j1:
            continue
        lz, hz, k0, k1 = _box(x[a, 2], r, o[2], ihz, nz)
        if k0 > k1:
            continue
        ma = mass[a]
        for i in range(i0, i1 + 1):
            wx = _frac(lx, hx, i) * ma
            for j in range(j0, j1 + 1):
                wxy = wx * _frac(ly, hy, j)
                base = (i * ny + j) * nz
                for k in range(k0, k1 + 1):
                    w = wxy * _frac(lz, hz, k)
                    f = base + k
                    dx = v[a, 0] - u[f, 0]
                    dy = v[a, 1] - u[f, 1]
                    dz = v[a, 2] - u[f, 2]
                    t_out[f] += w * (dx * dx + dy * dy + dz * dz)
                    _add_outer(s_out, f, w, dx, dy, dz)


@numba.njit(**JIT)
def _add_outer(s_out, f, w, dx, dy, dz):
    s_out[f, 0, 0] += w * dx * dx
    s_out[f, 1, 1] += w * dy * dy
    s_out[f, 2, 2] += w * dz * dz
    s_out[f, 0, 1] += w * dx * dy
    s_out[f, 0, 2] += w * dx * dz
    s_out[f, 1, 2] += w * dy * dz
    s_out[f, 1, 0] = s_out[f, 0, 1]
    s_out[f, 2, 0] = s_out[f, 0, 2]
    s_out[f, 2, 1] = s_out[f, 1, 2]


@numba.njit(**JIT)
def _gauss_axis(xa, o, h, cut, inv2r2, e):
    """Lattice centres within ``cut`` of ``xa`` on one axis (unclipped): first index, count; fills e."""
    c0 = int(math.ceil((xa - cut - o) / h - 0.5))
    c1 = int(math.floor((xa + cut - o) / h - 0.5))
    cnt = c1 - c0 + 1
    if cnt > e.shape[0]:
        cnt = e.shape[0]
    for q in range(cnt):
        d = o + (c0 + q + 0.5) * h - xa
        e[q] = math.exp(-d * d * inv2r2) if d * d <= cut * cut else 0.0
    return c0, cnt


@numba.njit(**JIT)
def gaussian_pass(x, v, mass, o, h, nx, ny, nz, R, u, acc, t_out, s_out, second):
    """Gaussian (3R cut-off, discretely normalised) deposit; pass 1 or pass 2.

    Pass 1 (``second=False``): overwrite ``acc`` (nv, 5) with the sums described in
    :func:`heaviside_deposit`. Pass 2 (``second=True``): overwrite ``t_out`` (nv,) with
    sum w m |v - u|^2 and ``s_out`` (nv, 3, 3) with sum w m v'v'^T, using ``u`` (nv, 3) m/s.

    Args:
        x: (n, 3) m, v: (n, 3) m/s, mass: (n,) kg, o/h: (3,) m, R: smoothing length, m.
    """
    if second:
        t_out[:] = 0.0
        s_out[:] = 0.0
    else:
        acc[:] = 0.0
    cut = 3.0 * R
    inv2r2 = 1.0 / (2.0 * R * R)
    cut2 = cut * cut
    nmax = 0
    for ax in range(3):
        c = int(2.0 * cut / h[ax]) + 3
        if c > nmax:
            nmax = c
    ex = np.empty(nmax)
    ey = np.empty(nmax)
    ez = np.empty(nmax)
    n = x.shape[0]
    for a in range(n):
        xa = x[a, 0]
        ya = x[a, 1]
        za = x[a, 2]
        ci, cx = _gauss_axis(xa, o[0], h[0], cut, inv2r2, ex)
        cj, cy = _gauss_axis(ya, o[1], h[1], cut, inv2r2, ey)
        ck, cz = _gauss_axis(za, o[2], h[2], cut, inv2r2, ez)
        # normalisation over the whole (unclipped) lattice inside the cut-off sphere
        s = 0.0
        for qi in range(cx):
            dx = o[0] + (ci + qi + 0.5) * h[0] - xa
            for qj in range(cy):
                dy = o[1] + (cj + qj + 0.5) * h[1] - ya
                dxy = dx * dx + dy * dy
                if dxy > cut2:
                    continue
                for qk in range(cz):
                    dz = o[2] + (ck + qk + 0.5) * h[2] - za
                    if dxy + dz * dz <= cut2:
                        s += ex[qi] * ey[qj] * ez[qk]
        ma = mass[a]
        if s <= 0.0:
            # no lattice centre within 3R: nearest-centre voxel takes the whole mass
            i = int(math.floor((xa - o[0]) / h[0]))
            j = int(math.floor((ya - o[1]) / h[1]))
            k = int(math.floor((za - o[2]) / h[2]))
            if i < 0 or i >= nx or j < 0 or j >= ny or k < 0 or k >= nz:
                continue
            _gauss_add(a, (i * ny + j) * nz + k, ma, v, u, acc, t_out, s_out, second)
            continue
        scale = ma / s
        for qi in range(cx):
            i = ci + qi
            if i < 0 or i >= nx:
                continue
            dx = o[0] + (i + 0.5) * h[0] - xa
            for qj in range(cy):
                j = cj + qj
                if j < 0 or j >= ny:
                    continue
                dy = o[1] + (j + 0.5) * h[1] - ya
                dxy = dx * dx + dy * dy
                if dxy > cut2:
                    continue
                base = (i * ny + j) * nz
                for qk in range(cz):
                    k = ck + qk
                    if k < 0 or k >= nz:
                        continue
                    dz = o[2] + (k + 0.5) * h[2] - za
                    if dxy + dz * dz > cut2:
                        continue
                    w = scale * ex[qi] * ey[qj] * ez[qk]
                    _gauss_add(a, base + k, w, v, u, acc, t_out, s_out, second)


@numba.njit(**JIT)
def _gauss_add(a, f, w, v, u, acc, t_out, s_out, second):
    vx = v[a, 0]
    vy = v[a, 1]
    vz = v[a, 2]
    if second:
        dx = vx - u[f, 0]
        dy = vy - u[f, 1]
        dz = vz - u[f, 2]
        t_out[f] += w * (dx * dx + dy * dy + dz * dz)
        _add_outer(s_out, f, w, dx, dy, dz)
    else:
        acc[f, 0] += w
        acc[f, 1] += w * vx
        acc[f, 2] += w * vy
        acc[f, 3] += w * vz
        acc[f, 4] += w * (vx * vx + vy * vy + vz * vz)


@numba.njit(**JIT)
def finish_fields(m_sum, p_sum, inv_vol, rho, mom, u):
    """Densities and velocity from per-voxel sums.

    Args:
        m_sum: (nv,) kg. p_sum: (nv, 3) kg m/s (may be column views of an accumulator).
        inv_vol: 1 / voxel volume, 1/m^3.
        rho: (nv,) out, kg/m^3. mom: (nv, 3) out, kg/(m^2 s). u: (nv, 3) out, m/s (0 where empty).
    """
    for f in range(m_sum.shape[0]):
        m = m_sum[f]
        rho[f] = m * inv_vol
        for c in range(3):
            mom[f, c] = p_sum[f, c] * inv_vol
            u[f, c] = p_sum[f, c] / m if m > 0.0 else 0.0


@numba.njit(**JIT)
def finish_temperature(m_sum, t_sum, temp):
    """temp (nv,) m^2/s^2 = t_sum / m_sum where m_sum > 0, else 0 (t_sum: sum w m |v'|^2)."""
    for f in range(m_sum.shape[0]):
        m = m_sum[f]
        temp[f] = t_sum[f] / m if m > 0.0 else 0.0


@numba.njit(**JIT)
def finish_temperature_onepass(acc, u, temp):
    """temp = sum w m |v|^2 / sum w m - |u|^2 (clipped at 0) from a (nv, 5) accumulator, m^2/s^2.

    Exact in exact arithmetic; in float64 the cancellation leaves ~1e-16 |u|^2 (so uniform
    motion gives |T| <~ 1e-15 |u|^2, clipped to >= 0).
    """
    for f in range(acc.shape[0]):
        m = acc[f, 0]
        if m > 0.0:
            t = acc[f, 4] / m - (u[f, 0] * u[f, 0] + u[f, 1] * u[f, 1] + u[f, 2] * u[f, 2])
            temp[f] = t if t > 0.0 else 0.0
        else:
            temp[f] = 0.0


@numba.njit(**JIT)
def particle_top(x, radius, o, h, nx, ny, lz_top, out):
    """Per-column max of z_a + r_a over particles whose centre lies in the column.

    Args:
        x: (n, 3) m. radius: (n,) m. o, h: (3,) m. nx, ny: columns. lz_top: grid top z (world), m.
        out: (nx, ny) in/out: initialised by the caller (grid bottom z); values clipped to lz_top.
    """
    for a in range(x.shape[0]):
        i = int(math.floor((x[a, 0] - o[0]) / h[0]))
        j = int(math.floor((x[a, 1] - o[1]) / h[1]))
        if i < 0 or i >= nx or j < 0 or j >= ny:
            continue
        z = x[a, 2] + radius[a]
        if z > lz_top:
            z = lz_top
        if z > out[i, j]:
            out[i, j] = z


@numba.njit(**JIT)
def check_particles(x, v, mass, radius):
    """One-pass input check: 0 = fine, 1 = non-finite x or v, 2 = mass < 0 or non-finite,
    3 = radius < 0 or non-finite.

    Branch-free or-reductions of one comparison per value (``abs(q) < inf`` is False for NaN and
    +-inf, ``0 <= q < inf`` also for negative values), so LLVM vectorises the loop (2.2x faster than the
    early-exit form's 1.05 ms: 0.47 ms for 95,000 particles)."""
    bad_xv = False
    bad_m = False
    bad_r = False
    for a in range(x.shape[0]):
        bad_xv |= not ((abs(x[a, 0]) < math.inf) & (abs(x[a, 1]) < math.inf) & (abs(x[a, 2]) < math.inf)
                       & (abs(v[a, 0]) < math.inf) & (abs(v[a, 1]) < math.inf) & (abs(v[a, 2]) < math.inf))
        bad_m |= not ((mass[a] >= 0.0) & (mass[a] < math.inf))
        bad_r |= not ((radius[a] >= 0.0) & (radius[a] < math.inf))
    if bad_xv:
        return 1
    if bad_m:
        return 2
    if bad_r:
        return 3
    return 0
