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
