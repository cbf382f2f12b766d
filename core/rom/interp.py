"""Numba kernels of the reduced DEM: field interpolation, advection, wall projection, binning.

Pure functions on arrays (no classes, no I/O); orchestration is in
:mod:`granrom.core.rom.reduced` and :mod:`granrom.core.rom.adaptive`. Every kernel is
``nogil`` and writes into preallocated output arrays, so the 60 Hz loop allocates nothing.

Conventions (see :mod:`granrom.core.grid`):

- ``origin`` (3,) world lower corner of the grid, m; ``h`` (3,) voxel size, m;
  ``shape`` (3,) int64 voxel counts; ``field`` (nv * 3,) velocity at the voxel centres, m/s:
  the (nv, 3) predictor output raveled in C order (voxel-major, flat voxel order of GridSpec).
- Trilinear interpolation is between voxel **centres**. Between the outermost centres and the
  grid faces (half a voxel) the value is clamped to the nearest centre (constant
  extrapolation), so a particle sees a continuous field everywhere in the box.
- Outside the box the field is either the clamped boundary value (``outside_zero = False``)
  or zero (``outside_zero = True``, the blade's co-moving grid, paper 5.2).
- Particle rows ``0..n-1`` are live; a ``mask`` (uint8) row value 1 selects the rows a kernel
  acts on.
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT, JIT_PARALLEL


@numba.njit(**JIT)
def _axis(xc: float, o: float, hh: float, m: int):
    """Lower centre index along one axis and the weight of the next centre (clamped to the
    outermost centres); the caller steps to the next centre only when ``i < m - 1``."""
    s = (xc - o) / hh - 0.5
    if s <= 0.0:
        return 0, 0.0
    if s >= m - 1.0:
        return m - 1, 0.0
    i0 = int(s)
    return i0, s - i0


@numba.njit(**JIT)
def inside_box(px: float, py: float, pz: float, origin: np.ndarray, h: np.ndarray,
               shape: np.ndarray) -> bool:
    """True if the point lies in the closed grid box."""
    return (origin[0] <= px <= origin[0] + h[0] * shape[0]
            and origin[1] <= py <= origin[1] + h[1] * shape[1]
            and origin[2] <= pz <= origin[2] + h[2] * shape[2])


@numba.njit(**JIT)
def interp_point(px: float, py: float, pz: float, origin: np.ndarray, h: np.ndarray, shape: np.ndarray,
                 field: np.ndarray, outside_zero: bool):
    """Trilinear field value at one point: returns ``(ux, uy, uz, inside)`` (m/s, bool).

    ``field`` is the flat (nv * 3,) C-order field (``(nx, ny, nz, 3)`` raveled)."""
    inside = inside_box(px, py, pz, origin, h, shape)
    if outside_zero and not inside:
        return 0.0, 0.0, 0.0, inside
    nx, ny, nz = shape[0], shape[1], shape[2]
    i, fx = _axis(px, origin[0], h[0], nx)
    j, fy = _axis(py, origin[1], h[1], ny)
    k, fz = _axis(pz, origin[2], h[2], nz)
    sy = nz * 3
    sx = ny * sy
    dx = sx if i < nx - 1 else 0
    dy = sy if j < ny - 1 else 0
    dz = 3 if k < nz - 1 else 0
    b = i * sx + j * sy + k * 3
    gx = 1.0 - fx
    gy = 1.0 - fy
    gz = 1.0 - fz
    out0 = 0.0
    out1 = 0.0
    out2 = 0.0
    for c in range(3):
        q = b + c
        v00 = field[q] * gx + field[q + dx] * fx
        v10 = field[q + dy] * gx + field[q + dx + dy] * fx
        v01 = field[q + dz] * gx + field[q + dx + dz] * fx
        v11 = field[q + dy + dz] * gx + field[q + dx + dy + dz] * fx
        val = (v00 * gy + v10 * fy) * gz + (v01 * gy + v11 * fy) * fz
        if c == 0:
            out0 = val
        elif c == 1:
            out1 = val
        else:
            out2 = val
    return out0, out1, out2, inside


@numba.njit(**JIT_PARALLEL)
def interpolate(x: np.ndarray, n: int, origin: np.ndarray, h: np.ndarray, shape: np.ndarray,
                field: np.ndarray, outside_zero: bool, u_out: np.ndarray, inside_out: np.ndarray) -> None:
    """Field at particle positions: ``u_out[a]`` (cap, 3) m/s, ``inside_out[a]`` (cap,) uint8."""
    for a in numba.prange(n):
        u0, u1, u2, ins = interp_point(x[a, 0], x[a, 1], x[a, 2], origin, h, shape, field, outside_zero)
        u_out[a, 0] = u0
        u_out[a, 1] = u1
        u_out[a, 2] = u2
        inside_out[a] = 1 if ins else 0


@numba.njit(**JIT, inline="always")
def _clear_of_rectangle(xn0, xn1, xn2, p0, p1, p2, a, b, w, wn, wu, wv, hu, hv, r, side):
    """Push the point at in-plane coordinates (a, b) of wall ``w`` (centre p) to at least ``r``
    from the wall's rectangle (its closest point: face, edge or corner); a point on the
    rectangle itself goes ``r`` along ``side * normal``. Returns the new point."""
    ac = min(max(a, -hu[w]), hu[w])
    bc = min(max(b, -hv[w]), hv[w])
    e0 = xn0 - (p0 + ac * wu[w, 0] + bc * wv[w, 0])
    e1 = xn1 - (p1 + ac * wu[w, 1] + bc * wv[w, 1])
    e2 = xn2 - (p2 + ac * wu[w, 2] + bc * wv[w, 2])
    dist = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if dist >= r:
        return xn0, xn1, xn2
    if dist < 1e-12:
        return xn0 + r * side * wn[w, 0], xn1 + r * side * wn[w, 1], xn2 + r * side * wn[w, 2]
    s = (r - dist) / dist
    return xn0 + s * e0, xn1 + s * e1, xn2 + s * e2


@numba.njit(**JIT)
def project_walls_point(ox: float, oy: float, oz: float, nx_: float, ny_: float, nz_: float, r: float,
                        wp: np.ndarray, wvel: np.ndarray, tshift: float, wn: np.ndarray, wu: np.ndarray,
                        wv: np.ndarray, hu: np.ndarray, hv: np.ndarray, one_sided: np.ndarray):
    """Move the new position ``(nx_, ny_, nz_)`` back to the allowed side of every wall.

    ``(ox, oy, oz)`` is the position before the move (decides the side of a two-sided plate and
    whether a finite one-sided wall was crossed). Wall ``w`` is at ``wp[w] + wvel[w] * tshift``.
    One-sided walls keep the sphere centre at least ``r`` on the +normal side where it lies
    over the wall's rectangle (infinite planes: everywhere) and at least ``r`` from the
    rectangle's edges and corners beside it; two-sided plates keep the centre at
    least ``r`` from the rectangle, on the side it came from. A second pass (only when the first
    moved the point) handles corners between walls. Returns the corrected position ``(x, y, z)``.
    """
    xn0 = nx_
    xn1 = ny_
    xn2 = nz_
    nw = wp.shape[0]
    for _pass in range(2):
        x_in0 = xn0
        x_in1 = xn1
        x_in2 = xn2
        for w in range(nw):
            p0 = wp[w, 0] + wvel[w, 0] * tshift
            p1 = wp[w, 1] + wvel[w, 1] * tshift
            p2 = wp[w, 2] + wvel[w, 2] * tshift
            dxn0 = xn0 - p0
            dxn1 = xn1 - p1
            dxn2 = xn2 - p2
            dn = dxn0 * wn[w, 0] + dxn1 * wn[w, 1] + dxn2 * wn[w, 2]
            if one_sided[w] and dn >= r:
                continue
            do = (ox - p0) * wn[w, 0] + (oy - p1) * wn[w, 1] + (oz - p2) * wn[w, 2]
            a = dxn0 * wu[w, 0] + dxn1 * wu[w, 1] + dxn2 * wu[w, 2]
            b = dxn0 * wv[w, 0] + dxn1 * wv[w, 1] + dxn2 * wv[w, 2]
            if one_sided[w]:
                finite = hu[w] < np.inf or hv[w] < np.inf
                if finite and do < -r:
                    continue  # was behind a finite wall already: not ours to move
                if abs(a) > hu[w] or abs(b) > hv[w]:
                    # beside the rectangle: keep clear of its edges and corners
                    xn0, xn1, xn2 = _clear_of_rectangle(xn0, xn1, xn2, p0, p1, p2, a, b, w, wn, wu, wv, hu, hv,
                                                        r, 1.0)
                    continue
                push = r - dn
                xn0 += push * wn[w, 0]
                xn1 += push * wn[w, 1]
                xn2 += push * wn[w, 2]
                continue
            # two-sided plate
            side = 1.0 if do >= 0.0 else -1.0
            if dn * side < 0.0 and abs(a) <= hu[w] and abs(b) <= hv[w]:
                # crossed the plate face: back to the side it came from
                push = side * r - dn
                xn0 += push * wn[w, 0]
                xn1 += push * wn[w, 1]
                xn2 += push * wn[w, 2]
                continue
            xn0, xn1, xn2 = _clear_of_rectangle(xn0, xn1, xn2, p0, p1, p2, a, b, w, wn, wu, wv, hu, hv, r, side)
        if xn0 == x_in0 and xn1 == x_in1 and xn2 == x_in2:
            break  # nothing moved: no second pass needed
    return xn0, xn1, xn2


@numba.njit(**JIT_PARALLEL)
def advect(x: np.ndarray, v: np.ndarray, radius: np.ndarray, mask: np.ndarray, n: int,
           origin: np.ndarray, h: np.ndarray, shape: np.ndarray, field: np.ndarray, outside_zero: bool,
           dt: float, n_sub: int, grid_velocity: np.ndarray,
           wp: np.ndarray, wn: np.ndarray, wu: np.ndarray, wv: np.ndarray, hu: np.ndarray,
           hv: np.ndarray, one_sided: np.ndarray, wvel: np.ndarray) -> None:
    """Advance the masked particles ``x`` (cap, 3) through the field for ``dt`` seconds.

    Explicit Euler in ``n_sub`` equal sub-steps, re-interpolating the (frozen) field at each
    sub-step and projecting out of the walls after each one. ``grid_velocity`` (3,) m/s moves
    the grid origin during the step (co-moving grid); ``wvel`` (W, 3) m/s moves the walls the
    same way (body plates), so the projection is against their position at each sub-step.
    ``v`` (cap, 3) receives the mean velocity over the step, m/s.
    """
    hs = dt / n_sub
    for a in numba.prange(n):
        if mask[a] == 0:
            continue
        x0 = x[a, 0]
        y0 = x[a, 1]
        z0 = x[a, 2]
        c0 = x0
        c1 = y0
        c2 = z0
        for s in range(n_sub):
            # a grid moved by g * t is the fixed grid seen from the point shifted by -g * t
            ts = hs * s
            u0, u1, u2, _ins = interp_point(c0 - grid_velocity[0] * ts, c1 - grid_velocity[1] * ts,
                                            c2 - grid_velocity[2] * ts, origin, h, shape, field,
                                            outside_zero)
            c0, c1, c2 = project_walls_point(c0, c1, c2, c0 + u0 * hs, c1 + u1 * hs, c2 + u2 * hs,
                                             radius[a], wp, wvel, hs * (s + 1), wn, wu, wv, hu, hv,
                                             one_sided)
        x[a, 0] = c0
        x[a, 1] = c1
        x[a, 2] = c2
        v[a, 0] = (c0 - x0) / dt
        v[a, 1] = (c1 - y0) / dt
        v[a, 2] = (c2 - z0) / dt


@numba.njit(**JIT_PARALLEL)
def project_walls(x: np.ndarray, x_old: np.ndarray, radius: np.ndarray, mask: np.ndarray, n: int,
                  wp: np.ndarray, wn: np.ndarray, wu: np.ndarray, wv: np.ndarray, hu: np.ndarray,
                  hv: np.ndarray, one_sided: np.ndarray) -> None:
    """Project the masked particles' ``x`` (cap, 3) out of the static walls (see
    project_walls_point); ``x_old`` (cap, 3) are the positions before the move."""
    zero = np.zeros_like(wp)
    for a in numba.prange(n):
        if mask[a] == 0:
            continue
        c0, c1, c2 = project_walls_point(x_old[a, 0], x_old[a, 1], x_old[a, 2], x[a, 0], x[a, 1], x[a, 2],
                                         radius[a], wp, zero, 0.0, wn, wu, wv, hu, hv, one_sided)
        x[a, 0] = c0
        x[a, 1] = c1
        x[a, 2] = c2


@numba.njit(**JIT_PARALLEL)
def relative_speed(v: np.ndarray, u: np.ndarray, n: int, out: np.ndarray) -> None:
    """``out[a] = |v[a] - u[a]|`` (m/s) for the live rows."""
    for a in numba.prange(n):
        d0 = v[a, 0] - u[a, 0]
        d1 = v[a, 1] - u[a, 1]
        d2 = v[a, 2] - u[a, 2]
        out[a] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


def max_speed(field: np.ndarray) -> float:
    """Largest |u| of a (..., 3) field, m/s."""
    f = field.reshape(-1, 3)
    if f.shape[0] == 0:
        return 0.0
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", f, f))))


def substeps(dt: float, umax: float, hmin: float, cfl: float) -> int:
    """Sub-step count so that ``umax * dt / n_sub <= cfl * hmin`` (at least 1)."""
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    if umax <= 0.0:
        return 1
    return max(1, int(np.ceil(umax * dt / (cfl * hmin) - 1e-12)))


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
