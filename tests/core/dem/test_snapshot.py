"""Snapshot writer, state save/load round trip, VTK output."""
import numpy as np

from granrom.core.dem.operations import Periodic
from granrom.core.dem.simulation import Simulation
from granrom.core.dem.snapshot import SnapshotWriter, VTKWriter, load_state, read_snapshots, save_state
from granrom.core.dem.state import KinematicBodies, Material, Particles, Walls


def _sim():
    p = Particles.from_arrays(np.array([[0.0, 0.0, 0.06], [0.3, 0.0, 0.2]]), np.array([0.05, 0.06]), 2500.0)
    b = KinematicBodies()
    b.add("blade", (1.0, 0.0, 0.5), 100.0, velocity=(0.1, 0.0, 0.0))
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    w.add("plate", (1.0, 0.0, 0.5), (0, 1, 0), (0, 0, 1), 0.5, 0.2, one_sided=False, body=0,
          body_position=b.position[0])
    return Simulation(p, Material(), w, b, dt=5e-5, threads=1)


def test_snapshot_writer_and_state_roundtrip(tmp_path):
    sim = _sim()
    sim.add_operation(SnapshotWriter(tmp_path / "run.h5", Periodic(10), controls=lambda s: {"j": 0.5 * s.t}))
    sim.add_operation(VTKWriter(tmp_path / "vtk", Periodic(25)))
    sim.step(50)
    frames = list(read_snapshots(tmp_path / "run.h5"))
    assert [f.step for f in frames] == [10, 20, 30, 40, 50]
    last = frames[-1]
    assert np.allclose(last.x, sim.particles.x[:2]) and np.allclose(last.controls["j"], 0.5 * sim.t)
    assert np.allclose(last.body_position[0], (1.0 + 0.1 * sim.t, 0, 0.5))
    assert last.body_names == ["blade"]
    assert len(list((tmp_path / "vtk").glob("*.vtk"))) == 2
    save_state(sim, tmp_path / "state.h5", scene="test")
    p, bodies, info = load_state(tmp_path / "state.h5")
    assert p.n == 2 and np.array_equal(p.ids[:2], sim.particles.ids[:2])
    assert np.allclose(p.x[:2], sim.particles.x[:2]) and np.allclose(p.inertia[:2], sim.particles.inertia[:2])
    assert bodies.names == ["blade"] and bodies.mass[0] == 100.0
    assert info["scene"] == "test" and abs(info["t"] - sim.t) < 1e-12
    p.add(np.array([[2.0, 0, 1.0]]), 0.05, 2500.0)
    assert p.ids[2] == sim.particles.next_id
