"""``granrom bench stalls``: can this machine hold a 60 Hz loop? (a cyclictest for granrom)

The probe runs a fixed amount of numeric work (a numba ``nogil`` kernel calibrated to
``work_ms`` on this machine) at ``rate_hz`` with absolute deadlines, in a thread at the
service's real-time priority, for ``seconds``. For every tick it records the wall time of the
work, the thread's own CPU time (``time.thread_time``), the thread's page faults and context
switches (``getrusage(RUSAGE_THREAD)``) and the machine's steal time (``/proc/stat``). Because the
work is the same every tick, a slow tick is the platform's doing, and its record says which kind:

- ``preempted``: an involuntary context switch (another thread or process took the CPU);
- ``faulting``: major page faults, or many minor ones (memory was reclaimed or is being mapped);
- ``steal``: the hypervisor reported steal time on some CPU during the tick;
- ``blocked``: the wall time is well above the CPU time with none of the above (the thread was
  off the CPU, e.g. waiting for a page, an interrupt storm, or a slow wake-up);
- ``cpu_slow``: the CPU time itself is well above the usual with none of the above: the same
  instructions ran slower (on a VM, host-side contention that the guest does not see as steal).

A slow tick is one whose work took more than ``slow_factor`` times the median. The result, JSON:
``{"ticks", "missed", "slow", "by_cause": {...}, "work_ms": {p50, p99, max}, "cpu_ms": {...},
"slow_ticks": [{t, wall_ms, cpu_ms, cause, ...}], "scheduling", "steal_s"}``.
The service's real tick at 1e5 particles varies with the flow; this probe isolates the machine.
"""
from __future__ import annotations

import os
import resource
import threading
import time

import numpy as np

from granrom.server.bench.kernels import spin


def _steal_ticks() -> int:
    """Sum of the steal column over all CPUs in /proc/stat (USER_HZ ticks), or -1 if unknown."""
    try:
        with open("/proc/stat") as fh:
            parts = fh.readline().split()
        return int(parts[8]) if parts[0] == "cpu" and len(parts) > 8 else -1
    except (OSError, ValueError):
        return -1


def calibrate(work_ms: float, repeats: int = 5) -> int:
    """Iterations of :func:`spin` that take about ``work_ms`` on this machine (fastest of repeats)."""
    if not work_ms > 0:
        raise ValueError(f"work_ms must be > 0, got {work_ms}")
    spin(1000)  # compile
    n = 100_000
    while True:
        best = min(_timed(n) for _ in range(repeats))
        if best > 2e-3 or n > 1 << 34:
            break
        n *= 4
    return max(1, int(n * (work_ms * 1e-3) / best))


def _timed(n: int) -> float:
    t = time.perf_counter()
    spin(n)
    return time.perf_counter() - t


def classify(wall: float, cpu: float, cpu_median: float, minflt: int, majflt: int, nivcsw: int,
             steal: int, factor: float = 1.5) -> str:
    """The cause of one slow tick (see the module docstring); times in s."""
    if nivcsw > 0:
        return "preempted"
    if majflt > 0 or minflt > 64:
        return "faulting"
    if steal > 0:
        return "steal"
    if wall > factor * cpu:
        return "blocked"
    if cpu > factor * cpu_median:
        return "cpu_slow"
    return "other"


def run(seconds: float = 60.0, rate_hz: float = 60.0, work_ms: float = 4.0, priority: int = 10,
        slow_factor: float = 2.0, progress=None) -> dict:
    """Run the probe (see the module docstring); returns the JSON-ready result."""
    from granrom.server.loop.realtime import set_thread_realtime

    if not seconds > 0 or not rate_hz > 0:
        raise ValueError("seconds and rate_hz must be > 0")
    if not slow_factor > 1:
        raise ValueError(f"slow_factor must be > 1, got {slow_factor}")
    n_iter = calibrate(work_ms)
    n_ticks = int(round(seconds * rate_hz))
    rec = np.zeros((n_ticks, 8))  # t, wall, cpu, minflt, majflt, nvcsw, nivcsw, steal
    out: dict = {}

    def body() -> None:
        out["scheduling"] = set_thread_realtime(priority)
        period = 1.0 / rate_hz
        t0 = time.perf_counter()
        nxt = t0 + period
        missed = 0
        for k in range(n_ticks):
            d = nxt - time.perf_counter()
            if d > 0:
                time.sleep(d)
            s0 = _steal_ticks()
            r0 = resource.getrusage(resource.RUSAGE_THREAD)
            w0, c0 = time.perf_counter(), time.thread_time()
            spin(n_iter)
            w1, c1 = time.perf_counter(), time.thread_time()
            r1 = resource.getrusage(resource.RUSAGE_THREAD)
            s1 = _steal_ticks()
            rec[k] = (w0 - t0, w1 - w0, c1 - c0, r1.ru_minflt - r0.ru_minflt, r1.ru_majflt - r0.ru_majflt,
                      r1.ru_nvcsw - r0.ru_nvcsw, r1.ru_nivcsw - r0.ru_nivcsw, max(0, s1 - s0))
            nxt += period
            end = time.perf_counter()
            if end > nxt:
                skipped = int((end - nxt) // period) + 1
                nxt += skipped * period
                missed += skipped
            if progress is not None and k % int(rate_hz) == 0:
                progress(k, n_ticks)
        out["missed"] = missed

    th = threading.Thread(target=body, name="granrom-stall-probe")
    steal0 = _steal_ticks()
    th.start()
    th.join()
    steal1 = _steal_ticks()
    wall, cpu = rec[:, 1], rec[:, 2]
    med_w, med_c = float(np.median(wall)), float(np.median(cpu))
    slow = np.flatnonzero(wall > slow_factor * med_w)
    causes = [classify(wall[k], cpu[k], med_c, int(rec[k, 3]), int(rec[k, 4]), int(rec[k, 6]), int(rec[k, 7]))
              for k in slow]
    by_cause: dict[str, int] = {}
    for c in causes:
        by_cause[c] = by_cause.get(c, 0) + 1

    def pct(a):
        return {"p50": round(1e3 * float(np.percentile(a, 50)), 3), "p99": round(1e3 * float(np.percentile(a, 99)), 3),
                "max": round(1e3 * float(a.max()), 3)}

    hz = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0  # /proc/stat ticks per s
    return {
        "seconds": seconds, "rate_hz": rate_hz, "work_ms_target": work_ms, "iterations": n_iter,
        "scheduling": out.get("scheduling"), "ticks": n_ticks, "missed": int(out.get("missed", 0)),
        "slow": int(len(slow)), "slow_factor": slow_factor, "by_cause": by_cause,
        "work_ms": pct(wall), "cpu_ms": pct(cpu),
        "steal_s": (steal1 - steal0) / hz if steal0 >= 0 and steal1 >= 0 else None,
        "slow_ticks": [{"t": round(float(rec[k, 0]), 3), "wall_ms": round(1e3 * wall[k], 2),
                        "cpu_ms": round(1e3 * cpu[k], 2), "minflt": int(rec[k, 3]), "majflt": int(rec[k, 4]),
                        "nvcsw": int(rec[k, 5]), "nivcsw": int(rec[k, 6]), "steal_ticks": int(rec[k, 7]),
                        "cause": c} for k, c in zip(slow.tolist(), causes)],
    }


def format_table(res: dict) -> str:
    w, c = res["work_ms"], res["cpu_ms"]
    lines = [f"stall probe: {res['ticks']} ticks at {res['rate_hz']:g} Hz, {res['work_ms_target']:g} ms of fixed work "
             f"each, scheduling {res['scheduling']}",
             f"work ms p50 {w['p50']:.2f} p99 {w['p99']:.2f} max {w['max']:.2f}; thread CPU ms p50 {c['p50']:.2f} "
             f"p99 {c['p99']:.2f} max {c['max']:.2f}",
             f"missed deadlines {res['missed']}; slow ticks (> {res['slow_factor']:g}x median) {res['slow']}: "
             + (", ".join(f"{k} {v}" for k, v in sorted(res["by_cause"].items())) or "none")
             + (f"; steal {res['steal_s']:.2f} s" if res.get("steal_s") is not None else "")]
    return "\n".join(lines)
