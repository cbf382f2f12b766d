"""The loop alone (no zenoh): deadlines, lockstep, watchdog, swap at a tick boundary, bad inputs."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from granrom.core import wire
from granrom.core.rom.modelfile import load_model
from granrom.core.rom.predictor import Predictor
from granrom.server.loop import Loop, LoopConfig
from granrom.server.loop.io import MemoryIO, Oversized
from granrom.server.runtimes.predict import PredictRuntime
from granrom.server.loop.stats import Window


def _runtime(path):
    m = load_model(path)
    p = Predictor(m)
    p.warmup()
    return PredictRuntime(m, p)


def test_window_percentiles():
    w = Window(100)
    for i in range(1, 201):
        w.add(i * 1e-3)
    s = w.summary()
    assert s["max"] == pytest.approx(200.0) and s["p50"] == pytest.approx(150.5)
    assert s["max_all"] == pytest.approx(200.0)
    with pytest.raises(ValueError):
        Window(0)


class SlowRuntime:
    """A runtime whose every k-th step takes `slow` seconds (to force overruns)."""

    mode = "test"

    def __init__(self, inner, every=5, slow=0.05):
        self.inner, self.every, self.slow, self.n = inner, every, slow, 0
        self.grid, self.control_names, self.force_names = inner.grid, inner.control_names, inner.force_names

    def step(self, dt, controls, surface):
        self.n += 1
        if self.n % self.every == 0:
            time.sleep(self.slow)
        return self.inner.step(dt, controls, surface)

    def set_predictor(self, p, m):
        self.inner.set_predictor(p, m)

    def reset(self):
        self.inner.reset()

    def warmup(self):
        self.inner.warmup()


def test_overruns_are_skipped_and_counted(model_files):
    rt = SlowRuntime(_runtime(model_files["pile"]), every=5, slow=0.06)
    loop = Loop(LoopConfig(rate_hz=100.0), rt, io=MemoryIO())
    loop.start()
    try:
        deadline = time.monotonic() + 10
        while loop.tick < 25 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        loop.stop()
    st = loop.status()
    slow_ticks = rt.n // 5
    # each 60 ms stall at a 10 ms period misses >= 5 slots; no catch-up burst: ticks stay below
    # elapsed/period
    assert st["missed_deadlines"] >= 5 * slow_ticks
    assert st["work_ms"]["max"] >= 50.0
    assert st["sim_time"] == pytest.approx(loop.tick * 0.01)


def test_lockstep_is_deterministic(model_files):
    outs = []
    for _ in range(2):
        io = MemoryIO()
        loop = Loop(LoopConfig(lockstep=True), _runtime(model_files["pile"]), io=io)
        loop.start()
        try:
            io.feed("in/control", wire.encode_control(1, {"outlet_velocity": 0.25}))
            assert loop.step(4).result(10) == {"tick": 4, "sim_time": pytest.approx(4 / 60)}
        finally:
            loop.stop()
        outs.append([wire.decode_array(p).data.copy() for p in io.of("out/velocity")])
    assert len(outs[0]) == 4
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)
    f = wire.decode_array(io.of("out/velocity")[-1])
    assert f.control_seq == 1 and f.tick == 4 and f.flags & wire.FLAG_LOCKSTEP


def test_step_needs_lockstep(model_files):
    loop = Loop(LoopConfig(), _runtime(model_files["pile"]), io=MemoryIO())
    with pytest.raises(ValueError, match="lockstep"):
        loop.step(1).result(1)


def test_watchdog_zero_and_hold(model_files):
    for action, expect in (("zero", 0.0), ("hold", 0.3)):
        io = MemoryIO()
        loop = Loop(LoopConfig(rate_hz=100, watchdog_s=0.05, watchdog_action=action),
                    _runtime(model_files["pile"]), io=io)
        loop.start()
        try:
            io.feed("in/control", wire.encode_control(1, {"outlet_velocity": 0.3}))
            t0 = time.monotonic()
            while not loop.status()["watchdog"]["active"] and time.monotonic() - t0 < 5:
                time.sleep(0.01)
            time.sleep(0.05)
            st = loop.status()
        finally:
            loop.stop()
        assert st["watchdog"]["active"] and st["watchdog"]["trips"] == 1
        assert loop._current_controls()["outlet_velocity"] == expect
        last = wire.decode_array(io.of("out/velocity")[-1])
        assert last.flags & wire.FLAG_WATCHDOG


def test_swap_reports_tick_and_changes_prediction(model_files):
    io = MemoryIO()
    loop = Loop(LoopConfig(lockstep=True), _runtime(model_files["pile"]), io=io)
    loop.start()
    try:
        io.feed("in/control", wire.encode_control(1, {"outlet_velocity": 0.3}))
        loop.step(3).result(10)
        m2 = load_model(model_files["pile2"])
        p2 = Predictor(m2)
        p2.warmup()
        tick = loop.swap(lambda rt: (rt.set_predictor(p2, m2), rt)[1], {"id": "b"}).result(10)
        assert tick == 4
        loop.step(2).result(10)
    finally:
        loop.stop()
    v = [wire.decode_array(p) for p in io.of("out/velocity")]
    assert [f.tick for f in v] == [1, 2, 3, 4, 5]
    np.testing.assert_array_equal(v[1].data, v[2].data)
    assert not np.array_equal(v[2].data, v[3].data)
    assert loop.status()["model"] == {"id": "b"} and loop.status()["swaps"][-1]["tick"] == 4


def test_swap_failure_changes_nothing(model_files):
    loop = Loop(LoopConfig(lockstep=True), _runtime(model_files["pile"]), io=MemoryIO(), model_info={"id": "a"})
    loop.start()
    try:
        m = load_model(model_files["blade"])
        with pytest.raises(ValueError, match="grid"):
            loop.swap(lambda rt: (rt.set_predictor(Predictor(m), m), rt)[1], {"id": "blade"}).result(10)
        assert loop.status()["model"] == {"id": "a"}
        assert loop.step(1).result(10)["tick"] == 1
    finally:
        loop.stop()


def test_no_model_loop_rejects_inputs():
    io = MemoryIO()
    loop = Loop(LoopConfig(lockstep=True), None, io=io)
    loop.start()
    try:
        io.feed("in/control", wire.encode_control(1, {"x": 1.0}))
        time.sleep(0.05)
        assert loop.step(1).result(10)["tick"] == 0
    finally:
        loop.stop()
    assert loop.status()["inputs"]["rejected"]["control"] == 1
    assert "no model" in loop.status()["inputs"]["last_error"]


def test_start_freezes_the_startup_heap(model_files):
    """Loop.start moves the startup objects out of the collector's reach (no 50-70 ms full
    collections over them while ticking)."""
    import gc

    loop = Loop(LoopConfig(lockstep=True), _runtime(model_files["pile"]), io=MemoryIO())
    gc.unfreeze()
    loop.start()
    try:
        assert gc.get_freeze_count() > 1000
    finally:
        loop.stop()
    assert gc.get_freeze_count() == 0


def test_oversized_inputs_are_rejected_by_length(model_files):
    """A payload over its key's limit is refused with the size in the reason (the bridge passes
    such payloads as Oversized without copying them); a good control still applies after."""
    io = MemoryIO()
    loop = Loop(LoopConfig(lockstep=True), _runtime(model_files["pile"]), io=io)
    loop.start()
    try:
        io.feed("in/control", b"{" + b" " * wire.INPUT_LIMITS["in/control"] + b"}")
        io.feed("in/height_map", Oversized(64 << 20, wire.INPUT_LIMITS["in/height_map"]))
        io.feed("in/control", wire.encode_control(3, {"outlet_velocity": 0.2}))
        loop.step(1).result(10)
    finally:
        loop.stop()
    st = loop.status()["inputs"]
    assert st["rejected"]["control"] == 1 and st["rejected"]["height_map"] == 1
    reasons = [json.loads(p)["reason"] for p in io.of("out/error")]
    assert any("67108864 bytes exceeds" in r for r in reasons)
    assert loop._current_controls()["outlet_velocity"] == 0.2


class FailingRuntime(SlowRuntime):
    """A runtime whose `fail_at`-th step raises (a numerical blow-up) and that counts resets."""

    def __init__(self, inner, fail_at=2):
        super().__init__(inner, every=10**9, slow=0.0)
        self.fail_at, self.resets = fail_at, 0

    def step(self, dt, controls, surface):
        if self.n + 1 == self.fail_at:
            self.n += 1
            raise FloatingPointError("particle 7 moved 0.03 m in one step")
        return super().step(dt, controls, surface)

    def reset(self):
        self.resets += 1
        super().reset()


def test_a_failing_runtime_step_never_stops_the_loop(model_files):
    rt = FailingRuntime(_runtime(model_files["pile"]), fail_at=2)
    io = MemoryIO()
    loop = Loop(LoopConfig(lockstep=True), rt, io=io)
    loop.start()
    try:
        loop.step(3).result(10)
        assert loop.step(2).result(10)["tick"] == loop.tick  # still ticking after the failure
    finally:
        loop.stop()
    st = loop.status()
    assert st["runtime_errors"] == 1 and rt.resets == 1
    errs = [wire.decode_json(p) for p in io.of("out/error")]
    assert any(e["kind"] == "runtime" and "moved 0.03 m" in e["reason"] for e in errs)
    assert loop.tick == 4  # 5 steps asked, the failed one produced no tick


@pytest.mark.parametrize("text", [
    '{"seq": 5, "controls": {"outlet_velocity": ' + "9" * 400 + "}}",
    '{"seq": 5, "controls": {}, "t_sent": ' + "9" * 400 + "}",
    '{"seq": 5, "controls": {"outlet_velocity": -' + "9" * 400 + "}}",
    '{"seq": 5, "controls": {"outlet_velocity": ' + "9" * 3000 + "}}",
])
def test_huge_integer_control_is_rejected_and_the_loop_goes_on(model_files, text):
    """A valid JSON integer beyond float64 (OverflowError in float()) once killed the loop
    thread: it is a rejected control now, and the next good control applies."""
    io = MemoryIO()
    loop = Loop(LoopConfig(lockstep=True), _runtime(model_files["pile"]), io=io)
    loop.start()
    try:
        io.feed("in/control", text.encode())
        assert loop.step(1).result(10)["tick"] == 1
        io.feed("in/control", wire.encode_control(7, {"outlet_velocity": 0.2}))
        assert loop.step(1).result(10)["tick"] == 2
        assert loop.running
    finally:
        loop.stop()
    st = loop.status()
    assert st["inputs"]["rejected"]["control"] == 1
    assert "float64" in st["inputs"]["last_error"] or "JSON" in st["inputs"]["last_error"]
    assert st["inputs"]["controls"]["outlet_velocity"] == 0.2 and st["inputs"]["control_seq"] == 7
    errs = [json.loads(p) for p in io.of("out/error")]
    assert [e["kind"] for e in errs] == ["control"]


def test_a_failing_stage_is_reported_and_the_loop_ticks_on(model_files, monkeypatch):
    """Any exception while handling input or a tick goes to out/error and is counted; the loop
    thread keeps running (real-time mode)."""
    io = MemoryIO()
    loop = Loop(LoopConfig(rate_hz=200.0), _runtime(model_files["pile"]), io=io)
    import granrom.server.loop.loop as loop_mod

    def broken(*a, **k):
        raise RuntimeError("validator bug")

    monkeypatch.setattr(loop_mod, "accept_control", broken)
    calls = {"n": 0}
    real_answer = loop._answer_queries

    def flaky_queries():
        calls["n"] += 1
        if calls["n"] % 3 == 0:
            raise KeyError("query bug")
        real_answer()

    loop._answer_queries = flaky_queries
    loop.start()
    try:
        io.feed("in/control", wire.encode_control(1, {"outlet_velocity": 0.2}))
        t0 = time.monotonic()
        while loop.tick < 30 and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        assert loop.running
    finally:
        loop.stop()
    st = loop.status()
    assert loop.tick >= 30
    assert st["internal_errors"] >= 1 + 30 // 3 - 1
    errs = [json.loads(p) for p in io.of("out/error")]
    assert any(e["kind"] == "control" and "validator bug" in e["reason"] for e in errs)
    assert any(e["kind"] == "internal" and "query bug" in e["reason"] for e in errs)


class _Die(BaseException):
    """Escapes every `except Exception` (stands in for whatever could end a thread)."""


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_dead_loop_thread_is_seen_and_revived(model_files):
    loop = Loop(LoopConfig(rate_hz=100.0), _runtime(model_files["pile"]), io=MemoryIO())
    real = loop._run_realtime
    state = {"first": True}

    def dies_once():
        if state["first"]:
            state["first"] = False
            raise _Die()
        real()

    loop._run_realtime = dies_once
    loop.start()
    try:
        t0 = time.monotonic()
        while not loop.dead and time.monotonic() - t0 < 5:
            time.sleep(0.01)
        assert loop.dead and not loop.ticking
        assert loop.revive() and not loop.revive()
        t0 = time.monotonic()
        while loop.tick < 5 and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        assert loop.ticking and loop.tick >= 5
    finally:
        loop.stop()
    assert loop.status()["loop_restarts"] == 1 and not loop.dead
