"""The Python client against a real `granrom serve` subprocess."""
from __future__ import annotations

import numpy as np
import pytest

from granrom.clients.config import ConnectionConfig
from granrom.clients.session import ClientError, GranromClient, LatencyTracker
from granrom.core import wire


def test_connection_config_validation():
    with pytest.raises(ValueError, match="mode"):
        ConnectionConfig(mode="warp")
    with pytest.raises(ValueError, match="needs at least one"):
        ConnectionConfig(mode="client", connect=[])
    with pytest.raises(ValueError, match="endpoint"):
        ConnectionConfig(connect=["127.0.0.1:7447"])
    with pytest.raises(ValueError, match="instance"):
        ConnectionConfig(instance="a/b")


def test_latency_tracker_matches_first_echo():
    t = LatencyTracker()
    t.sent(1, 10.0)
    t.sent(2, 10.5)
    assert t.echoed(1, 10.02) == pytest.approx(0.02)
    assert t.echoed(1, 10.04) is None           # later frames echoing the same seq do not count
    assert t.echoed(2, 10.6) == pytest.approx(0.1)
    s = t.summary()
    assert s["n"] == 2 and s["max_ms"] == pytest.approx(100.0)


def test_lockstep_controls_steps_and_outputs(pile_lockstep):
    with GranromClient(pile_lockstep.conn(), realtime=False) as c:
        c.wait_alive()
        st = c.status()
        assert st["lockstep"] is True
        tick0 = st["tick"]
        seqs = []
        for k in range(5):
            seqs.append(c.send_control({"outlet_velocity": 0.05 * (k + 1)}))
            r = c.step(1)
            assert r["tick"] == tick0 + k + 1
            v = c.latest("velocity")
            assert v.tick == r["tick"] and v.control_seq == seqs[-1]
            assert v.flags & wire.FLAG_LOCKSTEP
        assert seqs == [1, 2, 3, 4, 5]
        v, d, s = c.latest("velocity"), c.latest("density"), c.latest("surface")
        nx, ny, nz, three = v.data.shape
        assert three == 3 and v.data.dtype == np.float32
        assert d.data.shape == (nx, ny, nz) and s.data.shape == (nx, ny)
        assert v.sim_time == pytest.approx(r["sim_time"])
        assert min(v.spacing) > 0
        lat = c.latency_summary()
        assert lat["n"] == 5 and lat["p50_ms"] > 0
        # different controls give different fields (the model depends on the outlet velocity)
        c.send_control({"outlet_velocity": 0.0})
        c.step(1)
        v0 = c.latest("velocity").data.copy()
        c.send_control({"outlet_velocity": 0.3})
        c.step(1)
        assert not np.allclose(v0, c.latest("velocity").data)


def test_bad_control_is_reported_on_out_error(pile_lockstep):
    with GranromClient(pile_lockstep.conn(), realtime=False) as c:
        c.wait_alive()
        c.send_control({"no_such_control": 1.0})
        c.step(1)
        e = c.wait_for("error", timeout=5.0)
        assert "no_such_control" in e.data["reason"]


def test_height_map_drives_the_surface(pile_lockstep):
    with GranromClient(pile_lockstep.conn(), realtime=False) as c:
        c.wait_alive()
        t1 = c.step(1)["tick"]
        # step() waits for the velocity of its tick; the surface and density follow it
        s = c.wait_for("surface", lambda o: o.tick >= t1, 10.0)
        nx, ny = s.data.shape
        z0, dz = s.origin[2], s.spacing[2]
        h = np.full((nx, ny), z0 + 2.0 * dz, dtype=np.float32)   # two voxels deep, on a face
        c.send_height_map(h, s.origin, s.spacing)
        t2 = c.step(1)["tick"]
        out = c.wait_for("surface", lambda o: o.tick >= t2, 10.0)
        assert out.flags & wire.FLAG_SENSOR_SURFACE
        np.testing.assert_allclose(out.data, h)
        dens = c.wait_for("density", lambda o: o.tick >= t2, 10.0).data
        assert (dens[:, :, :2] > 0).all() and (dens[:, :, 2:] == 0).all()
        with pytest.raises(ValueError, match="2D"):
            c.send_height_map(np.zeros(3), s.origin, s.spacing)


def test_step_refused_in_real_time(pile_realtime):
    with GranromClient(pile_realtime.conn()) as c:
        c.wait_alive()
        with pytest.raises(ClientError, match="lockstep"):
            c.step(1)
        o = c.wait_for("velocity", timeout=5.0)
        assert not o.flags & wire.FLAG_LOCKSTEP


def test_real_time_latency_from_echoed_seq(pile_realtime):
    import time

    with GranromClient(pile_realtime.conn()) as c:
        c.wait_alive()
        for _ in range(20):
            c.send_control({"outlet_velocity": 0.2})
            time.sleep(1 / 30)
        time.sleep(0.2)
        lat = c.latency_summary()
        # every control is applied within a few ticks; the first output echoing it gives the latency
        assert lat["n"] >= 10
        assert 0 < lat["p50_ms"] < 500
        ticks = [o.tick for o in c.poll() if o.key == "velocity"]
        assert len(ticks) >= 20 and ticks == sorted(ticks)


def test_no_service_gives_a_clear_error(tmp_path):
    from granrom.server.testing import free_port

    with GranromClient(ConnectionConfig(connect=[f"tcp/127.0.0.1:{free_port()}"])) as c:
        with pytest.raises(ClientError, match="no granrom service"):
            c.wait_alive(timeout=1.0)
        with pytest.raises(ClientError, match="no reply"):
            c.status(timeout=1.0)
