"""`granrom export vtk` of runs and state files: particles and walls read back with meshio,
fields with xarray (netCDF) and a VTI reader, times from the .pvd indexes."""
import json

import h5py
import meshio
import numpy as np
import pytest
import xarray as xr
from export_readers import read_pvd, read_vti

from granrom.core.cli import main
from granrom.core.dem.snapshot import Snapshot, SnapshotWriter
from granrom.core.dem.state import KINEMATIC, OUTLET, REDUCED
from granrom.core.io.export import export
from granrom.core.io.walls import scene_walls
from granrom.core.scene.spec import load_scene_spec, spec_to_json

BLADE = load_scene_spec("blade", scale=0.25, bed_thickness=0.3, bed_front_margin=0.6)  # grid 8 x 1 x 8
TIMES = (0.0, 0.05, 0.1)
EDGE0, BLADE_V = np.array([1.0, 0.0, 0.25]), np.array([0.5, 0.0, -0.1])
PROBE = (3, 0, 2)  # the voxel holding only the probe particle
V_PROBE = np.array([0.3, -0.1, 0.2])
R_PROBE = 0.04


def _edge(t):
    return EDGE0 + BLADE_V * t


def _frame(k: int, t: float) -> Snapshot:
    """A bed of 10 cm spheres under the grid, a probe sphere alone at the centre of voxel PROBE
    (box 8 cm < voxel 12.5 cm) and one outlet-flagged sphere in another voxel (left out)."""
    grid = BLADE.grid()
    origin = grid.world_origin(_edge(t))
    centre = origin + (np.array(PROBE) + 0.5) * grid.voxel_size
    bed = np.stack(np.meshgrid(np.arange(5) * 0.11 + 0.1, [-0.2, 0.0, 0.2], [0.05], indexing="ij"), -1).reshape(-1, 3)
    x = np.vstack([bed, centre, origin + [0.8, 0.3, 0.8]])
    n = len(x)
    rng = np.random.default_rng(k)
    v = rng.normal(0, 0.1, (n, 3))
    v[-2] = V_PROBE
    radius = np.full(n, 0.05)
    radius[-2] = R_PROBE
    flags = np.zeros(n, np.uint8)
    flags[:4] = REDUCED
    flags[4] = REDUCED | KINEMATIC
    flags[-1] = OUTLET
    z3 = lambda: np.zeros((1, 3))  # noqa: E731
    return Snapshot(t=t, step=100 * k, x=x, v=v, w=rng.normal(0, 1, (n, 3)), radius=radius,
                    mass=2500.0 * 4 / 3 * np.pi * radius**3, ids=np.arange(n, dtype=np.int64) + 10 * k, flags=flags,
                    body_position=_edge(t)[None, :], body_velocity=BLADE_V[None, :],
                    body_reaction=np.array([[-120.0, 0.0, 1962.0 + k]]), body_contact_force=z3(),
                    body_names=["blade"], controls={"blade_velocity": 0.5})


@pytest.fixture(scope="module")
def blade_run(tmp_path_factory):
    """A snapshot file as `granrom simulate blade --out` writes it (same writer and attributes)."""
    path = tmp_path_factory.mktemp("run") / "run.h5"
    w = SnapshotWriter(path, 1, attrs={"scene": "blade", "scale": 0.25, "seed": 0, "scene_spec": spec_to_json(BLADE)})
    frames = [_frame(k, t) for k, t in enumerate(TIMES)]
    for f in frames:
        w.write(f)
    return path, frames


def test_blade_run_to_vtk_and_netcdf(blade_run, tmp_path):
    path, frames = blade_run
    res = export(path, tmp_path, progress=False)
    assert res.frames == 3 and set(res.pvd) == {"particles", "walls", "bodies", "fields", "surface"}

    # particles: every array back as written, in the frame's row order
    entries = read_pvd(tmp_path / "particles.pvd")
    assert [t for _, t in entries] == list(TIMES)
    snap = frames[1]
    m = meshio.read(entries[1][0])
    np.testing.assert_array_equal(m.points, snap.x)
    assert m.cells[0].type == "vertex" and len(m.cells[0].data) == len(snap.ids)
    pd = m.point_data
    np.testing.assert_array_equal(pd["velocity"], snap.v)
    np.testing.assert_array_equal(pd["angular_velocity"], snap.w)
    np.testing.assert_array_equal(pd["radius"], snap.radius)
    np.testing.assert_array_equal(pd["id"], snap.ids)
    np.testing.assert_array_equal(pd["flags"], snap.flags)
    np.testing.assert_array_equal(pd["reduced"], [1] * 5 + [0] * (len(snap.ids) - 5))

    # walls: the blade's plates at the frame's blade position, planes cut to the scene box
    walls = scene_walls(BLADE)
    w = meshio.read(read_pvd(tmp_path / "walls.pvd")[1][0])
    quads = w.cells[0].data
    assert w.cells[0].type == "quad" and len(quads) == walls.count
    centres = w.points[quads].mean(axis=1)
    for i, name in enumerate(walls.names):
        if walls.body[i] >= 0:
            np.testing.assert_allclose(centres[i], _edge(TIMES[1]) + walls.local_point[i], atol=1e-12)
            np.testing.assert_allclose(w.cell_data["body_reaction"][0][i], snap.body_reaction[0])
    floor = w.points[quads[walls.names.index("floor")]]
    assert np.all(floor[:, 2] == 0.0)
    lo, hi = floor.min(axis=0), floor.max(axis=0)
    np.testing.assert_allclose([lo[0], lo[1], hi[0], hi[1]], [0.0, -0.4, BLADE.bed_length, 0.4])  # the bed box
    plate = walls.names.index("blade_lower")
    normal = np.cross(*(w.points[quads[plate]][[1, 3]] - w.points[quads[plate]][0]))
    np.testing.assert_allclose(normal / np.linalg.norm(normal), walls.normal[plate], atol=1e-12)

    b = meshio.read(read_pvd(tmp_path / "bodies.pvd")[2][0])
    np.testing.assert_array_equal(b.points, [_edge(TIMES[2])])
    np.testing.assert_array_equal(b.point_data["reaction"], frames[2].body_reaction)

    # fields: the probe voxel holds the probe's mass and velocity; the grid moves with the blade
    grid = BLADE.grid()
    V = grid.voxel_volume
    rho = 2500.0 * 4 / 3 * np.pi * R_PROBE**3 / V
    fe = read_pvd(tmp_path / "fields.pvd")
    assert [t for _, t in fe] == list(TIMES)
    vti = read_vti(fe[1][0])
    assert vti["shape"] == grid.shape
    np.testing.assert_allclose(vti["origin"], grid.world_origin(_edge(TIMES[1])), atol=1e-12)
    np.testing.assert_allclose(vti["spacing"], grid.voxel_size)
    np.testing.assert_allclose(vti["arrays"]["mass_density"][PROBE], rho, rtol=1e-12)
    np.testing.assert_allclose(vti["arrays"]["velocity"][PROBE], V_PROBE, rtol=1e-12)
    assert vti["arrays"]["occupancy"][PROBE] == 1 and vti["arrays"]["temperature"][PROBE] < 1e-20
    assert vti["arrays"]["mass_density"][7, 0, 7] == 0.0  # where the outlet particle is

    ds = xr.open_dataset(tmp_path / "fields.nc", engine="h5netcdf")
    try:
        np.testing.assert_array_equal(ds.time.values, TIMES)
        assert ds.mass_density.dims == ("time", "z", "y", "x") and ds.mass_density.attrs["units"] == "kg m-3"
        i, j, k = PROBE
        at = dict(time=1, x=i, y=j, z=k)
        np.testing.assert_allclose(float(ds.mass_density.isel(at)), rho, rtol=1e-6)  # float32
        np.testing.assert_allclose([float(ds[f"velocity_{c}"].isel(at)) for c in "xyz"], V_PROBE, rtol=1e-6)
        # coordinates: voxel centres relative to the blade; the world corner per frame
        np.testing.assert_allclose(ds.x.values, grid.origin[0] + (np.arange(8) + 0.5) * 0.125)
        assert ds.x.attrs["frame"] == "body:blade"
        np.testing.assert_allclose(ds.grid_origin.values[2], grid.world_origin(_edge(TIMES[2])))
        np.testing.assert_array_equal(ds.step.values, [0, 100, 200])
        assert json.loads(ds.attrs["grid"])["shape"] == [8, 1, 8]
    finally:
        ds.close()

    # surface: one quad per column at the top of its highest particle
    s = meshio.read(read_pvd(tmp_path / "surface.pvd")[1][0])
    top = s.cell_data["height"][0].reshape(8, 1)
    centre = grid.world_origin(_edge(TIMES[1]))[2] + (PROBE[2] + 0.5) * 0.125
    assert top[PROBE[0], 0] == pytest.approx(centre + R_PROBE)


def test_every_and_fields_choice(blade_run, tmp_path):
    path, _ = blade_run
    res = export(path, tmp_path, fields="netcdf", every=2, progress=False)
    assert res.frames == 2 and "fields" not in res.pvd and (tmp_path / "fields.nc").exists()
    assert [t for _, t in read_pvd(tmp_path / "particles.pvd")] == [TIMES[0], TIMES[2]]
    assert (tmp_path / "particles" / "particles_000002.vtu").exists()


def test_pile_state_file_and_a_file_without_spec(tmp_path):
    """A state file written by a scene (spec in its `extra`) gets walls and world-grid fields;
    one without a spec exports the particles only, with a note."""
    from granrom.core.dem.simulation import Simulation
    from granrom.core.dem.state import Material, Particles
    from granrom.core.scene.statefile import save_state

    spec = load_scene_spec("pile", scale=0.2, emitter_z=9.5)
    p = Particles.from_arrays(np.array([[0.0, 0.0, 0.5], [0.3, 0.1, 0.3], [-0.2, -0.1, -0.05]]), 0.05, 2500.0)
    p.v[:3] = [[0.0, 0.0, -1.0], [0.1, 0.0, 0.0], [0.0, 0.0, -0.3]]
    p.flags[2] = OUTLET | KINEMATIC
    sim = Simulation(p, Material(), scene_walls(spec), dt=1e-5)
    sim.t = 1.25
    save_state(tmp_path / "state.h5", sim, {"scene": "pile", "spec": json.loads(spec_to_json(spec))})
    res = export(tmp_path / "state.h5", tmp_path / "out", progress=False)
    assert res.kind == "state" and res.frames == 1 and set(res.pvd) == {"particles", "walls", "fields", "surface"}
    assert read_pvd(tmp_path / "out" / "particles.pvd")[0][1] == 1.25
    ds = xr.open_dataset(tmp_path / "out" / "fields.nc", engine="h5netcdf")
    try:
        grid = spec.grid()
        assert ds.x.attrs["frame"] == "world"
        np.testing.assert_allclose(ds.z.values, (np.arange(grid.shape[2]) + 0.5) * grid.voxel_size[2])
        total = float(ds.mass_density.isel(time=0).sum()) * grid.voxel_volume
        assert total == pytest.approx(2 * 2500.0 * 4 / 3 * np.pi * 0.05**3, rel=1e-6)  # outlet particle left out
    finally:
        ds.close()
    w = meshio.read(tmp_path / "out" / "walls" / "walls_000000.vtu")
    assert len(w.cells[0].data) == len(scene_walls(spec).names)

    with h5py.File(tmp_path / "state.h5", "a") as f:
        f["state"].attrs["extra"] = "{}"
    res = export(tmp_path / "state.h5", tmp_path / "bare", progress=False)
    assert set(res.pvd) == {"particles"} and "no scene spec" in res.notes[0]
    res = export(tmp_path / "state.h5", tmp_path / "given", spec=spec, fields="vti", progress=False)
    assert set(res.pvd) == {"particles", "walls", "fields", "surface"} and res.netcdf is None


def test_cli_export_and_bad_inputs(blade_run, tmp_path, capsys):
    path, _ = blade_run
    assert main(["export", "vtk", str(path), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    assert "exported 3 frame(s) of a run" in capsys.readouterr().out

    (tmp_path / "notes.h5").write_text("not hdf5")
    assert main(["export", "vtk", str(tmp_path / "notes.h5"), "--out", str(tmp_path / "x")]) == 2
    assert "not an HDF5 file" in capsys.readouterr().err
    with h5py.File(tmp_path / "samples.h5", "w") as f:
        f.create_dataset("P", data=np.zeros((2, 3)))
    assert main(["export", "vtk", str(tmp_path / "samples.h5"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "not a granrom run or recording" in err and "granrom simulate --out" in err and "['P']" in err
    with h5py.File(tmp_path / "broken.h5", "w") as f:
        f.create_group("frames/000000").attrs["t"] = 0.0
    assert main(["export", "vtk", str(tmp_path / "broken.h5"), "--out", str(tmp_path / "x")]) == 2
    assert "frame 000000 lacks" in capsys.readouterr().err
    assert main(["export", "vtk", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "x")]) == 2
    assert "does not exist" in capsys.readouterr().err
