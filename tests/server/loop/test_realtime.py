"""Real-time scheduling of the loop thread and locked memory (server/realtime.py).

Whether the kernel grants SCHED_FIFO or mlockall depends on the privileges of the test process;
either way the answer must be a clear description, never an exception, and must agree with what
the kernel reports for the thread afterwards.
"""
from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from granrom.core.rom.modelfile import load_model
from granrom.core.rom.predictor import Predictor
from granrom.server.loop import realtime
from granrom.server.loop import Loop, LoopConfig
from granrom.server.loop.io import MemoryIO
from granrom.server.runtimes.predict import PredictRuntime


def _in_thread(fn):
    out = {}
    t = threading.Thread(target=lambda: out.update(r=fn()))
    t.start()
    t.join()
    return out["r"]


def test_priority_zero_leaves_scheduling_alone():
    assert _in_thread(lambda: (realtime.set_thread_realtime(0), realtime.thread_scheduling())) == ("other", "other")


@pytest.mark.parametrize("bad", [-1, 100])
def test_priority_out_of_range_is_an_error(bad):
    with pytest.raises(ValueError, match="0-99"):
        realtime.set_thread_realtime(bad)
    with pytest.raises(ValueError, match="priority"):
        LoopConfig(priority=bad)


def test_fifo_is_granted_to_the_calling_thread_only_or_refused_with_a_reason():
    got, seen = _in_thread(lambda: (realtime.set_thread_realtime(7), realtime.thread_scheduling()))
    if got.startswith("fifo"):
        assert got == seen == "fifo:7"
    else:
        assert got.startswith("other (refused: ") and seen == "other"
    assert realtime.thread_scheduling() == "other"  # this thread was not touched


def test_loop_status_reports_the_loop_threads_scheduling(model_files):
    m = load_model(model_files["pile"])
    p = Predictor(m)
    p.warmup()
    loop = Loop(LoopConfig(rate_hz=200.0, priority=3), PredictRuntime(m, p), io=MemoryIO())
    loop.start()
    try:
        deadline = time.time() + 5
        while loop.tick < 3 and time.time() < deadline:
            time.sleep(0.01)
        st = loop.status()["scheduling"]
    finally:
        loop.stop()
    assert st == "fifo:3" or st.startswith("other (refused: ")
    assert loop.tick >= 3  # it ticks either way


def test_lock_memory_answers_locked_or_why_not():
    # in a child process: MCL_FUTURE would pin every later page of the test process
    code = "from granrom.server.loop.realtime import lock_memory; print(lock_memory())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    ans = out.stdout.strip()
    assert ans == "locked" or ans.startswith("not locked (refused: ")
