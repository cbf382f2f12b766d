"""`granrom export vtk` of a service recording (`granrom client drive --out`): fields as VTI and
netCDF, the surface as VTU, the blade force in the netCDF file."""
import meshio
import numpy as np
import xarray as xr
from export_readers import read_pvd, read_vti

from granrom.clients.recorder import Recorder
from granrom.clients.session import Output
from granrom.core.io.export import export

SHAPE = (4, 2, 3)
SPACING = (0.125, 0.5, 0.125)


def _origin(tick):
    return (1.0 + 0.01 * tick, -0.5, 0.05)  # a co-moving grid: the corner moves with the blade


def _outputs(tick):
    nx, ny, nz = SHAPE
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    vel = np.stack([i + 0.1 * tick, j * 1.0, -k * 1.0], -1).astype(np.float32)
    dens = (100.0 * i + 10.0 * j + k + tick).astype(np.float32)
    surf = (0.1 * np.arange(nx)[:, None] + 0.01 * np.arange(ny)[None, :] + 0.001 * tick).astype(np.float32)
    t = tick / 60.0
    data = {"velocity": vel, "density": dens, "surface": surf, "blade_force": np.array([-50.0, 0.0, 900.0 + tick])}
    return [Output(key=k, data=a, tick=tick, sim_time=t, control_seq=tick, flags=1 if tick == 3 else 0,
                   origin=_origin(tick), spacing=SPACING, t_recv=0.0) for k, a in data.items()]


def test_recording_to_vtk_and_netcdf(tmp_path):
    path = tmp_path / "rec.h5"
    with Recorder(path, meta={"scene": "blade", "profile": "blade-push"}, block=2) as rec:
        for tick in (1, 2, 3, 5):
            for o in _outputs(tick):
                if not (tick == 5 and o.key == "density"):  # a dropped sample
                    rec.add_output(o)
    res = export(path, tmp_path / "out", progress=False)
    assert res.kind == "recording" and res.frames == 4 and set(res.pvd) == {"fields", "surface"}

    fe = read_pvd(tmp_path / "out" / "fields.pvd")
    assert [t for _, t in fe] == [1 / 60, 2 / 60, 3 / 60, 5 / 60]
    v = read_vti(fe[1][0])  # tick 2
    assert v["shape"] == SHAPE
    np.testing.assert_allclose(v["origin"], _origin(2))
    np.testing.assert_allclose(v["spacing"], SPACING)
    assert v["arrays"]["density"][3, 1, 2] == 100 * 3 + 10 * 1 + 2 + 2
    np.testing.assert_allclose(v["arrays"]["velocity"][3, 1, 2], [3.2, 1.0, -2.0], rtol=1e-6)
    assert "density" not in read_vti(fe[3][0])["arrays"]

    s = meshio.read(read_pvd(tmp_path / "out" / "surface.pvd")[2][0])  # tick 3
    h = s.cell_data["height"][0].reshape(SHAPE[:2])
    np.testing.assert_allclose(h[2, 1], 0.2 + 0.01 + 0.003, rtol=1e-6)
    quad = s.points[s.cells[0].data[2 * SHAPE[1] + 1]]  # column (2, 1)
    np.testing.assert_allclose(quad[:, :2].min(0), [_origin(3)[0] + 2 * 0.125, -0.5 + 0.5])

    ds = xr.open_dataset(tmp_path / "out" / "fields.nc", engine="h5netcdf")
    try:
        np.testing.assert_allclose(ds.time.values, [1 / 60, 2 / 60, 3 / 60, 5 / 60])
        np.testing.assert_array_equal(ds.tick.values, [1, 2, 3, 5])
        np.testing.assert_array_equal(ds.flags.values, [0, 0, 1, 0])
        assert float(ds.density.isel(time=1, x=3, y=1, z=2)) == 314.0
        assert np.isnan(float(ds.density.isel(time=3, x=0, y=0, z=0)))  # not received at tick 5
        assert float(ds.velocity_x.isel(time=0, x=2, y=0, z=1)) == np.float32(2.1)
        np.testing.assert_allclose(float(ds.surface_height.isel(time=3, x=1, y=1)), 0.1 + 0.01 + 0.005, rtol=1e-6)
        np.testing.assert_allclose(ds.blade_force.values[:, 2], [901.0, 902.0, 903.0, 905.0])
        # the grid moves, so coordinates are relative to its corner, which is given per frame
        np.testing.assert_allclose(ds.x.values, (np.arange(4) + 0.5) * 0.125)
        np.testing.assert_allclose(ds.grid_origin.values[:, 0], [1.01, 1.02, 1.03, 1.05], rtol=1e-6)
        assert ds.attrs["recording_profile"] == "blade-push" and "format" not in ds.attrs
    finally:
        ds.close()


def test_recording_without_grid_outputs_is_refused(tmp_path):
    import pytest

    path = tmp_path / "rec.h5"
    with Recorder(path) as rec:
        rec.add_output(_outputs(1)[3])  # only the blade force
    with pytest.raises(ValueError, match="no velocity, density or surface"):
        export(path, tmp_path / "out", progress=False)
