"""The whole service in-process: REST + zenoh + loop, lockstep and real time."""
from __future__ import annotations

import json

import numpy as np
import pytest

from granrom.core import wire
from granrom.server.testing import ServiceHarness


def _envelope_mid(h):
    lo, hi = h.client.get("/models").json()[0]["envelope"]["outlet_velocity"]
    return 0.5 * (lo + hi), lo, hi


def test_health_status_and_outputs_lockstep(lockstep):
    h = lockstep
    assert h.client.get("/health/live").json() == {"live": True}
    assert h.client.get("/health/ready").json()["ready"] is True
    mid, _, _ = _envelope_mid(h)
    h.zc.send_control({"outlet_velocity": mid}, seq=7)
    h.drain()
    assert h.step(2) == {"tick": 2, "sim_time": pytest.approx(2 / 60)}
    g = h.service.loop.runtime.grid
    v = h.zc.wait_for("velocity", lambda f: f.tick == 2, history=True)
    assert v.data.shape == (*g.shape, 3) and v.data.dtype == np.float32
    assert v.control_seq == 7 and v.spacing == pytest.approx(tuple(g.voxel_size))
    d = h.zc.wait_for("density", lambda f: f.tick == 2, history=True)
    assert d.data.shape == g.shape and set(np.unique(d.data)) <= {0.0, np.float32(h.settings.bulk_density)}
    s = h.zc.wait_for("surface", lambda f: f.tick == 2, history=True)
    assert s.data.shape == g.shape[:2]
    st = h.client.get("/status").json()
    for k in ("scene", "model", "tick", "sim_time", "real_time_factor", "work_ms", "lateness_ms",
              "missed_deadlines", "inputs", "particles"):
        assert k in st
    assert st["tick"] == 2 and st["inputs"]["control_seq"] == 7 and st["model"]["sha256"]
    m = h.client.get("/metrics")
    assert m.status_code == 200 and "granrom_ticks_total 2.0" in m.text
    assert 'granrom_tick_work_ms{stat="p99"}' in m.text


def test_zenoh_step_and_status_queries(lockstep):
    h = lockstep
    (ok, body), = h.zc.query("q/step", wire.encode_json({"n": 3}))
    assert ok and json.loads(body)["tick"] == 3
    (ok, body), = h.zc.query("q/status")
    assert ok and json.loads(body)["tick"] == 3
    (ok, body), = h.zc.query("q/step", b'{"n": -1}')
    assert not ok and "step count" in json.loads(body)["error"]
    st = h.zc.wait_for("status", lambda o: o.data["tick"] == 3, history=True).data
    assert st["lockstep"] is True


def test_sensor_height_map_changes_occupancy(lockstep):
    h = lockstep
    g = h.service.loop.runtime.grid
    h.step(1)
    d0 = h.zc.wait_for("density", lambda f: f.tick == 1, history=True).data
    # a map covering the grid with a surface at 90% of its height
    z = g.origin[2] + 0.9 * g.extent[2]
    hm = np.full((20, 10), z, np.float32)
    origin = (g.origin[0] - 1.0, g.origin[1] - 1.0, 0.0)
    spacing = ((g.extent[0] + 2) / 20, (g.extent[1] + 2) / 10, 0.0)
    h.zc.publish("in/height_map", wire.encode_array(hm, origin=origin, spacing=spacing))
    h.drain()
    h.step(1)
    f = h.zc.wait_for("density", lambda f: f.tick == 2, history=True)
    assert f.flags & wire.FLAG_SENSOR_SURFACE
    assert np.count_nonzero(f.data) > np.count_nonzero(d0)
    s = h.zc.wait_for("surface", lambda f: f.tick == 2, history=True).data
    np.testing.assert_allclose(s, z, rtol=1e-6)


BAD_INPUTS = [
    ("in/control", b"not json", "control", "JSON"),
    ("in/control", b'{"seq": 2, "controls": {"outlet_velocity": NaN}}', "control", "non-finite"),
    ("in/control", b'{"seq": 2, "controls": {"outlet_velocity": Infinity}}', "control", "non-finite"),
    ("in/control", b'{"seq": 2, "controls": {"warp_drive": 1}}', "control", "unknown control"),
    ("in/control", b'{"seq": 2, "controls": {"outlet_velocity": 1e6}}', "control", "outside the allowed range"),
    ("in/control", b'{"seq": 2, "controls": {"outlet_velocity": -1e6}}', "control", "outside the allowed range"),
    ("in/height_map", b"GRNM", "height_map", "shorter"),
    ("in/height_map", b"XXXX" + wire.encode_array(np.zeros((4, 4), np.float32))[4:], "height_map", "magic"),
    ("in/height_map", wire.encode_array(np.zeros((4, 4), np.float64)), "height_map", "dtype"),
    ("in/height_map", wire.encode_array(np.zeros((4, 4, 2), np.float32)), "height_map", "ndim"),
    ("in/height_map", wire.encode_array(np.zeros((4, 4), np.float32))[:-3], "height_map", "data bytes"),
    ("in/height_map", wire.encode_array(np.full((4, 4), np.nan, np.float32), spacing=(50, 50, 0),
                                        origin=(-100, -100, 0)), "height_map", "non-finite"),
    ("in/height_map", wire.encode_array(np.zeros((4, 4), np.float32), spacing=(0.01, 0.01, 0)), "height_map",
     "covers"),
    ("in/height_map", wire.encode_array(np.zeros((4, 4), np.float32), spacing=(0, 0, 0)), "height_map",
     "spacing"),
    ("in/bogus", b"hello", "other", "unknown input key"),
]


def test_every_bad_input_is_rejected_and_last_good_kept(lockstep):
    h = lockstep
    mid, _, _ = _envelope_mid(h)
    h.zc.send_control({"outlet_velocity": mid}, seq=1)
    h.drain()
    h.step(1)
    good = h.zc.wait_for("velocity", lambda f: f.tick == 1, history=True).data.copy()
    for i, (key, payload, kind, reason) in enumerate(BAD_INPUTS):
        h.zc.publish(key, payload)
        err = h.zc.wait_for("error", lambda o: o.data["count"] >= 1 and reason in o.data["reason"]
                            and o.data["key"] == key, history=True).data
        assert err["kind"] == kind
        h.zc.clear_history()
    h.step(1)
    st = h.client.get("/status").json()
    rej = st["inputs"]["rejected"]
    assert rej["control"] == sum(k == "control" for _, _, k, _ in BAD_INPUTS)
    assert rej["height_map"] == sum(k == "height_map" for _, _, k, _ in BAD_INPUTS)
    assert rej["other"] == 1
    assert st["inputs"]["controls"]["outlet_velocity"] == mid and st["inputs"]["control_seq"] == 1
    after = h.zc.wait_for("velocity", lambda f: f.tick == 2, history=True)
    assert not after.flags & wire.FLAG_SENSOR_SURFACE
    np.testing.assert_array_equal(after.data, good)
    assert st["tick"] == 2


def test_out_of_range_clamped_when_configured(tmp_path, model_files):
    with ServiceHarness(tmp_path, lockstep=True, model=model_files["pile"], out_of_range="clamp",
                        control_limits={"outlet_velocity": (0.0, 1.0)}) as h:
        h.zc.send_control({"outlet_velocity": 9.0}, seq=3)
        h.drain()
        h.step(1)
        st = h.client.get("/status").json()
        assert st["inputs"]["controls"]["outlet_velocity"] == 1.0
        assert st["inputs"]["clamped"] == 1 and st["inputs"]["rejected"]["control"] == 0


def test_realtime_ticks_and_model_swap_while_ticking(realtime, model_files):
    h = realtime
    h.wait_until(lambda: h.client.get("/status").json()["tick"] > 10)
    r = h.client.post("/models", files={"file": ("b.h5", model_files["pile2"].read_bytes())},
                      data={"name": "pile", "version": "v2"})
    assert r.status_code == 201, r.text
    tick_before = h.client.get("/status").json()["tick"]
    r = h.client.post("/models/pile/v2/activate")
    assert r.status_code == 200, r.text
    t_swap = r.json()["active_from_tick"]
    assert t_swap > tick_before
    st = h.client.get("/status").json()
    assert st["model"]["id"] == "pile/v2" and st["swaps"][-1]["tick"] == t_swap
    h.wait_until(lambda: h.client.get("/status").json()["tick"] > t_swap + 5)
    frames = h.zc.history("velocity")
    ticks = [f.tick for f in frames]
    assert ticks == sorted(ticks) and any(t >= t_swap for t in ticks)
    st = h.client.get("/status").json()
    assert st["real_time_factor"] is not None and st["real_time_factor"] > 0
    assert st["lateness_ms"]["max"] >= 0.0
    # the registry remembers the active model
    assert [m["id"] for m in h.client.get("/models").json() if m["active"]] == ["pile/v2"]


def test_realtime_control_roundtrip_and_watchdog(realtime):
    h = realtime
    mid, _, _ = _envelope_mid(h)
    h.zc.send_control({"outlet_velocity": mid}, seq=42)
    f = h.zc.wait_for("velocity", lambda f: f.control_seq == 42, history=True)
    assert not f.flags & wire.FLAG_WATCHDOG
    # no more controls: after watchdog_s the outputs carry the watchdog flag
    f = h.zc.wait_for("velocity", lambda f: f.flags & wire.FLAG_WATCHDOG, history=True)
    assert h.client.get("/status").json()["watchdog"]["trips"] >= 1


def test_pause_resume_reset(lockstep):
    h = lockstep
    h.step(3)
    assert h.client.post("/scene/pause").json()["paused"] is True
    h.step(2)
    assert h.client.get("/status").json()["tick"] == 3
    h.client.post("/scene/resume")
    h.step(1)
    assert h.client.get("/status").json()["tick"] == 4
    assert h.client.post("/scene/reset").json() == {"reset_after_tick": 4}
    st = h.client.get("/status").json()
    assert st["tick"] == 0 and st["sim_time"] == 0.0


def test_mode_switch(lockstep):
    h = lockstep
    assert h.client.post("/scene/mode", json={"mode": "predict"}).status_code == 200
    assert h.client.post("/scene/mode", json={"mode": "warp"}).status_code == 422


def test_step_refused_in_realtime(realtime):
    r = realtime.client.post("/scene/step", json={"n": 1})
    assert r.status_code == 409 and "lockstep" in r.json()["detail"]


def test_blade_force_published(tmp_path, model_files):
    with ServiceHarness(tmp_path, lockstep=True, scene="blade", model=model_files["blade"]) as h:
        names = h.service.loop.runtime.control_names
        h.zc.send_control({names[0]: 0.5}, seq=5)
        h.drain()
        h.step(2)
        f = h.zc.wait_for("blade_force", lambda f: f.tick == 2, history=True)
        assert f.data.shape == (len(h.service.loop.runtime.force_names),) and np.isfinite(f.data).all()
        assert f.control_seq == 5
        assert h.client.get("/status").json()["scene"] == "blade"
        # a pile model is refused by the blade service
        r = h.client.post("/models", files={"file": ("p.h5", model_files["pile"].read_bytes())},
                          data={"version": "x"})
        assert r.status_code == 422 and "scene" in r.json()["detail"]


def test_flood_on_other_keys_keeps_latest_control(lockstep):
    h = lockstep
    mid, _, _ = _envelope_mid(h)
    # blocking publishers: the whole flood and the control reach the service (none is dropped at
    # the sender), so what is tested is the service's per-key latest-value rings
    for i in range(200):
        h.zc.publish("in/bogus", b"x", block=True)
        h.zc.publish("in/height_map", b"bad", block=True)
    h.zc.publish("in/control", wire.encode_control(9, {"outlet_velocity": mid}), block=True)
    h.drain(0.2)
    h.step(1)
    st = h.client.get("/status").json()
    assert st["inputs"]["control_seq"] == 9 and st["inputs"]["rejected"]["control"] == 0
    assert st["inputs"]["rejected"]["other"] >= 1 and st["inputs"]["rejected"]["height_map"] >= 1
    assert h.zc.wait_for("velocity", lambda f: f.tick == 1, history=True).control_seq == 9


def test_400_digit_control_over_zenoh_keeps_the_loop(realtime):
    """The control that once ended the loop thread: rejected on out/error, outputs go on."""
    h = realtime
    h.zc.publish("in/control", ('{"seq": 9, "controls": {"outlet_velocity": ' + "9" * 400 + "}}").encode())
    err = h.zc.wait_for("error", lambda o: o.data["kind"] == "control" and "float64" in o.data["reason"],
                        history=True).data
    assert err["key"] == "in/control"
    tick = h.client.get("/status").json()["tick"]
    h.wait_until(lambda: h.client.get("/status").json()["tick"] > tick + 5)
    assert h.client.get("/health/live").status_code == 200


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_dead_loop_fails_liveness_and_is_restarted(realtime):
    h = realtime
    loop = h.service.loop

    class Die(BaseException):
        pass

    real = loop._tick
    state = {"armed": True}

    def tick_once_deadly(*a):
        if state["armed"]:
            state["armed"] = False
            raise Die()
        real(*a)

    h.service._supervisor_stop.set()  # hold the supervisor so the dead state can be seen
    h.service._supervisor.join(2.0)
    loop._tick = tick_once_deadly
    h.wait_until(lambda: loop.dead)
    r = h.client.get("/health/live")
    assert r.status_code == 503 and r.json()["live"] is False
    h.service._supervisor_stop.clear()
    import threading
    h.service._supervisor = threading.Thread(target=h.service._supervise, args=(0.05,), daemon=True)
    h.service._supervisor.start()
    h.wait_until(lambda: h.client.get("/health/live").status_code == 200)
    tick = loop.tick
    h.wait_until(lambda: loop.tick > tick + 3)
    assert h.client.get("/status").json()["loop_restarts"] == 1


def test_wildcard_flood_cannot_evict_controls(lockstep):
    """A put on ``in/*`` or ``in/**`` matches every input subscription; each sample is sorted
    by its exact key, so a flood there lands with the unknown keys and the control stays."""
    h = lockstep
    mid, _, _ = _envelope_mid(h)
    h.zc.publish("in/control", wire.encode_control(9, {"outlet_velocity": mid}), block=True)
    for i in range(300):
        h.zc.publish("in/*", b"x", block=True)
        h.zc.publish("in/**", b"y", block=True)
    h.drain(0.3)
    h.step(1)
    st = h.client.get("/status").json()
    assert st["inputs"]["control_seq"] == 9 and st["inputs"]["rejected"]["control"] == 0
    assert st["inputs"]["rejected"]["height_map"] == 0
    assert st["inputs"]["rejected"]["other"] >= 1
    assert h.zc.wait_for("velocity", lambda f: f.tick == 1, history=True).control_seq == 9


def test_every_control_has_limits(tmp_path, model_files):
    """Issue 16.8: emitter_rate 1e9 (and emitter_x 1e6) were accepted and dropped the loop to
    7 Hz; every control of the scene has hard limits now: rejected by default, clamped with
    out_of_range=clamp, and clamped again by the runtime."""
    from granrom.server.testing import ServiceHarness

    with ServiceHarness(tmp_path, lockstep=True, model=model_files["pile"], mode="reduced") as h:
        _check_limits(h)


def _check_limits(h):
    rt = h.service.loop.runtime
    lim = rt.control_limits
    assert set(lim) == set(rt.control_names)
    assert all(np.isfinite(a) and np.isfinite(b) for a, b in lim.values())
    for k, v in (("emitter_rate", 1e9), ("emitter_x", 1e6), ("outlet_velocity", 50.0)):
        seq = {"emitter_rate": 11, "emitter_x": 12, "outlet_velocity": 13}[k]
        h.zc.publish("in/control", wire.encode_control(seq, {k: v}), block=True)
        h.drain(0.1)
        h.step(1)
        err = h.zc.wait_for("error", lambda o, k=k: o.data["kind"] == "control" and k in o.data["reason"],
                            timeout=60.0, history=True).data
        assert "outside the allowed range" in err["reason"]
    st = h.client.get("/status").json()
    assert st["inputs"]["controls"]["emitter_rate"] == 0.0 and st["inputs"]["controls"]["emitter_x"] == 0.0
    # whatever reaches the runtime is clamped into the limits
    assert rt._clamp("emitter_rate", 1e9) == lim["emitter_rate"][1]
    assert rt._clamp("emitter_x", -1e6) == lim["emitter_x"][0]
    assert rt._clamp("outlet_velocity", float("nan")) == 0.0


def test_out_of_range_controls_clamped_to_limits(tmp_path, model_files):
    from granrom.server.testing import ServiceHarness

    with ServiceHarness(tmp_path, lockstep=True, model=model_files["pile"], out_of_range="clamp",
                        mode="reduced") as h:
        h.zc.publish("in/control", wire.encode_control(5, {"emitter_rate": 1e9, "emitter_x": 1e6}), block=True)
        h.drain(0.1)
        h.step(2)
        st = h.client.get("/status").json()
        rt = h.service.loop.runtime
        # the loop clamps into what it accepts, the runtime into the hard limits
        assert st["inputs"]["controls"]["emitter_rate"] == rt.input_limits["emitter_rate"][1]
        assert st["inputs"]["controls"]["emitter_x"] == rt.input_limits["emitter_x"][1]
        assert st["inputs"]["clamped"] >= 1
        full = rt._full_controls(st["inputs"]["controls"])
        assert full["emitter_rate"] == rt.control_limits["emitter_rate"][1]
        assert full["emitter_x"] == rt.control_limits["emitter_x"][1]
