"""The fixed-rate loop thread: inputs -> runtime.step -> outputs, with deadlines and a watchdog.

Real-time mode: deadlines are absolute (``next += period``); a tick that ends after the next
deadline skips the missed slots and counts them (no catch-up burst). Each tick:

1. run commands queued by REST (model swap, reset, pause, mode) -- so they happen at a tick
   boundary, and the reply says from which tick they apply;
2. drain the inputs (latest-value semantics; bad inputs rejected, reported and counted);
3. apply the watchdog (controls older than ``watchdog_s``: hold, or zero);
4. ``runtime.step(period, controls, fresh sensor surface or None)`` and publish the outputs;
5. answer queries (status; step in lockstep) and publish status at ``status_hz``.

Lockstep mode: time advances only by ``step(n)`` requests (REST or the zenoh step queryable);
the thread idles polling commands, inputs and queries every 2 ms. The watchdog is off in
lockstep (time is the caller's).

Everything in the loop thread is non-blocking; REST threads talk to it only through
:meth:`Loop.submit` (a queue) and read :meth:`Loop.status` (a lock-protected snapshot).
"""
from __future__ import annotations

import gc
import logging
import queue
import threading
import time
from concurrent.futures import Future
from typing import Callable

from granrom.core import wire
from granrom.server.loop.config import LoopConfig
from granrom.server.loop.inputs import InputRejected, InputState, accept_control, accept_height_map
from granrom.server.loop.io import LoopIO, NullIO, Oversized
from granrom.server.loop.stats import Window
from granrom.server.runtimes.base import Outputs, Runtime

log = logging.getLogger("granrom.server.loop")

_IDLE_POLL_S = 0.002


class Loop:
    """The service loop. Start with :meth:`start`, stop with :meth:`stop` (joins the thread).

    Args:
        config: LoopConfig.
        runtime: the simulation, or None (no model active: the loop ticks, rejects controls,
            publishes only status).
        io: the network (default: none).
        model_info: JSON-ready description of the active model (for status).
    """

    def __init__(self, config: LoopConfig, runtime: Runtime | None = None, io: LoopIO | None = None,
                 model_info: dict | None = None) -> None:
        self.cfg = config
        self.period = 1.0 / config.rate_hz
        self.io: LoopIO = io or NullIO()
        self.runtime = runtime
        self.model_info = model_info
        self.inputs = InputState()
        if runtime is not None:
            self.inputs.reset_controls(runtime.control_names)
        self.tick = 0
        self.sim_time = 0.0
        self.missed = 0
        self.runtime_errors = 0
        self.paused = False
        self.watchdog_active = False
        self.watchdog_trips = 0
        self.extrapolating = False
        self.n_resolved = 0
        self.n_reduced = 0
        self.errors_published = 0
        self.internal_errors = 0   # exceptions caught by _guard (a stage of a tick failed)
        self.restarts = 0          # times the loop's run function was restarted after a failure
        self.swaps: list[dict] = []
        self.work = Window(config.stats_window)
        self.late = Window(config.stats_window)
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._steps: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.RLock()
        self._t_start: float | None = None
        self._wall_running = 0.0
        self._last_status_pub = 0.0
        self._scene_state: dict | None = None  # runtime status, refreshed by the loop thread
        self._ticking = threading.Event()
        self.scheduling = "other"  # the loop thread's policy, set when it starts (realtime.py)
        self.last_outputs: Outputs | None = None
        self.on_tick: Callable[["Loop", Outputs], None] | None = None

    # -- lifecycle -----------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("loop already started")
        if self.runtime is not None:
            self.runtime.warmup()
        # Everything alive now (modules, numba dispatchers, the runtime) moves to the collector's
        # permanent generation: a full collection over it took 50-70 ms (133k objects), the
        # longest ticks of a 10-minute run at 1e5 particles; later collections only see what
        # the process allocates from here on.
        gc.collect()
        gc.freeze()
        self._thread = threading.Thread(target=self._run, name="granrom-loop", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        # fail pending requests so no caller waits forever
        for q in (self._commands, self._steps):
            while True:
                try:
                    item = q.get_nowait()
                except queue.Empty:
                    break
                fut = item[-1]
                if not fut.done():
                    fut.set_exception(RuntimeError("loop stopped"))
        gc.unfreeze()  # the frozen objects go back to the collector (a restarted loop freezes anew)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def dead(self) -> bool:
        """True when the loop was started, not stopped, and its thread is gone."""
        return self._thread is not None and not self._thread.is_alive() and not self._stop.is_set()

    def revive(self) -> bool:
        """Start a new loop thread if the old one died (the service's supervisor calls this);
        True if it was restarted. The state (tick, runtime, inputs) carries over."""
        if not self.dead:
            return False
        log.error("loop thread is gone at tick %d; starting a new one", self.tick)
        with self._lock:
            self.restarts += 1
        self._ticking.clear()
        self._thread = threading.Thread(target=self._run, name="granrom-loop", daemon=True)
        self._thread.start()
        return True

    @property
    def ticking(self) -> bool:
        """True once the loop thread is up and has run (real time) or can run (lockstep) ticks."""
        return self.running and self._ticking.is_set()

    # -- requests from other threads -----------------------------------------------------
    def submit(self, fn: Callable[["Loop"], object]) -> Future:
        """Run ``fn(loop)`` in the loop thread at the next tick boundary; a Future of its result."""
        fut: Future = Future()
        if not self.running:
            fut.set_exception(RuntimeError("loop is not running"))
            return fut
        self._commands.put((fn, fut))
        return fut

    def swap(self, make: Callable[[Runtime | None], Runtime], model_info: dict | None = None) -> Future:
        """Atomically replace the model at a tick boundary.

        ``make(current_runtime) -> Runtime`` runs in the loop thread (it may return a new runtime
        or the current one after ``set_predictor``); if it raises, nothing changes and the Future
        carries the error. Warm the new predictor up before calling this (compilation must not
        happen in the loop thread). The Future gives the first tick that uses the new model.
        """
        def do(loop: "Loop") -> int:
            rt = make(loop.runtime)
            old = set(loop.runtime.control_names) if loop.runtime is not None else set()
            loop.runtime = rt
            if set(rt.control_names) != old:
                loop.inputs.reset_controls(rt.control_names)
            loop.model_info = model_info
            first = loop.tick + 1
            loop.swaps.append({"tick": first, "model": model_info})
            return first
        return self.submit(do)

    def reset(self) -> Future:
        """Back to the initial state (tick and sim time restart at 0); Future of the tick before."""
        def do(loop: "Loop") -> int:
            before = loop.tick
            if loop.runtime is not None:
                loop.runtime.reset()
            loop.sim_time = 0.0
            loop.tick = 0
            return before
        return self.submit(do)

    def set_paused(self, paused: bool) -> Future:
        def do(loop: "Loop") -> int:
            loop.paused = bool(paused)
            return loop.tick
        return self.submit(do)

    def set_ranges(self, ranges: dict[str, tuple[float, float]]) -> Future:
        def do(loop: "Loop") -> None:
            loop.cfg.ranges = dict(ranges)
        return self.submit(do)

    def step(self, n: int = 1) -> Future:
        """Lockstep: advance ``n`` ticks; Future of ``{"tick", "sim_time"}`` after them."""
        fut: Future = Future()
        if not self.cfg.lockstep:
            fut.set_exception(ValueError("step requests need lockstep mode (start with --lockstep)"))
        elif not isinstance(n, int) or n < 1:
            fut.set_exception(ValueError(f"step count must be a positive integer, got {n!r}"))
        elif not self.running:
            fut.set_exception(RuntimeError("loop is not running"))
        else:
            self._steps.put((n, fut))
        return fut

    # -- status ----------------------------------------------------------------------------
    def status(self) -> dict:
        """A JSON-ready snapshot of the loop's state and statistics."""
        with self._lock:
            inp = self.inputs
            wall = self._wall_running
            d = {
                "scene": self.cfg.scene,
                "model": self.model_info,
                "mode": getattr(self.runtime, "mode", None),
                "tick": self.tick,
                "sim_time": self.sim_time,
                "real_time_factor": (self.sim_time / wall) if wall > 0 and not self.cfg.lockstep else None,
                "rate_hz": self.cfg.rate_hz,
                "lockstep": self.cfg.lockstep,
                "paused": self.paused,
                "ticking": self.ticking,
                "work_ms": self.work.summary(),
                "lateness_ms": self.late.summary(),
                "missed_deadlines": self.missed,
                "scheduling": self.scheduling,
                "runtime_errors": self.runtime_errors,
                "internal_errors": self.internal_errors,
                "loop_restarts": self.restarts,
                "inputs": {"received": dict(inp.received), "rejected": dict(inp.rejected),
                           "clamped": inp.clamped, "last_error": inp.last_error,
                           "control_seq": inp.control_seq, "controls": dict(inp.controls)},
                "watchdog": {"active": self.watchdog_active, "trips": self.watchdog_trips,
                             "action": self.cfg.watchdog_action, "timeout_s": self.cfg.watchdog_s},
                "extrapolating": self.extrapolating,
                "particles": {"resolved": self.n_resolved, "reduced": self.n_reduced},
                "swaps": self.swaps[-5:],
            }
        # the runtime's numbers are refreshed by the loop thread at status_hz (a pass over the
        # particles); REST readers get that copy and never scan 1e5 rows under the loop's lock
        st = self._scene_state
        d["scene_state"] = st if st is not None else self._runtime_status()
        return d

    def _runtime_status(self) -> dict | None:
        """The runtime's own numbers (exited/emitted mass, blade position ...), if it has any.

        Read from the REST thread while the loop may be stepping: the values are counters and
        small reductions, so a read is at worst one tick old; a failure never breaks status."""
        fn = getattr(self.runtime, "status", None)
        if fn is None:
            return None
        try:
            return fn()
        except Exception as exc:  # status must always answer
            return {"error": f"{type(exc).__name__}: {exc}"}

    # -- the thread ------------------------------------------------------------------------
    def _run(self) -> None:
        from granrom.server.loop.realtime import set_thread_realtime

        # before the thread's first parallel kernel, so numba's workers for it inherit the policy
        self.scheduling = set_thread_realtime(self.cfg.priority)
        if self.cfg.priority and not self.scheduling.startswith("fifo"):
            log.warning("loop thread keeps normal scheduling: SCHED_FIFO %d %s", self.cfg.priority,
                        self.scheduling.removeprefix("other "))
        if self.cfg.threads:
            from granrom.core.jitflags import set_num_threads

            set_num_threads(self.cfg.threads)  # numba's count is per thread: this loop thread only
        # Supervision inside the thread: every stage of a tick is guarded (_guard), so an
        # exception here is a bug in the loop itself; log it, report it, and run again.
        while not self._stop.is_set():
            try:
                if self.cfg.lockstep:
                    self._run_lockstep()
                else:
                    self._run_realtime()
                return
            except Exception as exc:
                log.exception("loop thread failed; restarting it")
                with self._lock:
                    self.restarts += 1
                self._report_internal("loop", exc)
                self._stop.wait(self.period)

    def _run_realtime(self) -> None:
        period = self.period
        nxt = time.perf_counter() + period
        self._t_start = time.perf_counter()
        self._ticking.set()
        while not self._stop.is_set():
            now = time.perf_counter()
            if now < nxt:
                if self._stop.wait(nxt - now):
                    break
            wake = time.perf_counter()
            self.late.add(max(0.0, wake - nxt))
            self._guard("commands", self._run_commands)
            self._guard("inputs", self._drain_inputs, wake)
            self._guard("watchdog", self._watchdog, wake)
            self._guard("tick", self._tick, period, wake)
            self._guard("queries", self._answer_queries)
            self._guard("status", self._maybe_status, wake)
            end = time.perf_counter()
            self.work.add(end - wake)
            nxt += period
            if end > nxt:
                skipped = int((end - nxt) // period) + 1
                nxt += skipped * period
                with self._lock:
                    self.missed += skipped

    def _run_lockstep(self) -> None:
        self._ticking.set()
        while not self._stop.is_set():
            now = time.perf_counter()
            self._guard("commands", self._run_commands)
            self._guard("inputs", self._drain_inputs, now)
            try:
                n, fut = self._steps.get_nowait()
            except queue.Empty:
                self._guard("queries", self._answer_queries)
                self._guard("status", self._maybe_status, now)
                self._stop.wait(_IDLE_POLL_S)
                continue
            try:
                res = self._do_steps(n)
            except Exception as exc:
                self._report_internal("step", exc)
                fut.set_exception(exc)
            else:
                fut.set_result(res)

    def _do_steps(self, n: int) -> dict:
        for _ in range(n):
            t0 = time.perf_counter()
            self._guard("commands", self._run_commands)
            self._guard("inputs", self._drain_inputs, t0)
            self._guard("tick", self._tick, self.period, t0)
            self.work.add(time.perf_counter() - t0)
        self._maybe_status(time.perf_counter(), force=True)
        return {"tick": self.tick, "sim_time": self.sim_time}

    def _run_commands(self) -> None:
        while True:
            try:
                fn, fut = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                with self._lock:
                    res = fn(self)
            except Exception as exc:
                fut.set_exception(exc)
            else:
                self._scene_state = None  # a reset/swap/mode change: status reads it fresh
                fut.set_result(res)

    def _error(self, kind: str, reason: str, key: str) -> None:
        with self._lock:
            self.inputs.rejected[kind] = self.inputs.rejected.get(kind, 0) + 1
            self.inputs.last_error = f"{key}: {reason}"
            count = self.inputs.rejected[kind]
        self.errors_published += 1
        try:
            self.io.publish("out/error", wire.encode_json(
                {"key": key, "kind": kind, "reason": reason, "tick": self.tick, "count": count}))
        except Exception:  # pragma: no cover - publishing must never stop the loop
            log.exception("publishing out/error failed")

    def _guard(self, stage: str, fn: Callable, *args) -> None:
        """Run one stage of a tick; an exception is reported on out/error and counted, and the
        loop goes on with the next stage (no input and no bug in one stage ends the loop)."""
        try:
            fn(*args)
        except Exception as exc:
            log.exception("loop stage %r failed at tick %d", stage, self.tick)
            self._report_internal(stage, exc)

    def _report_internal(self, stage: str, exc: BaseException) -> None:
        with self._lock:
            self.internal_errors += 1
        try:
            self._error("internal", f"{stage}: {type(exc).__name__}: {exc}"[:500], f"loop/{stage}")
        except Exception:  # pragma: no cover - reporting must never raise
            log.exception("reporting an internal error failed")

    def _drain_inputs(self, now: float) -> None:
        for rel, payload in self.io.poll_inputs():
            try:
                self._handle_input(rel, payload, now)
            except Exception as exc:
                # a decoder or validator bug on one message: that message is refused, the
                # others (and the tick) go on
                log.exception("handling input %r failed", rel)
                kind = rel.split("/", 1)[-1] if rel in ("in/control", "in/height_map") else "other"
                with self._lock:
                    self.internal_errors += 1
                self._error(kind, f"input could not be handled ({type(exc).__name__}: {exc})"[:500], rel)

    def _handle_input(self, rel: str, payload, now: float) -> None:
        """Validate one input message and merge it into the latest-value state."""
        limit = wire.INPUT_LIMITS.get(rel)
        if limit is not None:
            n = payload.nbytes if isinstance(payload, Oversized) else len(payload)
            if n > limit:
                kind = rel.split("/", 1)[-1]
                self.inputs.received[kind] += 1
                self._error(kind, f"payload of {n} bytes exceeds the {limit}-byte limit of {rel}", rel)
                return
        if rel == "in/control":
            self.inputs.received["control"] += 1
            if self.runtime is None:
                self._error("control", "no model is active; controls are ignored", rel)
                return
            try:
                with self._lock:
                    accept_control(self.inputs, payload, self.runtime.control_names, self.cfg.ranges,
                                   self.cfg.out_of_range, now)
            except InputRejected as exc:
                self._error(exc.kind, exc.reason, rel)
        elif rel == "in/height_map":
            self.inputs.received["height_map"] += 1
            if self.runtime is None:
                self._error("height_map", "no model is active; height maps are ignored", rel)
                return
            origin = self.last_outputs.grid_origin if self.last_outputs is not None else None
            try:
                accept_height_map(self.inputs, payload, self.runtime.grid, now, origin)
            except InputRejected as exc:
                self._error(exc.kind, exc.reason, rel)
        else:
            self.inputs.received["other"] += 1
            self._error("other", f"unknown input key {rel!r}; inputs are in/control and in/height_map", rel)

    def _watchdog(self, now: float) -> None:
        t = self.inputs.control_time
        stale = t is None or (now - t) > self.cfg.watchdog_s
        if stale and not self.watchdog_active and t is not None:
            self.watchdog_trips += 1
        self.watchdog_active = stale and t is not None

    def _current_controls(self) -> dict[str, float]:
        if self.watchdog_active and self.cfg.watchdog_action == "zero":
            return {k: 0.0 for k in self.inputs.controls}
        return self.inputs.controls

    def _tick(self, dt: float, now: float) -> None:
        rt = self.runtime
        if rt is None or self.paused:
            return
        surf = None
        st = self.inputs.surface_time
        if st is not None and (self.cfg.lockstep or now - st <= self.cfg.height_map_fresh_s):
            surf = self.inputs.surface
        try:
            out = rt.step(dt, self._current_controls(), surf)
        except Exception as exc:  # a failing simulation must never stop the loop
            self._runtime_failed(rt, exc)
            return
        with self._lock:
            self.tick += 1
            self.sim_time += dt
            if not self.cfg.lockstep and self._t_start is not None:
                self._wall_running = time.perf_counter() - self._t_start
            self.extrapolating = out.extrapolating
            self.n_resolved, self.n_reduced = out.n_resolved, out.n_reduced
        self.last_outputs = out
        self._publish(out, rt)
        if self.on_tick is not None:
            self.on_tick(self, out)

    def _runtime_failed(self, rt: Runtime, exc: Exception) -> None:
        """The runtime raised in ``step`` (e.g. a numerical blow-up of the resolved engine in
        adaptive mode): report it on out/error and in status, then reset the runtime to its
        initial state (the safe action); if the reset fails too, pause the scene."""
        log.error("runtime step failed at tick %d: %s: %s", self.tick, type(exc).__name__, exc)
        with self._lock:
            self.runtime_errors += 1
        self._error("runtime", f"{type(exc).__name__}: {exc}; the scene was reset", "runtime")
        try:
            rt.reset()
        except Exception as exc2:
            log.exception("runtime reset failed; pausing")
            with self._lock:
                self.paused = True
            self._error("runtime", f"reset failed ({type(exc2).__name__}: {exc2}); paused", "runtime")

    def _flags(self, out: Outputs) -> int:
        f = 0
        if out.extrapolating:
            f |= wire.FLAG_EXTRAPOLATING
        if self.paused:
            f |= wire.FLAG_PAUSED
        if out.sensor_surface:
            f |= wire.FLAG_SENSOR_SURFACE
        if self.watchdog_active:
            f |= wire.FLAG_WATCHDOG
        if self.cfg.lockstep:
            f |= wire.FLAG_LOCKSTEP
        return f

    def _publish(self, out: Outputs, rt: Runtime) -> None:
        if not self.io.is_open:
            return
        g = rt.grid
        meta = dict(tick=self.tick, sim_time=self.sim_time, control_seq=self.inputs.control_seq,
                    flags=self._flags(out), origin=tuple(out.grid_origin), spacing=tuple(g.voxel_size))
        nx, ny, nz = g.shape
        try:
            self.io.publish("out/velocity", wire.encode_array(out.velocity.reshape(nx, ny, nz, 3), **meta))
            self.io.publish("out/density", wire.encode_array(out.density.reshape(nx, ny, nz), **meta))
            self.io.publish("out/surface", wire.encode_array(out.surface, **meta))
            if out.blade_force is not None:
                self.io.publish("out/blade_force", wire.encode_array(out.blade_force, **meta))
        except Exception:  # pragma: no cover
            log.exception("publishing outputs failed")

    def _answer_queries(self) -> None:
        for q in self.io.poll_queries():
            try:
                if q.kind == "status":
                    q.reply(wire.encode_json(self.status()))
                elif q.kind == "step":
                    if not self.cfg.lockstep:
                        q.reply_err(wire.encode_json({"error": "step requests need lockstep mode"}))
                        continue
                    try:
                        n = wire.decode_step_request(q.payload)
                    except wire.WireError as exc:
                        self._error("other", str(exc), "q/step")
                        q.reply_err(wire.encode_json({"error": str(exc)}))
                        continue
                    q.reply(wire.encode_json(self._do_steps(n)))
                else:
                    q.reply_err(wire.encode_json({"error": f"unknown query {q.kind!r}"}))
            except Exception:  # pragma: no cover
                log.exception("answering a query failed")

    def _maybe_status(self, now: float, force: bool = False) -> None:
        if now - self._last_status_pub < 1.0 / self.cfg.status_hz and not force:
            return
        self._last_status_pub = now
        self._scene_state = self._runtime_status()
        if not self.io.is_open:
            return
        try:
            self.io.publish("out/status", wire.encode_json(self.status()))
        except Exception:  # pragma: no cover
            log.exception("publishing status failed")


__all__ = ["Loop", "LoopConfig"]
