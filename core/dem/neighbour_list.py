"""Verlet neighbour list with contact history: build, rebuild criterion, history transfer.

Holds the half pair list and the wall-candidate list of :mod:`granrom.core.dem.kernels.neighbours`
together with the contact history (m) aligned with them. Rebuilding keeps the history of every
touching pair/wall contact, matched by particle id, so it survives reordering and removal.
"""
from __future__ import annotations

import numpy as np

from granrom.core.dem.kernels import neighbours as K
from granrom.core.dem.state import Particles, Walls


class NeighbourList:
    """Pairs within ``r_i + r_j + skin`` and walls within ``skin`` of each sphere, at build time.

    Attributes:
        skin: Verlet skin, m.
        start, nbr: half pair list (CSR over rows). hist_t, hist_r: (npairs, 3) history, m.
        wstart, widx: wall candidates (CSR over rows). whist_t, whist_r: (K, 3) history, m.
        x_build: (cap, 3) positions at the last build, m. body_build: (B, 3) body positions then.
        cell_of: (n,) cell index of each row at the last build (for spatial sorting).
        half_skin: (n,) per-row half skins of the last build, m, or (0,) when every row had
            ``skin / 2`` (see :meth:`build`).
        builds: number of builds so far.
    """

    def __init__(self, skin: float) -> None:
        if not skin > 0:
            raise ValueError(f"skin must be > 0, got {skin}")
        self.skin = float(skin)
        z = np.zeros(1, dtype=np.int64)
        self.start, self.nbr = z.copy(), np.zeros(0, dtype=np.int64)
        self.wstart, self.widx = z.copy(), np.zeros(0, dtype=np.int64)
        self.hist_t = self.hist_r = np.zeros((0, 3))
        self.whist_t = self.whist_r = np.zeros((0, 3))
        self.ids = np.zeros(0, dtype=np.int64)
        self.x_build = np.zeros((0, 3))
        self.body_build = np.zeros((0, 3))
        self.cell_of = np.zeros(0, dtype=np.int64)
        self.half_skin = np.zeros(0)
        self.builds = 0
        self.version = -1
        self.n = 0

    @property
    def npairs(self) -> int:
        return int(self.nbr.shape[0])

    def build(self, p: Particles, walls: Walls, body_position: np.ndarray, depth: float,
              half_skin: np.ndarray | None = None) -> None:
        """(Re)build both lists for the live rows of ``p`` and carry the history over by id.

        ``half_skin``: optional (n,) per-row half skins h_i >= skin / 2, m: pairs within
        ``r_i + r_j + h_i + h_j`` and walls within ``2 h_i`` are listed (a fast row gets a wider
        margin, so it does not force the next build as soon; the rebuild test is then
        :func:`~granrom.core.dem.kernels.neighbours.reach_excess`). None: ``skin`` for every row.
        """
        n = p.n
        x, r = p.x, p.radius
        if half_skin is None:
            r_max = float(r[:n].max()) if n else 1.0
            cell = 2.0 * r_max + self.skin
            start, nbr, cell_of = K.build_pairs(x, r, n, self.skin, cell, max(64 * n, 4096))
            wskin = self.skin
            self.half_skin = np.zeros(0)
        else:
            hs = np.ascontiguousarray(half_skin[:n], dtype=np.float64)
            if hs.shape[0] != n or (n and not float(hs.min()) >= 0.5 * self.skin * (1 - 1e-12)):
                raise ValueError(f"half_skin must be (n,) with every entry >= skin / 2 = {0.5 * self.skin:g} m")
            reach = r[:n] + hs  # pairs within reach_i + reach_j
            cell = 2.0 * float(reach.max()) if n else 1.0
            start, nbr, cell_of = K.build_pairs(x, reach, n, 0.0, cell, max(64 * n, 4096))
            wskin = 2.0 * hs
            self.half_skin = hs.copy()
        ht = np.zeros((nbr.shape[0], 3))
        hr = np.zeros((nbr.shape[0], 3))
        wstart, widx = K.build_wall_candidates(x, r, n, wskin, depth, walls.point, walls.normal,
                                               walls.axis_u, walls.axis_v, walls.half_u, walls.half_v,
                                               walls.one_sided)
        wht = np.zeros((widx.shape[0], 3))
        whr = np.zeros((widx.shape[0], 3))
        ids = p.ids[:n].copy()
        if self.builds and (self.npairs or self.widx.shape[0]):
            size = int(max(p.next_id, self.ids.max(initial=0) + 1))
            row_of = K.row_of_id_map(ids, n, size)
            if self.npairs:
                K.transfer_pair_history(self.start, self.nbr, self.ids, self.hist_t, self.hist_r, row_of,
                                        start, nbr, ht, hr)
            if self.widx.shape[0]:
                K.transfer_wall_history(self.wstart, self.widx, self.ids, self.whist_t, self.whist_r, row_of,
                                        wstart, widx, wht, whr)
        self.start, self.nbr, self.hist_t, self.hist_r = start, nbr, ht, hr
        self.wstart, self.widx, self.whist_t, self.whist_r = wstart, widx, wht, whr
        self.ids = ids
        self.cell_of = cell_of
        self.x_build = p.x.copy()
        self.body_build = np.array(body_position, dtype=np.float64, copy=True)
        self.builds += 1
        self.version = p.version
        self.n = n

    def drop_rows(self, keep: np.ndarray, version: int) -> None:
        """Follow a removal of rows that kept the order of the others (``keep`` (n,) bool: the
        rows that stayed; ``version``: the particle set's version after it) without a search.

        The pairs and wall candidates of the removed rows are dropped, the rest renumbered with
        their history; build positions, ids, cells and half skins follow. The kept rows have not
        moved, so every pair that can touch before the next build is still listed."""
        n = self.n
        keep = np.ascontiguousarray(keep, dtype=np.bool_)
        if keep.shape != (n,):
            raise ValueError(f"keep must have shape ({n},), got {keep.shape}")
        m = int(keep.sum())
        self.start, self.nbr, self.hist_t, self.hist_r = K.compact_csr(self.start, self.nbr, self.hist_t, self.hist_r,
                                                                       keep, n, True)
        self.wstart, self.widx, self.whist_t, self.whist_r = K.compact_csr(self.wstart, self.widx, self.whist_t,
                                                                           self.whist_r, keep, n, False)
        self.x_build[:m] = self.x_build[:n][keep]
        self.ids = self.ids[:n][keep]
        self.cell_of = self.cell_of[:n][keep]
        if self.half_skin.shape[0] == n:
            self.half_skin = self.half_skin[keep]
        self.n = m
        self.version = int(version)

    def body_displacement(self, body_position: np.ndarray) -> float:
        """Largest body displacement since the last build, m."""
        if body_position.shape[0] == 0 or self.body_build.shape != body_position.shape:
            return 0.0
        return float(np.sqrt(((body_position - self.body_build) ** 2).sum(axis=1).max()))
