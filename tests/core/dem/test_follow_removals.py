"""Removing rows from the engine (an outlet's sink, the adaptive split's parked rows) keeps fresh
neighbour lists by dropping the removed rows from them: no new search, the same dynamics as a
rebuild to round-off, and the forces re-evaluated only when a removed row carried one."""
import numpy as np

from granrom.core.dem import simulation as S
from granrom.core.dem.kernels import neighbours as K
from granrom.core.dem.state import Material, Particles, Walls

MAT = Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.5,
               rolling_friction=0.2)


def test_compact_csr_drops_removed_rows_and_renumbers():
    rng = np.random.default_rng(3)
    n = 40
    start = np.concatenate([[0], np.cumsum(rng.integers(0, 5, n))])
    idx = np.concatenate([np.sort(rng.choice(np.arange(i + 1, n + 5), min(start[i + 1] - start[i], n + 4 - i),
                                             replace=False)) for i in range(n)]) % n
    start = np.concatenate([[0], np.cumsum([min(start[i + 1] - start[i], n + 4 - i) for i in range(n)])])
    a = rng.normal(size=(idx.size, 3))
    b = rng.normal(size=(idx.size, 3))
    keep = rng.random(n) > 0.3
    new = np.cumsum(keep) - 1
    for rows in (True, False):
        s2, i2, a2, b2 = K.compact_csr(start, idx, a, b, keep, n, rows)
        want_rows, want_idx, want_k = [], [], []
        for i in np.flatnonzero(keep):
            for k in range(start[i], start[i + 1]):
                if rows and not keep[idx[k]]:
                    continue
                want_rows.append(new[i])
                want_idx.append(new[idx[k]] if rows else idx[k])
                want_k.append(k)
        assert s2.shape == (keep.sum() + 1,) and s2[-1] == len(want_idx)
        assert np.array_equal(np.repeat(np.arange(keep.sum()), np.diff(s2)), want_rows)
        assert np.array_equal(i2, want_idx)
        assert np.array_equal(a2, a[want_k]) and np.array_equal(b2, b[want_k])


def _bed(seed: int = 1) -> S.Simulation:
    """180 spheres settling on a floor (many touching pairs and wall contacts), six falling far above."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(6), np.arange(6), np.arange(5), indexing="ij"), -1).reshape(-1, 3)
    x = 0.105 * g + (0.06, 0.06, 0.06) + rng.uniform(-0.004, 0.004, (len(g), 3))
    x = np.vstack([x, [(0.1 + 0.15 * k, 0.3, 2.5) for k in range(6)]])  # six in free flight, far above
    p = Particles.from_arrays(x, rng.uniform(0.045, 0.052, len(x)), MAT.density)
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    sim = S.Simulation(p, MAT, w, threads=1)
    sim.step(3000)  # 0.2 s: about 180 touching pairs
    return sim


def _bed_rows(sim, below_id: int = 180):
    """Positions and velocities of the bed's rows (ids < 180), in id order."""
    p = sim.particles
    o = np.argsort(p.ids[:p.n])
    m = p.ids[:p.n][o] < below_id
    return p.x[:p.n][o][m], p.v[:p.n][o][m]


def test_removing_rows_that_touch_nothing_leaves_the_rest_bit_for_bit():
    """The six in free flight removed (as at an outlet's sink): no search, the forces kept, and
    the bed moves exactly as if they had never been removed. (Built again, the forces were
    evaluated again after the step's second half kick, with the new velocities in the damping:
    the bed's velocities moved by up to 7e-5 m/s at the next step.)"""
    sims = [_bed() for _ in range(3)]
    sims[1].follow_removals = False
    builds = sims[0].nlist.builds
    for s in sims[:2]:
        p = s.particles
        mask = p.x[:p.n, 2] > 1.5
        assert mask.sum() == 6 and not p.f[:p.n][mask].any()
        f_rest = p.f[:p.n][~mask].copy()
        gone = s.remove(mask)
        assert np.array_equal(np.sort(gone), np.arange(180, 186)) and p.n == 180
    assert sims[0].nlist.builds == builds and sims[0]._ready()
    assert np.array_equal(sims[0].particles.f[:180], f_rest)
    assert not sims[1]._ready()
    b = [sims[0].nlist.builds, sims[2].nlist.builds]
    for _ in range(10):
        for s in sims:
            s.step(1)
    assert [sims[0].nlist.builds, sims[2].nlist.builds] == b  # no build since: same lists, same sums
    (xa, va), (xb, vb), (xc, vc) = (_bed_rows(s) for s in sims)
    assert np.array_equal(xa, xc) and np.array_equal(va, vc)
    assert np.abs(vb - vc).max() > 1e-7  # the rebuild path's re-evaluated forces
    for s in sims:
        s.step(300)  # with builds (whose cells differ with the six present): round-off only
    (xa, va), (xb, vb), (xc, vc) = (_bed_rows(s) for s in sims)
    assert np.abs(xa - xc).max() < 1e-9


def test_removal_of_touching_rows_reevaluates_forces_without_a_search():
    sims = [_bed() for _ in range(2)]
    sims[1].follow_removals = False
    for s in sims:
        p = s.particles
        mask = np.zeros(p.n, bool)
        mask[np.argsort(np.abs(p.x[:p.n, 0] - 0.3) + np.abs(p.x[:p.n, 1] - 0.3) + 9 * (p.x[:p.n, 2] > 1.5))[:8]] = True
        assert np.abs(p.f[:p.n][mask]).sum() > 0
        b = s.nlist.builds
        s.remove(mask)
        assert not s._ready()
    assert sims[0].nlist.builds == b
    for s in sims:
        s.step(1)  # prepares: the forces again (no search for the first)
    assert sims[0].nlist.builds == b
    (xa, va), (xb, vb) = (_bed_rows(s) for s in sims)
    assert np.allclose(xa, xb, rtol=0, atol=1e-12) and np.allclose(va, vb, rtol=0, atol=1e-9)
    for s in sims:
        s.step(300)
    (xa, va), (xb, vb) = (_bed_rows(s) for s in sims)
    assert np.abs(xa - xb).max() < 1e-8


def test_stale_lists_are_built_again_after_a_removal():
    sim = _bed()
    p = sim.particles
    p.x[:p.n, 0] += 0.5  # moved in place
    sim.invalidate()
    b = sim.nlist.builds
    sim.remove(np.arange(p.n) < 3)
    sim.step(1)
    assert sim.nlist.builds == b + 1


def test_refresh_forces_evaluates_the_changed_configuration():
    """Rows moved in place between engine phases (as the adaptive split moves its reduced rows):
    after ``refresh_forces`` the next step starts from the forces of the new configuration,
    from the same lists when they still cover it and after a build when they do not."""
    sims = [_bed() for _ in range(2)]
    for s in sims:
        p = s.particles
        top = int(np.argmax(p.x[:180, 2]))
        p.x[top, 2] -= 0.2 * s.skin  # within the skin: the lists still cover it
    b = sims[0].nlist.builds
    sims[0].refresh_forces()
    sims[0].step(1)
    assert sims[0].nlist.builds == b
    # the reference: the same change, lists built again and forces evaluated from scratch
    sims[1].invalidate()
    sims[1].step(1)
    (xa, va), (xb, vb) = (_bed_rows(s) for s in sims)
    assert np.allclose(va, vb, rtol=0, atol=1e-9) and np.allclose(xa, xb, rtol=0, atol=1e-12)
    sim = _bed()
    p = sim.particles
    p.x[int(np.argmax(p.x[:180, 2])), 2] -= 3.0 * sim.skin  # beyond the skin: a build first
    b = sim.nlist.builds
    sim.refresh_forces()
    sim.step(1)
    assert sim.nlist.builds == b + 1
