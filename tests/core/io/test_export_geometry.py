"""Wall quads cut to the scene box, and frames without particles (an empty hopper's start)."""
import meshio
import numpy as np
from export_readers import read_pvd

from granrom.core.dem.snapshot import Snapshot, SnapshotWriter
from granrom.core.dem.state import Walls
from granrom.core.io.export import export
from granrom.core.io.walls import wall_quads
from granrom.core.scene.spec import load_scene_spec, spec_to_json


def test_planes_are_cut_to_the_box_and_plates_keep_their_size():
    w = Walls()
    w.add("tilted", (0.0, 0.0, 0.5), (1, 0, 1), (0, 1, 0))  # an infinite plane at 45 degrees
    w.add("plate", (2.0, 0.0, 0.0), (0, 1, 0), (0, 0, 1), half_u=0.2, half_v=0.1, one_sided=False, body=0,
          body_position=(1.0, 0.0, 0.0))
    box = np.array([[-1.0, -2.0, 0.0], [1.0, 2.0, 1.0]])
    pts, quads = wall_quads(w, np.array([[1.5, 0.0, 0.0]]), box)
    assert quads.shape == (2, 4)
    tilted = pts[quads[0]]
    u, v = w.axis_u[0], w.axis_v[0]
    rel_box = np.array([[x, y, z] for x in box[:, 0] for y in box[:, 1] for z in box[:, 2]]) - w.point[0]
    for axis in (u, v):  # the quad spans exactly the box's shadow on the plane
        np.testing.assert_allclose(sorted({round(float(s), 12) for s in (tilted - w.point[0]) @ axis}),
                                   [(rel_box @ axis).min(), (rel_box @ axis).max()])
    np.testing.assert_allclose((tilted - w.point[0]) @ w.normal[0], 0.0, atol=1e-12)
    plate = pts[quads[1]]
    np.testing.assert_allclose(plate.mean(axis=0), (2.5, 0.0, 0.0))  # body moved by 0.5 m
    np.testing.assert_allclose(np.ptp(plate, axis=0), (0.0, 0.4, 0.2))


def test_a_frame_without_particles_exports(tmp_path):
    spec = load_scene_spec("pile", scale=0.2, emitter_z=9.5)
    z3, z = np.zeros((0, 3)), np.zeros(0)
    w = SnapshotWriter(tmp_path / "run.h5", 1, attrs={"scene": "pile", "scene_spec": spec_to_json(spec)})
    w.write(Snapshot(t=0.0, step=0, x=z3, v=z3, w=z3, radius=z, mass=z, ids=np.zeros(0, np.int64),
                     flags=np.zeros(0, np.uint8), body_position=z3, body_velocity=z3, body_reaction=z3,
                     body_contact_force=z3))
    w.write(Snapshot(t=0.02, step=4, x=np.array([[0.0, 0.0, 2.0]]), v=np.array([[0.0, 0.0, -1.0]]), w=np.zeros((1, 3)),
                     radius=np.array([0.05]), mass=np.array([1.31]), ids=np.array([0]), flags=np.zeros(1, np.uint8),
                     body_position=z3, body_velocity=z3, body_reaction=z3, body_contact_force=z3))
    res = export(tmp_path / "run.h5", tmp_path / "out", progress=False)
    assert res.frames == 2
    files = read_pvd(tmp_path / "out" / "particles.pvd")
    assert [t for _, t in files] == [0.0, 0.02] and all(f.exists() for f, _ in files)
    # (meshio cannot read a mesh without points back; VTK and ParaView read it as an empty set)
    assert len(meshio.read(files[1][0]).points) == 1
