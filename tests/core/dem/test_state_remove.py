"""Particles.remove: stable in-place compaction of every per-particle array."""
import numpy as np

from granrom.core.dem.state import Particles


def test_remove_keeps_order_and_all_arrays_consistent():
    rng = np.random.default_rng(3)
    p = Particles.from_arrays(rng.random((500, 3)), rng.uniform(0.05, 0.15, 500), 2500.0,
                              v=rng.normal(size=(500, 3)))
    p.w[:500] = rng.normal(size=(500, 3))
    p.flags[:500] = rng.integers(0, 16, 500)
    before = {k: getattr(p, k)[:500].copy() for k in ("x", "v", "w", "radius", "mass", "inertia", "ids", "flags")}
    mask = rng.random(500) < 0.3
    v0 = p.version
    gone = p.remove(mask)
    assert np.array_equal(gone, before["ids"][mask])
    assert p.n == 500 - mask.sum() and p.version == v0 + 1
    for k, a in before.items():
        np.testing.assert_array_equal(getattr(p, k)[: p.n], a[~mask])
    assert np.all(p.ids[p.n:500] == -1)
    assert len(p.remove(np.zeros(p.n, bool))) == 0  # nothing to remove: no change
    p.remove(np.ones(p.n, bool))
    assert p.n == 0


def test_remove_without_order_keeps_the_same_particles():
    rng = np.random.default_rng(4)
    p = Particles.from_arrays(rng.random((300, 3)), rng.uniform(0.05, 0.15, 300), 2500.0,
                              v=rng.normal(size=(300, 3)))
    names = ("x", "v", "radius", "mass", "inertia", "flags")
    before = {int(i): {k: getattr(p, k)[r].copy() for k in names} for r, i in enumerate(p.ids[:300])}
    mask = rng.random(300) < 0.3
    gone = p.remove(mask, keep_order=False)
    assert sorted(gone.tolist()) == sorted(int(i) for i, m in zip(before, mask) if m)
    assert p.n == 300 - mask.sum()
    assert set(gone.tolist()).isdisjoint(p.ids[: p.n].tolist())
    assert set(gone.tolist()) | set(p.ids[: p.n].tolist()) == set(before)
    for r, i in enumerate(p.ids[: p.n].tolist()):  # every row still carries its own particle
        for k in names:
            np.testing.assert_array_equal(getattr(p, k)[r], before[i][k])
    assert np.all(p.ids[p.n:300] == -1)
