"""Control profiles as data (granrom.core.profiles): CSV and JSON files, the stated
interpolation, the checks against a scene's controls, writing and reading back."""
from __future__ import annotations

import json

import numpy as np
import pytest

from granrom.core.profiles import (Profile, check_scene_controls, constant_profile, load_profile, profile_by_name,
                                   read_profile, write_profile)


def test_csv_states_its_interpolation_and_the_caller_overrides(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("# interp: step\nt,outlet_velocity\n0,0.0\n1,0.2\n")
    p = read_profile(f)
    assert p.interp == "previous" and p.at(0.9)["outlet_velocity"] == 0.0
    assert read_profile(f, interp="linear").at(0.5)["outlet_velocity"] == pytest.approx(0.1)
    g = tmp_path / "q.csv"
    g.write_text("t,outlet_velocity\n0,0.0\n1,0.2\n")
    assert read_profile(g).interp == "linear"  # neither: linear


def test_json_columns_and_rows(tmp_path):
    a = tmp_path / "a.json"
    a.write_text(json.dumps({"interp": "previous", "t": [0, 2], "controls": {"outlet_velocity": [0.1, 0.3],
                                                                           "emitter_rate": [50, 0]}}))
    b = tmp_path / "b.json"
    b.write_text(json.dumps({"interp": "previous", "knots": [{"t": 0, "outlet_velocity": 0.1, "emitter_rate": 50},
                                                             {"t": 2, "outlet_velocity": 0.3, "emitter_rate": 0}]}))
    pa, pb = read_profile(a), read_profile(b)
    for p in (pa, pb):
        assert p.interp == "previous" and sorted(p.names) == ["emitter_rate", "outlet_velocity"]
        assert p.at(1.0) == {"outlet_velocity": 0.1, "emitter_rate": 50.0} or p.at(1.0)["outlet_velocity"] == 0.1
        assert p.at(3.0)["outlet_velocity"] == pytest.approx(0.3)


@pytest.mark.parametrize("suffix", [".csv", ".json"])
def test_write_and_read_back(tmp_path, suffix):
    p = Profile("x", [0.0, 0.5, 2.0], {"blade_velocity": [1.0, 0.8, 0.0], "blade_vertical_velocity": [-0.2, 0, 0]},
                interp="previous", meta={"kind": "test", "t_push": [0.5, 2.0]})
    q = read_profile(write_profile(p, tmp_path / f"p{suffix}"))
    assert q.interp == "previous" and q.names == p.names and q.meta["t_push"] == [0.5, 2.0]
    np.testing.assert_array_equal(q.t, p.t)
    for k in p.names:
        np.testing.assert_array_equal(q.values[k], p.values[k])


@pytest.mark.parametrize("name,text,match", [
    ("empty.csv", "", "empty profile"),
    ("header.csv", "t,outlet_velocity\n", "empty profile"),
    ("order.csv", "t,outlet_velocity\n0,0.1\n2,0.2\n1,0.3\n", "strictly increasing"),
    ("nan.csv", "t,outlet_velocity\n0,nan\n", "non-finite"),
    ("notime.csv", "x,outlet_velocity\n0,1\n", "time column"),
    ("empty.json", "{}", "needs 't'"),
    ("nolist.json", '{"t": [], "controls": {"outlet_velocity": []}}', "empty profile"),
    ("nan.json", '{"t": [0, 1], "controls": {"outlet_velocity": [0.1, NaN]}}', "non-finite"),
    ("null.json", '{"t": [0, 1], "controls": {"outlet_velocity": [0.1, null]}}', "non-finite"),
    ("order.json", '{"t": [0, 0], "controls": {"outlet_velocity": [0.1, 0.2]}}', "strictly increasing"),
    ("len.json", '{"t": [0, 1], "controls": {"outlet_velocity": [0.1]}}', "1 values for 2 knots"),
    ("rows.json", '{"knots": [{"t": 0, "a": 1}, {"t": 1, "b": 2}]}', "knot 1 has controls"),
    ("bad.json", '{"t": [0', "not valid JSON"),
])
def test_bad_files_say_what_is_wrong(tmp_path, name, text, match):
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_profile(f)


def test_unknown_controls_for_the_scene_and_missing_files(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("t,outlet_velocity,blade_velocity\n0,0.1,1\n")
    with pytest.raises(ValueError, match=r"unknown control\(s\) \['blade_velocity'\] for scene 'pile'"):
        load_profile(str(f), scene="pile")
    assert check_scene_controls(load_profile(str(f)).select(["blade_velocity"]), "blade")
    with pytest.raises(FileNotFoundError):
        load_profile(str(tmp_path / "missing.csv"))
    with pytest.raises(ValueError, match="unknown profile"):
        profile_by_name("no-such-profile")


def test_mean_is_exact_for_both_interpolations():
    lin = Profile("l", [0.0, 1.0], {"a": [0.0, 1.0]})
    assert lin.mean(0.0, 1.0)["a"] == pytest.approx(0.5)
    assert lin.mean(0.5, 2.0)["a"] == pytest.approx((0.5 * 0.75 + 1.0 * 1.0) / 1.5)
    step = Profile("s", [0.0, 1.0, 2.0], {"a": [0.0, 1.0, 3.0]}, interp="step")
    assert step.mean(0.5, 1.5)["a"] == pytest.approx(0.5)
    assert constant_profile({"a": 2.0}).mean(3.0, 4.0)["a"] == 2.0


def test_builtin_blade_follows_the_scale_and_heldout_names():
    from granrom.core.scene.spec import load_scene_spec

    p = profile_by_name("blade-standard", scale=0.25)
    assert p.duration == pytest.approx(sum(ph[0] for ph in load_scene_spec("blade", scale=0.25).trajectory_phases()))
    h = profile_by_name("heldout-pile-3-1")
    assert h.meta["seed"] == 3 and h.meta["index"] == 1 and h.names == ["outlet_velocity"]
