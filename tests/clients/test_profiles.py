"""Control profiles: the two built-in paper profiles and CSV files."""
from __future__ import annotations

import numpy as np
import pytest

from granrom.clients.profiles import Profile, blade_standard, pile_fill_discharge, profile_by_name, read_csv


def test_pile_fill_discharge_phases():
    p = pile_fill_discharge()
    assert p.duration == pytest.approx(120.0)
    assert set(p.names) == {"outlet_velocity", "emitter_rate", "emitter_x"}
    start = p.at(1.0)
    assert start["outlet_velocity"] == 0.0 and start["emitter_rate"] > 0        # filling, outlet closed
    ts = np.arange(0, 100, 0.5)
    j = p.sample(ts)["outlet_velocity"]
    assert j.max() <= 0.5 and j.min() >= 0.0                                    # inside the training range
    assert p.at(110.0)["outlet_velocity"] == pytest.approx(1.0)                # well outside at the end
    assert p.at(110.0)["emitter_rate"] == 0.0


def test_blade_standard_follows_the_scene_trajectory():
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("blade")
    p = blade_standard()
    phases = spec.trajectory_phases()
    assert p.duration == pytest.approx(sum(ph[0] for ph in phases))
    t = 0.0
    for dur, vx, vz in phases:
        mid = p.at(t + 0.5 * dur)
        assert mid["blade_velocity"] == pytest.approx(vx)
        assert mid["blade_vertical_velocity"] == pytest.approx(vz)
        t += dur
    assert p.at(t + 1.0)["blade_velocity"] == 0.0
    # integrating the vertical velocity over lowering reaches the push depth below the bed top
    lower = phases[0]
    assert lower[0] * lower[2] == pytest.approx(-(spec.start_height + spec.push_depth))


def test_csv_linear_and_previous(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("# a comment\nt,outlet_velocity\n0,0.0\n1,0.2\n3,0.4\n")
    p = read_csv(f)
    assert p.at(0.5)["outlet_velocity"] == pytest.approx(0.1)
    assert p.at(-1)["outlet_velocity"] == 0.0 and p.at(10)["outlet_velocity"] == pytest.approx(0.4)
    q = profile_by_name(str(f), interp="previous")
    assert q.at(0.9)["outlet_velocity"] == 0.0 and q.at(1.0)["outlet_velocity"] == pytest.approx(0.2)
    assert profile_by_name("fig8b").name == "pile-fill-discharge"


@pytest.mark.parametrize("text,match", [
    ("x,y\n0,1\n", "time column"),
    ("t,a\n0,1\n0,2\n", "strictly increasing"),
    ("t,a\n0,abc\n", "non-numeric"),
    ("t,a\n0,1,2\n", "fields"),
    ("t,a\n0,nan\n", "non-finite"),
    ("t,a\n", "at least one data row"),
])
def test_csv_errors(tmp_path, text, match):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_csv(f)


def test_unknown_profile_and_select():
    with pytest.raises(ValueError, match="unknown profile"):
        profile_by_name("nope")
    p = Profile("x", [0, 1], {"a": [0, 1], "b": [1, 2]})
    assert p.select(["a"]).names == ["a"]
    with pytest.raises(ValueError, match="nothing to send"):
        p.select(["c"])
