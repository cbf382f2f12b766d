"""Error measures on analytic cases (paper eqs. 11-13, exit times, reduction, speed)."""
import numpy as np
import pytest

from granrom.core.rom import metrics as M


def test_velocity_error_uniform_offset():
    # every occupied voxel off by (0.3, 0.4, 0) m/s -> |du| = 0.5; v0 = 1 -> E_v = 0.5
    u = np.zeros((10, 3))
    up = np.tile([0.3, 0.4, 0.0], (10, 1))
    assert M.velocity_error(u, up, v0=1.0, mask=np.ones(10, bool)) == pytest.approx(0.5)
    assert M.velocity_error(u, up, v0=0.5, mask=np.ones(10, bool)) == pytest.approx(1.0)
    assert M.velocity_error(u, u, v0=1.0) == 0.0


def test_velocity_error_mask_and_weight():
    u = np.zeros((4, 3))
    up = np.zeros((4, 3))
    up[0, 0] = 1.0  # only voxel 0 wrong
    rho = np.array([500.0, 1000.0, 1000.0, 0.0])
    # unweighted over the 3 voxels with material: sqrt(1/3)
    assert M.velocity_error(u, up, 1.0, mask=rho > 0) == pytest.approx(np.sqrt(1 / 3))
    # weighted, rho0 = 1000: w0 = 0.5 -> sqrt(0.5/3)
    assert M.velocity_error(u, up, 1.0, rho=rho, rho0=1000.0) == pytest.approx(np.sqrt(0.5 / 3))
    # empty V_B
    assert M.velocity_error(u, up, 1.0, mask=np.zeros(4, bool)) == 0.0
    with pytest.raises(ValueError):
        M.velocity_error(u, up, 0.0)
    with pytest.raises(ValueError):
        M.velocity_error(u, up, 1.0, rho=rho)  # no rho0


def test_temperature_error():
    T = np.array([0.04, 0.04, 0.0])
    rho = np.array([1.0, 1.0, 0.0])
    # two voxels with T = 0.04 m^2/s^2, v0 = 0.2 -> sqrt(0.04/0.04) = 1
    assert M.temperature_error(T, 0.2, rho=rho, rho0=1.0) == pytest.approx(1.0)
    assert M.temperature_error(T, 0.4, mask=rho > 0) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        M.temperature_error(-T, 1.0)


def test_surface_height_error():
    h = np.full((4, 5), 2.0)
    # uniform offset 0.2 m over a 2 m deep layer -> 10 % relative error
    assert M.surface_height_error(h, h + 0.2, cell_area=0.25) == pytest.approx(0.1)
    # literal formula: sqrt(sum d^2 dA / V) = sqrt(0.04 A / (2 A)) = sqrt(0.02)
    assert M.surface_height_error(h, h - 0.2, 0.25, form="literal") == pytest.approx(np.sqrt(0.02))
    assert M.surface_height_error(h, h, 0.25) == 0.0
    # reference surface h0 = 1 halves the volume -> doubles the relative error
    assert M.surface_height_error(h, h + 0.2, 0.25, h0=1.0) == pytest.approx(0.2)
    assert M.surface_height_error(np.zeros(3), np.ones(3), 1.0) == float("inf")


def test_exit_times():
    res = {i: 10.0 + i for i in range(10)}
    red = {i: 10.0 + i + (1.0 if i % 2 else -1.0) for i in range(10)}  # +-1 s alternately
    red[99] = 3.0  # only reduced
    c = M.compare_exit_times(res, red, bin_width=5.0)
    assert c.n_common == 10 and c.n_only_reduced == 1 and c.n_only_resolved == 0
    assert c.bias == pytest.approx(0.0)
    assert c.std == pytest.approx(1.0)
    assert c.mad == pytest.approx(1.0)
    assert c.mean_exit_time == pytest.approx(14.5)
    assert c.discharge_duration == pytest.approx(9.0)  # resolved exits 10..19 s
    assert c.duration_relative_mad == pytest.approx(1.0 / 9.0)
    assert c.relative_mad == pytest.approx(1.0 / 14.5)
    assert c.rate_resolved.sum() * 5.0 == 10
    assert c.rate_reduced.sum() * 5.0 == 11
    assert c.summary()["n_common"] == 10


def test_reduction_and_speed():
    assert M.reduction_factor([0, 10, 20], [100, 100, 100]) == pytest.approx(0.1)
    assert M.reduction_factor([0], [0]) == 0.0
    with pytest.raises(ValueError):
        M.reduction_factor([5], [2])
    s = M.speed_report(70.0, 271.0, 13.0)
    assert s.speedup == pytest.approx(271 / 13)
    assert s.t_res_over_t_real == pytest.approx(271 / 70)
    assert s.summary()["speedup"] == pytest.approx(20.846, rel=1e-3)


def test_experiment_table_and_json(tmp_path):
    import json

    from granrom.core.experiments import ExperimentResult, table, write_json

    r = ExperimentResult(name="pile-discharge", mode="reduced", t_real=70.0, t_res=271.0, t_red=13.0,
                         reduction=0.0, error=0.1, error_measure="exit-time MAD / discharge duration", n_particles=1700)
    assert r.speedup == pytest.approx(271 / 13) and r.accuracy == pytest.approx(0.9)
    txt = table([r])
    assert "pile-discharge" in txt and "90.0%" in txt
    doc = json.loads(write_json(tmp_path / "o.json", [r]).read_text())
    row = doc["experiments"][0]
    for k in ("name", "mode", "t_res_over_t_real", "t_red_over_t_real", "speedup", "reduction", "accuracy",
              "error_measure"):
        assert k in row
    assert row["t_red_over_t_real"] == pytest.approx(13 / 70)
