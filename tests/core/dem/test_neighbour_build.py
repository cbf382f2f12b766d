"""The one-pass pair-list build gives the list of the count-then-fill build, also when a row has
more partners than the room the one-pass table makes (fallback)."""
import numpy as np

from granrom.core.dem.kernels import neighbours as K


def _two_pass(x, r, n, skin, cell):
    lo, dims = K.cell_grid(x, n, cell)
    order = np.argsort(dims, kind="stable")
    cell_of, cs, cr = K.bin_particles(x, n, lo, dims, cell, order)
    dims = np.ascontiguousarray(dims[order])
    start = np.zeros(n + 1, dtype=np.int64)
    args = (x, r, n, skin, float(r.max()), lo, cell, order, dims, cs, cr)
    K._pair_pass(*args, start, start[:0], False)
    K._prefix(start, n)
    nbr = np.empty(int(start[n]), dtype=np.int64)
    K._pair_pass(*args, start, nbr, True)
    return start, nbr


def test_one_pass_build_matches_two_pass_build():
    rng = np.random.default_rng(2)
    n = 600
    x = rng.uniform(0.0, 0.8, (n, 3))
    r = rng.uniform(0.03, 0.09, n)
    skin = 0.02
    cell = 2 * r.max() + skin
    ref_start, ref_nbr = _two_pass(x, r, n, skin, cell)
    assert ref_nbr.size > 2 * n and np.diff(ref_start).max() > 4
    saved = K._ROW_CAP[0], K._TABLE_BYTES
    try:
        # 2: rows overflow -> fill pass; 64: one pass; table limit below the table: count first
        for cap, limit in ((2, 1 << 28), (64, 1 << 28), (64, 1000)):
            K._ROW_CAP[0] = cap
            K._TABLE_BYTES = limit
            start, nbr, cell_of = K.build_pairs(x, r, n, skin, cell, 64 * n)
            assert np.array_equal(start, ref_start) and np.array_equal(nbr, ref_nbr)
            assert K._ROW_CAP[0] >= np.diff(ref_start).max()  # room adapted to the largest row
    finally:
        K._ROW_CAP[0], K._TABLE_BYTES = saved


def test_pair_list_is_every_pair_within_the_cutoff():
    """Brute force: the half list holds exactly the pairs i < j closer than r_i + r_j + skin, for
    a flat cloud (cells numbered along its short axis first) and either numbering."""
    rng = np.random.default_rng(4)
    n = 400
    x = rng.uniform(0.0, 1.0, (n, 3)) * (2.0, 1.2, 0.3)
    r = rng.uniform(0.03, 0.06, n)
    skin = 0.02
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    ii, jj = np.nonzero(np.triu(d < r[:, None] + r[None] + skin, 1))
    want = set(zip(ii.tolist(), jj.tolist()))
    saved = K.SHORT_AXIS_FASTEST
    try:
        for flag in (True, False):
            K.SHORT_AXIS_FASTEST = flag
            start, nbr, _ = K.build_pairs(x, r, n, skin, 2 * r.max() + skin, 64 * n)
            rows = np.repeat(np.arange(n), np.diff(start))
            got = set(zip(rows.tolist(), nbr.tolist()))
            assert got == want and len(want) > n
    finally:
        K.SHORT_AXIS_FASTEST = saved


def test_pair_list_of_a_polydisperse_bed_is_every_pair_within_the_cutoff():
    """Radii spanning a factor of 3 (small rows scan only the cells their own box reaches), in
    a dense bed and a sparse cloud: the pairs of a brute-force search, each once, j > i."""
    rng = np.random.default_rng(7)
    skin = 0.02
    for n, box in ((500, (1.0, 0.6, 0.8)), (120, (3.0, 0.5, 3.0))):
        x = rng.uniform(0.0, 1.0, (n, 3)) * box
        r = rng.uniform(0.05, 0.15, n)
        d = np.linalg.norm(x[:, None] - x[None], axis=2)
        ii, jj = np.nonzero(np.triu(d < r[:, None] + r[None] + skin, 1))
        want = set(zip(ii.tolist(), jj.tolist()))
        for cell in (2 * r.max() + skin, 3.0 * (2 * r.max() + skin)):
            start, nbr, _ = K.build_pairs(x, r, n, skin, cell, 10**6)
            rows = np.repeat(np.arange(n), np.diff(start))
            assert np.all(nbr > rows) and len(nbr) == len(want) > 10
            assert set(zip(rows.tolist(), nbr.tolist())) == want
