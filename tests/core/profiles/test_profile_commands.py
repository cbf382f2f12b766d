"""``--profile`` on the command line: ``granrom simulate`` plays a profile file, ``granrom
profiles show --out`` exports one that ``--profile`` reads back, and ``client drive`` uses the
same loader."""
from __future__ import annotations

import argparse

import pytest

from granrom.core.profiles import read_profile


def _sim_args(**kw):
    base = dict(scene="pile", spec=None, scale=0.25, duration=None, out=None, snapshot_every=0.1, seed=0,
                control=[], initial="empty", depth=None, json=None, no_progress=True, profile=None, interp=None)
    base.update(kw)
    return argparse.Namespace(**base)


def test_simulate_pile_plays_the_profile(tmp_path):
    from granrom.core.scene.commands import run_simulate

    f = tmp_path / "fill.csv"
    f.write_text("# interp: step\nt,emitter_rate,outlet_velocity\n0,0,0\n0.04,200,0\n0.06,200,0.1\n0.1,200,0.1\n")
    s = run_simulate(_sim_args(profile=str(f)))
    assert s["duration_s"] == pytest.approx(0.1) and s["profile"] == str(f)
    assert s["particles_end"] > 0                                  # the emitter ran (from 0.04 s)
    assert s["controls"]["outlet_velocity"] == pytest.approx(0.1)  # the last knot's value was set


def test_simulate_refuses_bad_profiles(tmp_path):
    from granrom.core.scene.commands import run_simulate

    f = tmp_path / "p.csv"
    f.write_text("t,blade_velocity\n0,1\n")
    with pytest.raises(ValueError, match="for scene 'pile'"):
        run_simulate(_sim_args(profile=str(f)))
    with pytest.raises(ValueError, match="drop --control"):
        run_simulate(_sim_args(scene="blade", profile=str(f), control=["blade_velocity=1"]))


def test_profiles_show_exports_what_profile_reads(tmp_path, capsys):
    from granrom.core.cli import main

    out = tmp_path / "h.csv"
    assert main(["profiles", "show", "heldout-blade-0-3", "--out", str(out)]) == 0
    p = read_profile(out)
    assert p.interp == "previous" and p.names == ["blade_velocity", "blade_vertical_velocity"]
    assert p.meta["kind"] == "two-speed"
    assert main(["profiles", "list"]) == 0
    assert "pile-fill-discharge" in capsys.readouterr().out
    assert main(["profiles", "show", str(tmp_path / "missing.json")]) == 2


def test_client_drive_uses_the_same_loader():
    import granrom.clients.profiles as cp
    import granrom.core.profiles as core

    assert cp.load_profile is core.load_profile and cp.Profile is core.Profile
