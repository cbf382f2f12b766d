"""Numba kernels of the reduced DEM: field interpolation, advection and wall projection.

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


@numba.njit(**JIT, inline="always")
def _axis(xc: float, o: float, hh: float, m: int):
    """Lower centre index along one axis and the weight of the next centre.

    The coordinate in centre units is clamped to ``[0, m - 1]`` (constant value beyond the
    outermost centres) and the index to ``[0, max(m - 2, 0)]``, so ``(i, f)`` with
    ``0 <= f <= 1`` always names two valid centres ``i`` and ``i + 1`` (for ``m == 1`` the
    weight is 0 and the caller's stride to the next centre must be 0)."""
    s = min(max((xc - o) / hh - 0.5, 0.0), m - 1.0)
    i0 = min(int(s), max(m - 2, 0))
    return i0, s - i0


@numba.njit(**JIT, inline="always")
def inside_box(px: float, py: float, pz: float, origin: np.ndarray, h: np.ndarray,
               shape: np.ndarray) -> bool:
    """True if the point lies in the closed grid box."""
    return (origin[0] <= px <= origin[0] + h[0] * shape[0]
            and origin[1] <= py <= origin[1] + h[1] * shape[1]
            and origin[2] <= pz <= origin[2] + h[2] * shape[2])


@numba.njit(**JIT, inline="always")
def _corners(field, q, dx, dy, dz, w000, w100, w010, w110, w001, w101, w011, w111):
    """Weighted sum of one component over the eight voxel centres around flat index ``q``."""
    return (w000 * field[q] + w100 * field[q + dx] + w010 * field[q + dy] + w110 * field[q + dx + dy]
            + w001 * field[q + dz] + w101 * field[q + dx + dz] + w011 * field[q + dy + dz]
            + w111 * field[q + dx + dy + dz])


@numba.njit(**JIT, inline="always")
def interp_point(px: float, py: float, pz: float, origin: np.ndarray, h: np.ndarray, shape: np.ndarray,
                 field: np.ndarray, outside_zero: bool, bottom: np.ndarray):
    """Trilinear field value at one point: returns ``(ux, uy, uz, inside)`` (m/s, bool).

    ``field`` is the flat (nv * 3,) C-order field (``(nx, ny, nz, 3)`` raveled). Branch-free
    in the interior (the eight corner weights are formed once and used for the three
    components); about 20 ns a point on one core.

    ``bottom``: the field's value on the grid's bottom face, flat (nx * ny * 3,) C-order
    (``(nx, ny, 3)`` raveled; one value per face, at the face centre), or empty. When given, a
    point in the half voxel between the bottom face and the bottom layer's centres (and below
    the face) is interpolated linearly in z between the face (bilinear in x, y) and the
    centres, instead of taking the centres' value (the pile's outlet: :func:`bottom_face_values`).
    """
    inside = inside_box(px, py, pz, origin, h, shape)
    if outside_zero and not inside:
        return 0.0, 0.0, 0.0, inside
    nx, ny, nz = shape[0], shape[1], shape[2]
    i, fx = _axis(px, origin[0], h[0], nx)
    j, fy = _axis(py, origin[1], h[1], ny)
    k, fz = _axis(pz, origin[2], h[2], nz)
    sy = nz * 3
    sx = ny * sy
    dx = sx if nx > 1 else 0
    dy = sy if ny > 1 else 0
    dz = 3 if nz > 1 else 0
    b = i * sx + j * sy + k * 3
    gx = 1.0 - fx
    gy = 1.0 - fy
    gz = 1.0 - fz
    w000 = gx * gy * gz
    w100 = fx * gy * gz
    w010 = gx * fy * gz
    w110 = fx * fy * gz
    w001 = gx * gy * fz
    w101 = fx * gy * fz
    w011 = gx * fy * fz
    w111 = fx * fy * fz
    out0 = _corners(field, b, dx, dy, dz, w000, w100, w010, w110, w001, w101, w011, w111)
    out1 = _corners(field, b + 1, dx, dy, dz, w000, w100, w010, w110, w001, w101, w011, w111)
    out2 = _corners(field, b + 2, dx, dy, dz, w000, w100, w010, w110, w001, w101, w011, w111)
    if bottom.shape[0] > 0:
        sz = (pz - origin[2]) / h[2]
        if sz < 0.5:
            # the bottom half voxel (k = 0, fz = 0 above): face value at sz = 0, centres at 0.5
            t = max(2.0 * sz, 0.0)
            fsx = ny * 3 if nx > 1 else 0
            fsy = 3 if ny > 1 else 0
            qb = i * ny * 3 + j * 3
            a00 = gx * gy
            a10 = fx * gy
            a01 = gx * fy
            a11 = fx * fy
            s = 1.0 - t
            out0 = t * out0 + s * (a00 * bottom[qb] + a10 * bottom[qb + fsx] + a01 * bottom[qb + fsy]
                                   + a11 * bottom[qb + fsx + fsy])
            out1 = t * out1 + s * (a00 * bottom[qb + 1] + a10 * bottom[qb + fsx + 1] + a01 * bottom[qb + fsy + 1]
                                   + a11 * bottom[qb + fsx + fsy + 1])
            out2 = t * out2 + s * (a00 * bottom[qb + 2] + a10 * bottom[qb + fsx + 2] + a01 * bottom[qb + fsy + 2]
                                   + a11 * bottom[qb + fsx + fsy + 2])
    return out0, out1, out2, inside


def bottom_face_values(field: np.ndarray, open_fraction: np.ndarray, velocity: np.ndarray,
                       out: np.ndarray | None = None) -> np.ndarray:
    """The field's values on the grid's bottom faces with an opening there (the pile's outlet).

    ``field`` (nx, ny, nz, 3) m/s; ``open_fraction`` (nx, ny): the part of each bottom face
    that lies in the opening (0..1); ``velocity`` (3,) m/s: the material's velocity in the
    opening (the outlet's piston, (0, 0, -j)). A face's value is ``(1 - f) * centre + f *
    velocity`` (``centre``: the bottom layer's value above it, so a closed face keeps the
    clamped value of the interpolation). Returns the flat (nx * ny * 3,) array that
    :func:`interp_point` takes as ``bottom`` (written into ``out`` when given: a reused buffer
    for a prediction at every control change)."""
    f = np.clip(np.asarray(open_fraction, dtype=np.float64), 0.0, 1.0)[..., None]
    nx, ny = f.shape[:2]
    if out is None:
        out = np.empty(nx * ny * 3)
    face = out.reshape(nx, ny, 3)
    np.multiply(1.0 - f, field[:, :, 0, :], out=face)
    face += f * np.asarray(velocity, dtype=np.float64).reshape(1, 1, 3)
    return out


@numba.njit(**JIT_PARALLEL)
def interpolate(x: np.ndarray, n: int, origin: np.ndarray, h: np.ndarray, shape: np.ndarray,
                field: np.ndarray, outside_zero: bool, u_out: np.ndarray, inside_out: np.ndarray,
                bottom: np.ndarray) -> None:
    """Field at particle positions: ``u_out[a]`` (cap, 3) m/s, ``inside_out[a]`` (cap,) uint8;
    ``bottom``: the bottom faces' values or empty (:func:`interp_point`)."""
    for a in numba.prange(n):
        u0, u1, u2, ins = interp_point(x[a, 0], x[a, 1], x[a, 2], origin, h, shape, field, outside_zero, bottom)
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


@numba.njit(**JIT, inline="always")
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
           hv: np.ndarray, one_sided: np.ndarray, wvel: np.ndarray, bottom: np.ndarray) -> None:
    """Advance the masked particles ``x`` (cap, 3) through the field for ``dt`` seconds.

    Explicit Euler in ``n_sub`` equal sub-steps, re-interpolating the (frozen) field at each
    sub-step and projecting out of the walls after each one. ``grid_velocity`` (3,) m/s moves
    the grid origin during the step (co-moving grid); ``wvel`` (W, 3) m/s moves the walls the
    same way (body plates), so the projection is against their position at each sub-step.
    ``v`` (cap, 3) receives the mean velocity over the step, m/s. ``bottom``: the bottom faces'
    values or empty (:func:`interp_point`).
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
                                            outside_zero, bottom)
            c0, c1, c2 = project_walls_point(c0, c1, c2, c0 + u0 * hs, c1 + u1 * hs, c2 + u2 * hs,
                                             radius[a], wp, wvel, hs * (s + 1), wn, wu, wv, hu, hv,
                                             one_sided)
        x[a, 0] = c0
        x[a, 1] = c1
        x[a, 2] = c2
        v[a, 0] = (c0 - x0) / dt
        v[a, 1] = (c1 - y0) / dt
        v[a, 2] = (c2 - z0) / dt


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
