"""Linked-cell neighbour search with a Verlet skin, and contact-history transfer.

The pair list is a *half* list in CSR form: for row ``i``, ``nbr[start[i]:start[i+1]]`` holds the
rows ``j > i`` with ``|x_i - x_j| < r_i + r_j + skin`` at build time. Wall candidates are a CSR
per row too: ``wall_idx[wstart[i]:wstart[i+1]]`` are the walls within ``skin`` of sphere ``i``.
History arrays are (npairs, 3) / (nwall_entries, 3) m, aligned with those lists.
"""
from __future__ import annotations

import numba
import numpy as np

from granrom.core.jitflags import JIT, JIT_PARALLEL


@numba.njit(**JIT)
def cell_grid(x, n, cell):
    """Origin (3,) and dims (3,) int64 of a grid of cubes of side ``cell`` over x[:n]."""
    lo = np.empty(3)
    hi = np.empty(3)
    for d in range(3):
        lo[d] = np.inf
        hi[d] = -np.inf
    for i in range(n):
        for d in range(3):
            if x[i, d] < lo[d]:
                lo[d] = x[i, d]
            if x[i, d] > hi[d]:
                hi[d] = x[i, d]
    dims = np.empty(3, dtype=np.int64)
    for d in range(3):
        dims[d] = max(1, int((hi[d] - lo[d]) / cell) + 1)
    return lo, dims


@numba.njit(**JIT)
def bin_particles(x, n, lo, dims, cell, order):
    """Counting sort of rows into cells: (cell_of (n,), cell_start (ncell+1,), cell_rows (n,)).

    The cell index runs fastest along axis ``order[0]`` and slowest along ``order[2]``
    (``c = i[o0] + d[o0] (i[o1] + d[o1] i[o2])``); :func:`_pair_pass` takes ``dims[order]``.
    """
    nc = dims[0] * dims[1] * dims[2]
    o0, o1, o2 = order[0], order[1], order[2]
    cell_of = np.empty(n, dtype=np.int64)
    counts = np.zeros(nc + 1, dtype=np.int64)
    for i in range(n):
        i0 = min(int((x[i, o0] - lo[o0]) / cell), dims[o0] - 1)
        i1 = min(int((x[i, o1] - lo[o1]) / cell), dims[o1] - 1)
        i2 = min(int((x[i, o2] - lo[o2]) / cell), dims[o2] - 1)
        c = i0 + dims[o0] * (i1 + dims[o1] * i2)
        cell_of[i] = c
        counts[c + 1] += 1
    for c in range(nc):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    rows = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cell_of[i]
        rows[fill[c]] = i
        fill[c] += 1
    return cell_of, counts, rows


@numba.njit(inline="always", **JIT)
def neighbour_cell(cx, cy, cz, t, nx, ny, nz):
    """Flat index ``x + nx (y + ny z)`` of cell number ``t`` (0..26) of the 3 x 3 x 3 block
    around cell ``(cx, cy, cz)`` in an ``nx x ny x nz`` grid, or -1 when it lies outside.
    ``t`` runs z slowest and x fastest (``t = 9 (dz + 1) + 3 (dy + 1) + (dx + 1)``), so a loop
    over t visits the cells in the order of a z-y-x triple loop."""
    z = cz + t // 9 - 1
    y = cy + (t // 3) % 3 - 1
    x = cx + t % 3 - 1
    if z < 0 or z >= nz or y < 0 or y >= ny or x < 0 or x >= nx:
        return -1
    return x + nx * (y + ny * z)


@numba.njit(inline="always", **JIT)
def _row_partners(i, x, radius, skin, r_max, lo, cell, order, dims, cell_start, cell_rows, out, room):
    """Rows ``j > i`` closer to row i than ``r_i + r_j + skin``: the first ``room`` of them go to
    ``out[0:room]``; returns how many there are (also when more than ``room``).

    Scans, of the 3 x 3 x 3 cells around row i's own, only those that the box of half-width
    ``r_i + r_max + skin`` around it reaches (cell coordinates along ``order``, as
    :func:`bin_particles` numbers them; ``cell`` >= 2 r_max + skin), in the same z-y-x order: a
    small row near the middle of its cell scans one cell per axis instead of three, and the list
    is the one a scan of all 27 cells gives, entry for entry."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    xi0, xi1, xi2, ri = x[i, 0], x[i, 1], x[i, 2], radius[i]
    h = ri + r_max + skin
    p0 = x[i, order[0]] - lo[order[0]]
    p1 = x[i, order[1]] - lo[order[1]]
    p2 = x[i, order[2]] - lo[order[2]]
    a0 = max(int((p0 - h) / cell), 0)
    b0 = min(int((p0 + h) / cell), nx - 1)
    a1 = max(int((p1 - h) / cell), 0)
    b1 = min(int((p1 + h) / cell), ny - 1)
    a2 = max(int((p2 - h) / cell), 0)
    b2 = min(int((p2 + h) / cell), nz - 1)
    k = 0
    for c2 in range(a2, b2 + 1):
        for c1 in range(a1, b1 + 1):
            # cells a0..b0 of this line are consecutive: one run of cell_rows
            base = nx * (c1 + ny * c2)
            for q in range(cell_start[base + a0], cell_start[base + b0 + 1]):
                j = cell_rows[q]
                if j <= i:
                    continue
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                d2 = xi2 - x[j, 2]
                cut = ri + radius[j] + skin
                if d0 * d0 + d1 * d1 + d2 * d2 < cut * cut:
                    if k < room:
                        out[k] = j
                    k += 1
    return k


@numba.njit(**JIT_PARALLEL)
def _pair_pass(x, radius, n, skin, r_max, lo, cell, order, dims, cell_start, cell_rows, start, nbr, fill):
    """Count (``fill`` False: ``start[i + 1]`` = partners of row i) or write (``fill``:
    ``nbr[start[i]:start[i+1]]``) the half list; see :func:`_row_partners`."""
    for i in numba.prange(n):
        if fill:
            _row_partners(i, x, radius, skin, r_max, lo, cell, order, dims, cell_start, cell_rows,
                          nbr[start[i]:start[i + 1]], start[i + 1] - start[i])
        else:
            start[i + 1] = _row_partners(i, x, radius, skin, r_max, lo, cell, order, dims, cell_start, cell_rows,
                                         nbr, 0)


@numba.njit(**JIT_PARALLEL)
def _pair_pass_capped(x, radius, n, skin, r_max, lo, cell, order, dims, cell_start, cell_rows, tmp, count):
    """One pass of :func:`_pair_pass` that writes the partners of row i into ``tmp[i, :cap]``
    (cap = tmp.shape[1]) and their number into ``count[i + 1]`` (also when it exceeds cap)."""
    cap = tmp.shape[1]
    for i in numba.prange(n):
        count[i + 1] = _row_partners(i, x, radius, skin, r_max, lo, cell, order, dims, cell_start, cell_rows,
                                     tmp[i], cap)


@numba.njit(**JIT_PARALLEL)
def _gather_rows(tmp, start, n, nbr):
    for i in numba.prange(n):
        s = start[i]
        for k in range(start[i + 1] - s):
            nbr[s + k] = tmp[i, k]


@numba.njit(**JIT)
def _prefix(start, n):
    start[0] = 0
    for i in range(n):
        start[i + 1] += start[i]


@numba.njit(**JIT)
def pair_reach(n, x, x_build):
    """Sum of the two largest displacements of rows 0..n-1 since the build, m.

    A pair (i, j) not in the list was at least ``skin`` apart (surface to surface) at the build;
    its gap has shrunk by at most ``|d_i - d_j| <= |d_i| + |d_j|``, which is at most this sum. So
    the list holds every touching pair while it is <= skin (the usual "twice the largest
    displacement" bound is the case d_i = d_j = largest; a static wall needs |d_i| > skin, also
    covered)."""
    a1 = 0.0
    a2 = 0.0
    for i in range(n):
        a = x[i, 0] - x_build[i, 0]
        b = x[i, 1] - x_build[i, 1]
        c = x[i, 2] - x_build[i, 2]
        s = a * a + b * b + c * c
        if s > a2:
            if s > a1:
                a2 = a1
                a1 = s
            else:
                a2 = s
    return np.sqrt(a1) + np.sqrt(a2)


@numba.njit(**JIT)
def reach_excess(n, x, x_build, half_skin):
    """How far the displacements since the build exceed what per-row half skins cover, m.

    With row skins ``half_skin`` (n,) m, a pair (i, j) not in the list was at least
    ``half_skin[i] + half_skin[j]`` apart at the build (surface to surface), a wall not among
    row i's candidates at least ``2 half_skin[i]``. With ``e_i = |d_i| - half_skin[i]`` the pair
    can touch only once ``e_i + e_j >= 0``, the wall once ``|d_i| >= 2 half_skin[i]``. Returns
    ``max(e_1 + e_2, max_i |d_i| - 2 half_skin[i])`` (e_1 >= e_2 the two largest): the lists hold
    every contact while it is < 0. With every half skin = skin / 2 this is ``pair_reach - skin``.
    """
    e1 = -np.inf
    e2 = -np.inf
    w = -np.inf
    for i in range(n):
        a = x[i, 0] - x_build[i, 0]
        b = x[i, 1] - x_build[i, 1]
        c = x[i, 2] - x_build[i, 2]
        d = np.sqrt(a * a + b * b + c * c)
        e = d - half_skin[i]
        w = max(w, e - half_skin[i])
        if e > e2:
            if e > e1:
                e2 = e1
                e1 = e
            else:
                e2 = e
    if n < 2:
        return w
    return max(e1 + e2, w)


@numba.njit(**JIT)
def lists_outrun(n, x, x_build, m_build, m_over, skin, half_skin, reach, body_disp):
    """True when the displacements since the build may bring a pair or wall contact that the
    lists lack: the rebuild test of both step paths (fused and Python-driven).

    Args: rows 0..n-1 of x, x_build (cap, 3) m; m_build: the largest squared displacement since
    the build, m^2, and m_over: the largest ``|d_i|^2 - half_skin[i]^2`` (slightly
    conservative), m^2, both from the kick-drift; skin: m; half_skin: (n,) per-row half skins of
    the build, m, or (0,) for one skin; reach: with one skin, the two-largest rule
    (:func:`pair_reach`; False: twice the largest, LAMMPS's rule); body_disp: largest body
    displacement since the build, m (body walls are listed within the narrowest margin, skin).
    A largest displacement of at most skin / 2 needs no further test (every margin is >= skin);
    with per-row half skins, neither does one where no row has moved beyond its own half skin
    (``m_over <= 0``: every ``e_i <= 0`` in :func:`reach_excess`, so it is <= 0).
    """
    d_max = np.sqrt(m_build)
    if half_skin.shape[0] > 0:
        if body_disp > 0.0 and d_max + body_disp > skin:
            return True
        return m_over > 0.0 and 2.0 * d_max > skin and reach_excess(n, x, x_build, half_skin) > 0.0
    if d_max + body_disp > skin:
        return True
    return 2.0 * d_max > skin and (not reach or pair_reach(n, x, x_build) > skin)


SHORT_AXIS_FASTEST = True
"""Number cells along the shortest grid extent fastest (False: x fastest, z slowest)."""

_ROW_CAP = [32]
"""Partners per row the one-pass build makes room for (adapted to the last build)."""

_TABLE_BYTES = 1 << 28
"""Largest one-pass scratch table (int32, n x row room); above it the build counts first."""


def build_pairs(x: np.ndarray, radius: np.ndarray, n: int, skin: float, cell: float, max_cells: int):
    """Half pair list (start (n+1,), nbr (npairs,)) and the cell of each row (n,).

    ``cell`` (m) must be >= 2 r_max + skin; it is enlarged when the grid would exceed ``max_cells``.
    One pass over the cells writes up to a few dozen partners per row into a scratch table (room
    adapted to the largest row of the previous build); a row with more makes it fall back to
    counting first, then filling (same list either way).
    """
    lo, dims = cell_grid(x, n, cell)
    while int(dims[0]) * int(dims[1]) * int(dims[2]) > max_cells:
        cell *= 1.26
        lo, dims = cell_grid(x, n, cell)
    # cells numbered with the shortest extent fastest, the longest slowest: rows sorted by cell
    # then have the narrowest band of partner rows (better cache reuse, smaller chunk halos)
    order = np.argsort(dims, kind="stable") if SHORT_AXIS_FASTEST else np.arange(3)
    cell_of, cell_start, cell_rows = bin_particles(x, n, lo, dims, cell, order)
    dims = np.ascontiguousarray(dims[order])
    r_max = float(radius[:n].max()) if n else 0.0
    args = (x, radius, n, skin, r_max, lo, cell, order, dims, cell_start, cell_rows)
    start = np.zeros(n + 1, dtype=np.int64)
    cap = _ROW_CAP[0]
    if n * cap * 4 > _TABLE_BYTES:  # a huge table (many rows, or one crowded row last time): two passes
        _pair_pass(*args, start, start[:0], False)
        most = int(start.max()) if n else 0
        cap = -1
    else:
        tmp = np.empty((n, cap), dtype=np.int32)
        _pair_pass_capped(*args, tmp, start)
        most = int(start.max()) if n else 0
    _ROW_CAP[0] = max(16, most + most // 2 + 4)
    _prefix(start, n)
    nbr = np.empty(int(start[n]), dtype=np.int64)
    if most <= cap:
        _gather_rows(tmp, start, n, nbr)
    else:
        _pair_pass(*args, start, nbr, True)
    return start, nbr, cell_of


@numba.njit(inline="always", **JIT)
def wall_gap(px, py, pz, r, w, point, normal, axis_u, axis_v, half_u, half_v, one_sided, depth):
    """Gap (m) between sphere surface and wall w, the unit contact normal (toward the sphere).

    Returns (gap, n0, n1, n2, hit) with hit False when the wall cannot touch the sphere (behind a
    one-sided wall's edge region or deeper than ``depth`` behind a bounded one-sided wall).
    A one-sided wall pushes along its normal over its whole extent, even when the centre is
    behind it (gap = s - r with s the signed distance, so no tunnelling at any speed).
    """
    dx = px - point[w, 0]
    dy = py - point[w, 1]
    dz = pz - point[w, 2]
    s = dx * normal[w, 0] + dy * normal[w, 1] + dz * normal[w, 2]
    u = dx * axis_u[w, 0] + dy * axis_u[w, 1] + dz * axis_u[w, 2]
    v = dx * axis_v[w, 0] + dy * axis_v[w, 1] + dz * axis_v[w, 2]
    hu = half_u[w]
    hv = half_v[w]
    inside = (u >= -hu) and (u <= hu) and (v >= -hv) and (v <= hv)
    if one_sided[w] and inside:
        bounded = hu < np.inf or hv < np.inf
        if bounded and s < -depth:
            return np.inf, 0.0, 0.0, 0.0, False
        return s - r, normal[w, 0], normal[w, 1], normal[w, 2], True
    if one_sided[w] and s < 0.0:
        return np.inf, 0.0, 0.0, 0.0, False
    uc = min(max(u, -hu), hu)
    vc = min(max(v, -hv), hv)
    ex = dx - uc * axis_u[w, 0] - vc * axis_v[w, 0]
    ey = dy - uc * axis_u[w, 1] - vc * axis_v[w, 1]
    ez = dz - uc * axis_u[w, 2] - vc * axis_v[w, 2]
    dist = np.sqrt(ex * ex + ey * ey + ez * ez)
    if dist < 1e-12 * (r + 1.0):
        sg = 1.0 if s >= 0.0 else -1.0
        return -r, sg * normal[w, 0], sg * normal[w, 1], sg * normal[w, 2], True
    return dist - r, ex / dist, ey / dist, ez / dist, True


@numba.njit(**JIT_PARALLEL)
def _wall_pass(x, radius, n, skin, depth, point, normal, axis_u, axis_v, half_u, half_v, one_sided,
               wstart, widx, fill):
    """Count (``fill`` False) or list the walls within ``skin[i]`` (m) of each row i."""
    nw = point.shape[0]
    for i in numba.prange(n):
        k = 0
        if fill:
            k = wstart[i]
        for w in range(nw):
            g, _a, _b, _c, hit = wall_gap(x[i, 0], x[i, 1], x[i, 2], radius[i], w, point, normal, axis_u,
                                          axis_v, half_u, half_v, one_sided, depth)
            if hit and g < skin[i]:
                if fill:
                    widx[k] = w
                k += 1
        if not fill:
            wstart[i + 1] = k


@numba.njit(**JIT_PARALLEL)
def _wall_pass_once(x, radius, n, skin, depth, point, normal, axis_u, axis_v, half_u, half_v, one_sided, near,
                    wstart):
    """One pass of :func:`_wall_pass`: ``near[i, w]`` = wall w within ``skin[i]`` of row i, and the
    number of such walls into ``wstart[i + 1]``."""
    nw = point.shape[0]
    for i in numba.prange(n):
        k = 0
        for w in range(nw):
            g, _a, _b, _c, hit = wall_gap(x[i, 0], x[i, 1], x[i, 2], radius[i], w, point, normal, axis_u,
                                          axis_v, half_u, half_v, one_sided, depth)
            ok = hit and g < skin[i]
            near[i, w] = ok
            if ok:
                k += 1
        wstart[i + 1] = k


@numba.njit(**JIT_PARALLEL)
def _gather_walls(near, wstart, n, widx):
    nw = near.shape[1]
    for i in numba.prange(n):
        k = wstart[i]
        for w in range(nw):
            if near[i, w]:
                widx[k] = w
                k += 1


def build_wall_candidates(x, radius, n, skin, depth, point, normal, axis_u, axis_v, half_u, half_v, one_sided):
    """Per-row CSR (wstart (n+1,), widx (K,)) of walls within ``skin`` (m: one for all rows, or
    (n,) per row) of each sphere (one pass over the wall gaps into an n x walls table, then a
    gather; above ``_TABLE_BYTES`` counting then filling, the same list)."""
    skin = np.ascontiguousarray(np.broadcast_to(np.asarray(skin, dtype=np.float64), (n,)))
    wstart = np.zeros(n + 1, dtype=np.int64)
    nw = point.shape[0]
    if nw == 0:
        return wstart, np.empty(0, dtype=np.int64)
    if n * nw <= _TABLE_BYTES:
        near = np.empty((n, nw), dtype=np.bool_)
        _wall_pass_once(x, radius, n, skin, depth, point, normal, axis_u, axis_v, half_u, half_v, one_sided, near,
                        wstart)
        _prefix(wstart, n)
        widx = np.empty(int(wstart[n]), dtype=np.int64)
        _gather_walls(near, wstart, n, widx)
        return wstart, widx
    _wall_pass(x, radius, n, skin, depth, point, normal, axis_u, axis_v, half_u, half_v, one_sided,
               wstart, wstart[:0], False)
    _prefix(wstart, n)
    widx = np.empty(int(wstart[n]), dtype=np.int64)
    _wall_pass(x, radius, n, skin, depth, point, normal, axis_u, axis_v, half_u, half_v, one_sided,
               wstart, widx, True)
    return wstart, widx


@numba.njit(**JIT)
def transfer_pair_history(old_start, old_nbr, old_ids, old_ht, old_hr, row_of_id, start, nbr, ht, hr):
    """Copy non-zero contact history from the old list to the new one, matched by particle id.

    ``row_of_id[id]`` is the new row of a particle (-1 if gone). Pairs whose order flips get
    the negated tangential history (the displacement of the lower row relative to the other) and
    the same rolling history (``r_eff n x (w_i - w_j) dt`` accumulated: ``n`` and ``w_i - w_j``
    both flip with the order).
    """
    n_old = old_start.shape[0] - 1
    for i in range(n_old):
        for k in range(old_start[i], old_start[i + 1]):
            if (old_ht[k, 0] == 0.0 and old_ht[k, 1] == 0.0 and old_ht[k, 2] == 0.0
                    and old_hr[k, 0] == 0.0 and old_hr[k, 1] == 0.0 and old_hr[k, 2] == 0.0):
                continue
            a = row_of_id[old_ids[i]]
            b = row_of_id[old_ids[old_nbr[k]]]
            if a < 0 or b < 0:
                continue
            sg = 1.0
            if a > b:
                a, b = b, a
                sg = -1.0
            for q in range(start[a], start[a + 1]):
                if nbr[q] == b:
                    for d in range(3):
                        ht[q, d] = sg * old_ht[k, d]
                        hr[q, d] = old_hr[k, d]
                    break


@numba.njit(**JIT)
def transfer_wall_history(old_wstart, old_widx, old_ids, old_ht, old_hr, row_of_id, wstart, widx, ht, hr):
    """Copy non-zero wall-contact history to the new candidate list, matched by (id, wall)."""
    n_old = old_wstart.shape[0] - 1
    for i in range(n_old):
        for k in range(old_wstart[i], old_wstart[i + 1]):
            if (old_ht[k, 0] == 0.0 and old_ht[k, 1] == 0.0 and old_ht[k, 2] == 0.0
                    and old_hr[k, 0] == 0.0 and old_hr[k, 1] == 0.0 and old_hr[k, 2] == 0.0):
                continue
            a = row_of_id[old_ids[i]]
            if a < 0:
                continue
            for q in range(wstart[a], wstart[a + 1]):
                if widx[q] == old_widx[k]:
                    for d in range(3):
                        ht[q, d] = old_ht[k, d]
                        hr[q, d] = old_hr[k, d]
                    break


@numba.njit(**JIT)
def compact_csr(start, idx, hist_a, hist_b, keep, n, rows):
    """A CSR list over rows 0..n-1 with two (entries, 3) history arrays, after the rows where
    ``keep`` (n,) is False were removed and the rest renumbered in order.

    ``rows``: the entries are rows too (a pair list): entries naming a removed row are dropped and
    the rest renumbered; else (a wall list) every entry of a kept row stays as it is.
    Returns (start (m+1,), idx, hist_a, hist_b) for the m kept rows, in the old entry order.
    """
    newrow = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if keep[i]:
            newrow[i] = m
            m += 1
        else:
            newrow[i] = -1
    cnt = 0
    for i in range(n):
        if keep[i]:
            for k in range(start[i], start[i + 1]):
                if not rows or keep[idx[k]]:
                    cnt += 1
    s2 = np.zeros(m + 1, dtype=np.int64)
    idx2 = np.empty(cnt, dtype=idx.dtype)
    a2 = np.empty((cnt, 3))
    b2 = np.empty((cnt, 3))
    q = 0
    for i in range(n):
        if keep[i]:
            for k in range(start[i], start[i + 1]):
                e = idx[k]
                if rows:
                    if not keep[e]:
                        continue
                    e = newrow[e]
                idx2[q] = e
                for d in range(3):
                    a2[q, d] = hist_a[k, d]
                    b2[q, d] = hist_b[k, d]
                q += 1
            s2[newrow[i] + 1] = q
    return s2, idx2, a2, b2


@numba.njit(**JIT)
def csr_rows(start, n):
    """Row of every entry of a CSR list (start (n+1,)): (start[n],) int64."""
    rows = np.empty(start[n], dtype=np.int64)
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            rows[k] = i
    return rows


@numba.njit(**JIT)
def row_of_id_map(ids, n, size):
    """Array (size,) mapping particle id -> row (-1 where absent)."""
    m = np.full(size, -1, dtype=np.int64)
    for i in range(n):
        m[ids[i]] = i
    return m


@numba.njit(**JIT)
def balance_chunks(start, n, nchunks):
    """Row boundaries (nchunks+1,) splitting the pair list into chunks of ~equal pair+row count."""
    b = np.zeros(nchunks + 1, dtype=np.int64)
    total = start[n] + n
    c = 1
    for i in range(n):
        while c < nchunks and start[i] + i >= c * total / nchunks:
            b[c] = i
            c += 1
    while c <= nchunks:
        b[c] = n
        c += 1
    b[nchunks] = n
    return b


@numba.njit(**JIT)
def chunk_halos(start, nbr, bounds):
    """End (exclusive) of the rows each chunk's half-list partners reach, (nchunks,) int64.

    Chunk c owns rows ``bounds[c]:bounds[c+1]``; its partners j > i may lie beyond them, up to
    ``halo_hi[c] - 1`` (>= ``bounds[c+1]``): those rows are its halo.
    """
    nchunks = bounds.shape[0] - 1
    hh = np.empty(nchunks, dtype=np.int64)
    for c in range(nchunks):
        m = bounds[c + 1]
        for i in range(bounds[c], bounds[c + 1]):
            for k in range(start[i], start[i + 1]):
                if nbr[k] + 1 > m:
                    m = nbr[k] + 1
        hh[c] = m
    return hh
