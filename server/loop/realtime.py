"""Operating-system help for the 60 Hz loop: real-time scheduling of its thread, locked memory.

Both are opt-in (Settings ``loop_priority`` and ``lock_memory``) and need privileges: root or
``CAP_SYS_NICE`` for a real-time policy, ``CAP_IPC_LOCK`` (or a large enough ``ulimit -l``) for
``mlockall``. Without them the call is refused by the kernel; the service then logs a warning,
keeps running with normal scheduling and says so in ``/status`` (``scheduling``, ``memory_locked``).

- ``SCHED_FIFO`` for the loop thread: Linux schedules threads, not processes, so the policy set
  from inside the loop thread applies to that thread only, and to the threads it creates from then
  on, i.e. numba's OpenMP workers for the loop's parallel kernels (libgomp keeps one team per
  master thread and creates it at that thread's first parallel region). REST, zenoh and every
  other process then wait while a tick computes, instead of taking a core from it. The loop sleeps
  between ticks, and the kernel's real-time throttling (``sched_rt_runtime_us``, 95% by default)
  still bounds what a runaway real-time thread could take.
- ``mlockall(MCL_CURRENT | MCL_FUTURE)``: the process's pages stay in memory, so a tick never waits
  on the page reclaim of a busy machine.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

MCL_CURRENT = 1
MCL_FUTURE = 2


def set_thread_realtime(priority: int) -> str:
    """Give the calling thread ``SCHED_FIFO`` at ``priority`` (1-99; 0 = leave it alone).

    Returns a description for status: ``"fifo:<priority>"`` when granted, ``"other"`` when not
    asked for, ``"other (refused: <reason>)"`` when the kernel refused it. Never raises for a
    refusal (the loop must run either way); raises ValueError for a priority outside 0-99.
    """
    if not 0 <= int(priority) <= 99:
        raise ValueError(f"real-time priority must be 0-99, got {priority}")
    if priority == 0:
        return "other"
    if not hasattr(os, "sched_setscheduler"):
        return "other (refused: no sched_setscheduler on this platform)"
    try:
        # pid 0 = the calling thread (Linux applies scheduling per thread)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except OSError as exc:
        return f"other (refused: {exc.strerror or exc})"
    return f"fifo:{int(priority)}"


def thread_scheduling() -> str:
    """The calling thread's policy and priority, e.g. ``"fifo:10"`` or ``"other"``."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    pol = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "other", getattr(os, "SCHED_FIFO", -1): "fifo", getattr(os, "SCHED_RR", -2): "rr",
             getattr(os, "SCHED_BATCH", -3): "batch", getattr(os, "SCHED_IDLE", -4): "idle"}
    name = names.get(pol, str(pol))
    return f"{name}:{os.sched_getparam(0).sched_priority}" if name in ("fifo", "rr") else name


def lock_memory() -> str:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)`` for the whole process.

    Returns ``"locked"`` or ``"not locked (refused: <reason>)"``; never raises for a refusal.
    """
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        fn = libc.mlockall
    except (OSError, AttributeError) as exc:
        return f"not locked (refused: {exc})"
    fn.argtypes = [ctypes.c_int]
    fn.restype = ctypes.c_int
    if fn(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return f"not locked (refused: {os.strerror(err)})"
    return "locked"
