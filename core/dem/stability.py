"""The stability limit of the explicit step measured on a configuration (its contact spectrum).

:func:`granrom.core.dem.timestep.stable_dt` is an a-priori bound from the material and the
smallest radius. This module measures what that bound estimates, on the contacts of an actual
state: the linearised contact stiffness K and damping C of every touching pair and wall contact
(all contacts sticking, i.e. the Coulomb and rolling sliders not active: the stiffest case), as
sparse (6N, 6N) matrices over the translational and rotational velocities of the dynamic rows,
and the largest eigenvalues of ``M^-1/2 K M^-1/2`` (omega^2, 1/s^2) and ``M^-1/2 C M^-1/2`` (a
damping rate, 1/s). The explicit step (velocity Verlet with the dashpots evaluated at the
half-step velocity, as in the engine and in LAMMPS) is stable for a mode of frequency omega and
damping rate c when ``omega^2 h^2 + 2 c h <= 4``; with the two largest eigenvalues (an upper
bound of any mode's combination) that gives :func:`measured_stable_dt`.

Per contact (normal n from j to i, overlap delta, ``a = sqrt(R* delta)``):
normal ``k_n = 2 E* a`` (the tangent stiffness of Hertz), ``gamma_n = D sqrt(m* a)``;
tangential ``k_t = 8 G* a``, ``gamma_t`` (as the kernels); rolling ``k_r``, ``gamma_r``.
Jacobians (rows: the contact's velocity, columns: ``(v_i, w_i, v_j, w_j)``):
``J_n = [n^T, 0, -n^T, 0]``, ``J_t = [P, r_i [n]x, -P, r_j [n]x]`` with ``P = 1 - n n^T``,
``J_r = [0, R* [n]x, 0, -R* [n]x]``; ``K = sum k J^T J``, ``C = sum gamma J^T J``.
Walls: the same with the j columns dropped, ``R* = r``, ``m* = m``.

Diagnostics only (scipy, not on the hot path).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

from granrom.core.dem.kernels.contacts import NONDYN
from granrom.core.dem.kernels.neighbours import wall_gap


@dataclass(frozen=True)
class Spectrum:
    """Largest eigenvalues of the linearised contact system of one configuration.

    Attributes:
        omega2: largest ``omega^2`` of ``M^-1/2 K M^-1/2``, 1/s^2.
        damping_rate: largest eigenvalue of ``M^-1/2 C M^-1/2``, 1/s.
        stable_dt: ``4 / (c + sqrt(c^2 + 4 omega^2))``, s (stable for every mode).
        pairs, walls: touching pairs and wall contacts counted.
    """

    omega2: float
    damping_rate: float
    stable_dt: float
    pairs: int
    walls: int


def _skew(n: np.ndarray) -> np.ndarray:
    """[n]x for each row of n (k, 3) -> (k, 3, 3)."""
    z = np.zeros(len(n))
    return np.stack([np.stack([z, -n[:, 2], n[:, 1]], -1), np.stack([n[:, 2], z, -n[:, 0]], -1),
                     np.stack([-n[:, 1], n[:, 0], z], -1)], 1)


def _touching(sim):
    """(i, j, n (k,3), delta (k,), r_eff, m_eff) of the touching pairs with a dynamic row."""
    p, nl = sim.particles, sim.nlist
    n = p.n
    counts = np.diff(nl.start[: n + 1])
    ii = np.repeat(np.arange(n), counts)
    jj = nl.nbr[: nl.start[n]]
    d = p.x[ii] - p.x[jj]
    dist = np.sqrt((d * d).sum(1))
    rs = p.radius[ii] + p.radius[jj]
    dyn = (p.flags[:n] & NONDYN) == 0
    keep = (dist < rs) & (dyn[ii] | dyn[jj])
    ii, jj, d, dist, rs = ii[keep], jj[keep], d[keep], dist[keep], rs[keep]
    nrm = d / dist[:, None]
    ri, rj = p.radius[ii], p.radius[jj]
    mi = np.where(dyn[ii], p.mass[ii], np.inf)
    mj = np.where(dyn[jj], p.mass[jj], np.inf)
    return ii, jj, nrm, rs - dist, ri * rj / rs, 1.0 / (1.0 / mi + 1.0 / mj)


def wall_contacts(sim):
    """(i, n (k,3), delta (k,), mu_r (k,)) of the touching wall contacts of dynamic rows: row,
    unit normal, overlap (m), rolling friction (the neighbour list must be fresh: after a step)."""
    p, nl, w = sim.particles, sim.nlist, sim.walls
    rows, nrms, deltas, mur = [], [], [], []
    dyn = (p.flags[: p.n] & NONDYN) == 0
    for i in range(p.n):
        if not dyn[i]:
            continue
        for k in range(nl.wstart[i], nl.wstart[i + 1]):
            wl = nl.widx[k]
            gap, n0, n1, n2, hit = wall_gap(p.x[i, 0], p.x[i, 1], p.x[i, 2], p.radius[i], wl, w.point, w.normal,
                                            w.axis_u, w.axis_v, w.half_u, w.half_v, w.one_sided, sim._depth_now)
            if hit and gap < 0.0:
                rows.append(i)
                nrms.append((n0, n1, n2))
                deltas.append(-gap)
                mur.append(w.rolling_friction[wl])
    return (np.array(rows, dtype=np.int64), np.array(nrms, dtype=np.float64).reshape(-1, 3),
            np.array(deltas, dtype=np.float64), np.array(mur, dtype=np.float64))


def contact_matrices(sim) -> tuple[sp.csr_matrix, sp.csr_matrix, np.ndarray]:
    """Linearised contact stiffness K (N/m, N m/rad), damping C (N s/m, ...) as sparse (6n, 6n)
    matrices over ``(v_0, w_0, v_1, w_1, ...)`` and the diagonal mass vector (6n,) (kg, kg m^2;
    ``inf`` for rows that are not dynamic), at the current state of ``sim`` (its neighbour list
    must be fresh: call after a step)."""
    if not sim._forces_ok:
        sim._prepare()
    p, prm = sim.particles, sim.params
    n = p.n
    rows, cols, kv, cv = [], [], [], []

    def add(blocks_idx, J, k, g):
        # J: (m, 3, 3 * nb) per contact; blocks_idx: (m, nb) particle rows of the 3-column blocks
        JtJ = np.einsum("mai,maj->mij", J, J)
        nb = blocks_idx.shape[1]
        dof = (6 * blocks_idx[:, :, None] + np.arange(6)[None, None, :]).reshape(len(J), 6 * nb)
        rows.append(np.repeat(dof, 6 * nb, axis=1).ravel())
        cols.append(np.tile(dof, (1, 6 * nb)).ravel())
        kv.append((k[:, None, None] * JtJ).ravel())
        cv.append((g[:, None, None] * JtJ).ravel())

    ii, jj, nrm, delta, r_eff, m_eff = _touching(sim)
    npair = len(ii)
    if npair:
        a = np.sqrt(r_eff * delta)
        gam = prm.damp * np.sqrt(m_eff * a)
        kn, kt = 2.0 * prm.e_star * a, 8.0 * prm.g_star * a
        kr, gr = prm.rolling_k(kt), prm.rolling_gamma(gam)
        gt = prm.tangential_damping * gam
        S = _skew(nrm)
        P = np.eye(3)[None] - nrm[:, :, None] * nrm[:, None, :]
        Z = np.zeros_like(S)
        ri, rj = p.radius[ii][:, None, None], p.radius[jj][:, None, None]
        idx = np.stack([ii, jj], 1)
        Jn = np.concatenate([nrm[:, None, :], np.zeros((npair, 1, 3)), -nrm[:, None, :], np.zeros((npair, 1, 3))], 2)
        Jn = np.concatenate([Jn, np.zeros((npair, 2, 12))], 1)
        add(idx, Jn, kn, gam)
        add(idx, np.concatenate([P, ri * S, -P, rj * S], 2), kt, gt)
        if prm.rolling_friction > 0:
            re = r_eff[:, None, None]
            add(idx, np.concatenate([Z, re * S, Z, -re * S], 2), kr, gr)
    wi, wn, wd, wmur = wall_contacts(sim)
    nwall = len(wi)
    if nwall:
        r = p.radius[wi]
        m = p.mass[wi]
        a = np.sqrt(r * wd)
        gam = prm.damp * np.sqrt(m * a)
        kn, kt = 2.0 * prm.e_star * a, 8.0 * prm.g_star * a
        kr, gr = prm.rolling_k(kt), prm.rolling_gamma(gam)
        gt = prm.tangential_damping * gam
        S = _skew(wn)
        P = np.eye(3)[None] - wn[:, :, None] * wn[:, None, :]
        idx = wi[:, None]
        Jn = np.concatenate([np.concatenate([wn[:, None, :], np.zeros((nwall, 1, 3))], 2), np.zeros((nwall, 2, 6))], 1)
        add(idx, Jn, kn, gam)
        add(idx, np.concatenate([P, r[:, None, None] * S], 2), kt, gt)
        roll = wmur > 0
        if roll.any():
            rr = r[roll][:, None, None]
            Z = np.zeros((int(roll.sum()), 3, 3))
            add(idx[roll], np.concatenate([Z, rr * S[roll]], 2), kr[roll], gr[roll])
    mdiag = np.empty(6 * n)
    dyn = (p.flags[:n] & NONDYN) == 0
    mdiag[0::6] = mdiag[1::6] = mdiag[2::6] = np.where(dyn, p.mass[:n], np.inf)
    mdiag[3::6] = mdiag[4::6] = mdiag[5::6] = np.where(dyn, p.inertia[:n], np.inf)
    if rows:
        R, Cc = np.concatenate(rows), np.concatenate(cols)
        K = sp.csr_matrix((np.concatenate(kv), (R, Cc)), shape=(6 * n, 6 * n))
        C = sp.csr_matrix((np.concatenate(cv), (R, Cc)), shape=(6 * n, 6 * n))
    else:
        K = C = sp.csr_matrix((6 * n, 6 * n))
    sim._spectrum_counts = (npair, nwall)
    return K, C, mdiag


def _lambda_max(A: sp.csr_matrix) -> float:
    if A.nnz == 0:
        return 0.0
    if A.shape[0] < 200:
        return float(np.linalg.eigvalsh(A.toarray()).max())
    return float(eigsh(A, k=1, which="LA", return_eigenvectors=False, tol=1e-6, maxiter=20000)[0])


def contact_spectrum(sim) -> Spectrum:
    """The largest ``omega^2`` and damping rate of the current contacts, and the step they allow."""
    K, C, mdiag = contact_matrices(sim)
    s = 1.0 / np.sqrt(mdiag)  # 0 for rows that are not dynamic
    D = sp.diags(s)
    w2 = _lambda_max((D @ K @ D).tocsr())
    c = _lambda_max((D @ C @ D).tocsr())
    dt = 4.0 / (c + np.sqrt(c * c + 4.0 * w2)) if (c > 0 or w2 > 0) else np.inf
    npair, nwall = sim._spectrum_counts
    return Spectrum(omega2=w2, damping_rate=c, stable_dt=float(dt), pairs=npair, walls=nwall)


def measured_stable_dt(sim) -> float:
    """The explicit step's limit, s, for the contacts of the current state (sliders inactive)."""
    return contact_spectrum(sim).stable_dt
