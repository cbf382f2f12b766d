"""`granrom client drive` and `granrom client plot` as subprocesses against `granrom serve`."""
from __future__ import annotations

import json

import numpy as np
import pytest

from granrom.clients.recorder import read_recording

from .conftest import run_cli


def test_drive_lockstep_records_and_is_deterministic(pile_lockstep, tmp_path):
    recs = []
    for k in range(2):
        pile_lockstep.reset()
        out = tmp_path / f"rec{k}.h5"
        r = run_cli("client", "drive", "pile", "--lockstep", "--duration", "1.0", "--out", str(out),
                    "--json", str(tmp_path / f"s{k}.json"), *pile_lockstep.cli_conn())
        assert r.returncode == 0, r.stderr
        assert "ticks received" in r.stdout and "latency p50 / p99" in r.stdout
        s = json.loads((tmp_path / f"s{k}.json").read_text())
        assert s["controls_sent"] == 60 and s["ticks_received"] == 60 and s["gaps"] == 0
        assert s["first_tick"] == 1 and s["last_tick"] == 60
        assert s["ignored_columns"] == ["emitter_rate", "emitter_x"]   # the model's only control is j
        assert s["latency_ms"]["n"] == 60 and s["errors"] == 0
        recs.append(read_recording(out))
    a, b = recs
    v = a["outputs"]["velocity"]
    assert v["data"].shape[0] == 60 and v["data"].shape[-1] == 3
    np.testing.assert_array_equal(v["tick"], np.arange(1, 61))
    np.testing.assert_array_equal(v["control_seq"], a["controls"]["seq"])     # each tick applied its own control
    np.testing.assert_array_equal(v["data"], b["outputs"]["velocity"]["data"])  # lockstep is deterministic
    np.testing.assert_allclose(a["controls"]["t_profile"], np.arange(60) / 60.0)
    assert set(a["controls"]["values"]) == {"outlet_velocity"}
    assert a["summary"]["ticks_received"] == 60


def test_drive_csv_profile_changes_the_field(pile_lockstep, tmp_path):
    csv = tmp_path / "p.csv"
    csv.write_text("t,outlet_velocity\n0,0.0\n0.25,0.0\n0.26,0.4\n0.5,0.4\n")
    pile_lockstep.reset()
    out = tmp_path / "csv.h5"
    r = run_cli("client", "drive", "pile", "--lockstep", "--profile", str(csv), "--interp", "previous",
                "--out", str(out), *pile_lockstep.cli_conn())
    assert r.returncode == 0, r.stderr
    rec = read_recording(out)
    j = rec["controls"]["values"]["outlet_velocity"]
    assert len(j) == 30 and j[0] == 0.0 and j[-1] == pytest.approx(0.4)
    v = rec["outputs"]["velocity"]["data"]
    assert not np.allclose(v[0], v[-1])


def test_drive_real_time(pile_realtime, tmp_path):
    r = run_cli("client", "drive", "pile", "--duration", "1.5", "--json", str(tmp_path / "s.json"),
                *pile_realtime.cli_conn())
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["mode"] == "real time"
    assert 60 <= s["controls_sent"] <= 92
    assert s["ticks_received"] >= 60
    assert s["latency_ms"]["n"] >= 30 and s["latency_ms"]["p99_ms"] < 1000
    print("real-time drive summary:", json.dumps({k: s[k] for k in ("ticks_received", "gaps", "latency_ms")}))


def test_drive_mode_mismatch_and_bad_profile(pile_realtime, tmp_path):
    r = run_cli("client", "drive", "pile", "--lockstep", "--duration", "0.1", *pile_realtime.cli_conn())
    assert r.returncode == 1 and "runs in real time" in r.stderr
    r = run_cli("client", "drive", "pile", "--profile", "nope", *pile_realtime.cli_conn())
    assert r.returncode == 2 and "unknown profile" in r.stderr


def test_drive_blade_standard_and_plot(blade_lockstep, tmp_path):
    out = tmp_path / "blade.h5"
    r = run_cli("client", "drive", "blade", "--lockstep", "--duration", "2.0", "--out", str(out),
                *blade_lockstep.cli_conn())
    assert r.returncode == 0, r.stderr
    rec = read_recording(out)
    f = rec["outputs"]["blade_force"]
    assert f["data"].shape == (120, 3) and np.isfinite(f["data"]).all()
    assert "blade_vertical_velocity" in rec["summary"]["ignored_columns"]
    assert rec["controls"]["values"]["blade_velocity"][0] == pytest.approx(1.0)   # lowering while moving
    r = run_cli("client", "plot", str(out), "--out-dir", str(tmp_path / "png"), "--every", "40")
    assert r.returncode == 0, r.stderr
    pngs = sorted((tmp_path / "png").glob("frame_*.png"))
    assert len(pngs) == 3
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000 for p in pngs)


def test_plot_rejects_non_recordings(tmp_path):
    import h5py

    bad = tmp_path / "x.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["format"] = "other"
    r = run_cli("client", "plot", str(bad))
    assert r.returncode == 1 and "not a granrom recording" in r.stderr
