"""Contact history survives a reordering of the rows: the tangential history (displacement of
the lower row relative to the other) flips sign with the pair's order, the rolling history
(r_eff n x (w_i - w_j) dt accumulated: n and w_i - w_j both flip) does not."""
import numpy as np

from granrom.core.dem.simulation import Simulation
from granrom.core.dem.state import Material, Particles


def _run(order=None) -> Particles:
    """Two spheres pressed together (a small overlap, no gravity), sliding and rolling on each
    other: 40 steps, then ``p.permute(order)`` (None: nothing), then 40 steps."""
    x = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0999]])
    p = Particles.from_arrays(x, np.array([0.05, 0.05]), 2500.0)
    p.v[:2] = [[0.01, 0.0, 0.0], [-0.01, 0.0, 0.0]]
    p.w[:2] = [[0.0, 2.0, 0.0], [0.0, -3.0, 1.0]]
    sim = Simulation(p, Material(), gravity=(0.0, 0.0, 0.0), dt=2e-6, threads=1, sort_every=0)
    sim.step(40)
    # the swap happens with a live rolling (and tangential) history: the case LAMMPS gets wrong
    assert np.abs(sim.nlist.hist_r).max() > 0 and np.abs(sim.nlist.hist_t).max() > 0
    if order is not None:
        p.permute(np.array(order))  # [0, 1] rebuilds the list the same way without swapping
    sim.step(40)
    return p


def test_histories_follow_a_row_swap():
    a = _run([0, 1])
    b = _run([1, 0])
    order = np.argsort(b.ids[:2])
    for name in ("x", "v", "w"):
        np.testing.assert_allclose(getattr(b, name)[:2][order], getattr(a, name)[:2], rtol=1e-12, atol=1e-15)


def test_a_rebuild_does_not_advance_the_springs_again():
    """Re-evaluating forces after a change of the particle set (here an identity permutation)
    must not advance the tangential/rolling springs a second time for the same step: the
    trajectory then stays within the damping's half-step velocity difference of the undisturbed
    one (spin 5e-7 rad/s here; advancing the springs again gave 2e-5)."""
    a, b = _run(None), _run([0, 1])
    assert np.abs(a.w[:2] - b.w[:2]).max() < 2e-6
    assert np.abs(a.x[:2] - b.x[:2]).max() < 4e-12
