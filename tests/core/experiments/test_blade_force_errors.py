"""The push-phase horizontal-force errors of the blade experiment."""
import numpy as np
import pytest

from granrom.core.experiments.blade import _blade_controls, push_force_errors


def test_push_force_errors_use_the_push_windows_only():
    dt = 0.25
    t = np.arange(1, 13) * dt                        # sample ends 0.25 .. 3.0 s
    res = np.where((t > 1.0) & (t <= 2.0), 1000.0, 5000.0)  # large outside the push (lowering spikes)
    model = 0.5 * res                               # half the force everywhere
    e = push_force_errors(t, res[:, None], model[:, None], t_push=(1.0, 2.0), sample_dt=dt, t_forward=2.0)
    assert e["push_samples"] == 4                   # windows ending at 1.25, 1.5, 1.75, 2.0
    assert e["fx_mean_resolved"] == pytest.approx(1000.0)
    assert e["fx_mean_relative_error"] == pytest.approx(-0.5)
    assert e["fx_rms_relative_error"] == pytest.approx(0.5)
    assert e["fx_peak_relative_error"] == pytest.approx(-0.5)
    assert e["fx_peak_forward_resolved"] == pytest.approx(5000.0)  # the spike before the push counts here


def test_blade_controls_follow_the_model():
    v = np.array([1.0, 0.0, -0.25])
    assert _blade_controls(["blade_velocity"], v) == {"blade_velocity": 1.0}
    assert _blade_controls(["blade_velocity", "blade_vertical_velocity"], v) == \
        {"blade_velocity": 1.0, "blade_vertical_velocity": -0.25}
    with pytest.raises(ValueError, match="cannot supply"):
        _blade_controls(["outlet_velocity"], v)
