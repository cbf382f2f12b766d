"""The Python client of a granrom service over zenoh (context manager).

::

    from granrom.clients import ConnectionConfig, GranromClient

    with GranromClient(ConnectionConfig(connect=["tcp/127.0.0.1:7447"])) as c:
        c.wait_alive()
        seq = c.send_control({"outlet_velocity": 0.3})
        c.step(1)                                  # lockstep services only
        out = c.wait_for("velocity", lambda o: o.control_seq >= seq)
        out.data.shape, out.tick, out.sim_time     # (nx, ny, nz, 3) float32 m/s, tick, s
        c.latency_summary()                        # control-to-output latency, ms

Threading: zenoh delivers every output into one bounded ``RingChannel`` (latest wins, the
network is never blocked and no work happens in a zenoh callback). One receiver thread takes
samples out of the ring, stamps their arrival time, decodes them (docs/wire.md) and appends them
to a bounded deque that the caller reads (:meth:`poll`, :meth:`outputs`, :meth:`wait_for`) and
to a bounded history per key (:meth:`history`, ``wait_for(..., history=True)``). The receiver
thread is woken for shutdown by a session-local put, then every entity is undeclared before the
session closes.

This is the one zenoh client of granrom: operators' and HIL programs, the examples, the test
harness (:class:`granrom.server.testing.ServiceHarness`) and the benchmarks (``granrom bench
loop``, ``granrom bench reliability``) all use it; :meth:`publish` and :meth:`query` reach any
key of the instance for tests that send malformed input on purpose.

Latency: every control message carries a sequence number (and the sender's clock); the service
echoes the last applied one in each output header (``control_seq``). The first output that
echoes sequence ``s`` gives the control-to-output latency of ``s``: its arrival time minus the
time ``s`` was sent (same clock, so it is exact on one machine).
"""
from __future__ import annotations

import collections
import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from granrom.core import wire
from granrom.core.connection import ConnectionConfig

log = logging.getLogger("granrom.clients")

DATA_KEYS = ("velocity", "density", "surface", "blade_force")
"""Array outputs (``out/<key>``), see docs/wire.md."""
EVENT_KEYS = ("status", "error")
"""JSON outputs (``out/status``, ``out/error``)."""
_WAKE = "out/_client_wake"


class ClientError(RuntimeError):
    """The service refused a request (the message is the service's reason) or did not answer."""


@dataclass
class Output:
    """One received output.

    Attributes:
        key: ``"velocity"``, ``"density"``, ``"surface"``, ``"blade_force"``, ``"status"`` or
            ``"error"``.
        data: decoded array (velocity (nx, ny, nz, 3) m/s float32; density (nx, ny, nz)
            kg/m^3; surface (nx, ny) m; blade_force (nf,) N) or, for events, the JSON object.
        tick: loop tick that produced it (events: from their JSON when present, else -1).
        sim_time: simulated time, s.
        control_seq: last applied control sequence number (0 = none yet).
        flags: ``wire.FLAG_*`` bits.
        origin, spacing: (3,) grid lower corner and cell size, m.
        t_recv: arrival time on this machine, ``time.perf_counter()`` s.
    """

    key: str
    data: object
    tick: int
    sim_time: float
    control_seq: int
    flags: int
    origin: tuple[float, float, float]
    spacing: tuple[float, float, float]
    t_recv: float

    @property
    def extrapolating(self) -> bool:
        return bool(self.flags & wire.FLAG_EXTRAPOLATING)


class LatencyTracker:
    """Control-to-output latency from echoed sequence numbers (thread-safe, bounded memory).

    Args:
        keep: how many sent sequence numbers to remember (older ones can no longer be matched).
    """

    def __init__(self, keep: int = 10_000) -> None:
        self._sent: collections.OrderedDict[int, float] = collections.OrderedDict()
        self._keep = int(keep)
        self._lock = threading.Lock()
        self.latencies_s: collections.deque[float] = collections.deque(maxlen=1_000_000)
        self.matched: dict[int, float] = {}
        self._last_echo = -1

    def sent(self, seq: int, t: float) -> None:
        with self._lock:
            self._sent[int(seq)] = t
            while len(self._sent) > self._keep:
                self._sent.popitem(last=False)

    def echoed(self, seq: int, t_recv: float) -> float | None:
        """Record that an output echoing ``seq`` arrived at ``t_recv``; latency s or None."""
        with self._lock:
            if seq == self._last_echo:
                return None
            self._last_echo = seq
            t0 = self._sent.pop(seq, None)
            if t0 is None:
                return None
            lat = t_recv - t0
            self.latencies_s.append(lat)
            self.matched[seq] = lat
            return lat

    def summary(self) -> dict:
        """``{"n", "p50_ms", "p99_ms", "max_ms", "mean_ms"}`` (None values when nothing matched)."""
        with self._lock:
            a = np.asarray(self.latencies_s, dtype=np.float64) * 1e3
        if a.size == 0:
            return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None, "mean_ms": None}
        return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
                "max_ms": float(a.max()), "mean_ms": float(a.mean())}


class GranromClient:
    """A zenoh session to one service instance: controls and height maps in, outputs out.

    Args:
        conn: where to connect (:class:`granrom.clients.config.ConnectionConfig`); default: peer
            mode to ``tcp/127.0.0.1:7447``, instance ``default``.
        keys: which outputs to subscribe to (subset of ``DATA_KEYS + EVENT_KEYS``).
        ring: capacity of the zenoh ring buffer (samples; the oldest is dropped when full).
        keep: capacity of the decoded-output deque the caller reads from.
        realtime: publish controls with ``Priority.REAL_TIME`` (for real-time services); off,
            controls use the default priority, the same lane as step queries, so a control sent
            before a lockstep step request reaches the loop before it.
        on_output: called with every decoded :class:`Output` in the receiver thread (keep it
            cheap: it delays the next sample), e.g. to time arrivals.
    """

    def __init__(self, conn: ConnectionConfig | None = None, *, keys=DATA_KEYS + EVENT_KEYS, ring: int = 256,
                 keep: int = 4096, realtime: bool = True,
                 on_output: Callable[[Output], None] | None = None) -> None:
        bad = set(keys) - set(DATA_KEYS + EVENT_KEYS)
        if bad:
            raise ValueError(f"unknown output keys {sorted(bad)}; choose from {DATA_KEYS + EVENT_KEYS}")
        if ring < 1 or keep < 1:
            raise ValueError("ring and keep must be >= 1")
        self.conn = conn or ConnectionConfig()
        self.keys = self.conn.keys
        self.want = tuple(keys)
        self.ring = int(ring)
        self.realtime = bool(realtime)
        self.latency = LatencyTracker()
        self.received: collections.Counter[str] = collections.Counter()
        self.decode_errors = 0
        self.dropped = 0
        self.seq = 0
        self._queue: collections.deque[Output] = collections.deque(maxlen=int(keep))
        self._history: dict[str, collections.deque[Output]] = {k: collections.deque(maxlen=int(keep)) for k in keys}
        self._latest: dict[str, Output] = {}
        self.on_output = on_output
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session = None
        self._sub = None
        self._pubs: dict[str, object] = {}
        self._raw_pubs: dict[tuple[str, bool], object] = {}

    # -- lifecycle ---------------------------------------------------------------------------
    def open(self) -> "GranromClient":
        import zenoh

        if self._session is not None:
            return self
        self._zenoh = zenoh
        self._session = zenoh.open(self.conn.zenoh_config())
        try:
            self._sub = self._session.declare_subscriber(self.keys.key("out/**"),
                                                         zenoh.handlers.RingChannel(self.ring))
            prio = zenoh.Priority.REAL_TIME if self.realtime else zenoh.Priority.DEFAULT
            for rel in ("in/control", "in/height_map"):
                self._pubs[rel] = self._session.declare_publisher(
                    self.keys.key(rel), congestion_control=zenoh.CongestionControl.DROP, priority=prio,
                    express=True)
        except BaseException:
            self.close()
            raise
        self._thread = threading.Thread(target=self._receive, name="granrom-client-rx", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the receiver, undeclare everything, close the session (idempotent)."""
        s = self._session
        if s is None:
            return
        self._stop.set()
        if self._thread is not None:
            try:
                s.put(self.keys.key(_WAKE), b"", allowed_destination=self._zenoh.Locality.SESSION_LOCAL)
            except Exception:  # pragma: no cover
                log.debug("wake-up put failed", exc_info=True)
            self._thread.join(5.0)
            self._thread = None
        for p in list(self._pubs.values()) + list(self._raw_pubs.values()):
            p.undeclare()
        self._pubs = {}
        self._raw_pubs = {}
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
        s.close()
        self._session = None
        with self._cv:
            self._cv.notify_all()

    def __enter__(self) -> "GranromClient":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def session(self):
        if self._session is None:
            raise ClientError("the client is not open (use it as a context manager or call open())")
        return self._session

    # -- receiving -----------------------------------------------------------------------------
    def _receive(self) -> None:
        base = self.keys.base + "/out/"
        while not self._stop.is_set():
            try:
                s = self._sub.recv()
            except Exception:  # the channel closed
                return
            t = time.perf_counter()
            k = str(s.key_expr)
            rel = k[len(base):] if k.startswith(base) else k
            if rel not in self.want:
                continue
            try:
                out = self._decode(rel, s.payload.to_bytes(), t)
            except ValueError as exc:
                self.decode_errors += 1
                log.warning("undecodable %s: %s", rel, exc)
                continue
            if rel in DATA_KEYS:
                self.latency.echoed(out.control_seq, t)
            with self._cv:
                self.received[rel] += 1
                if len(self._queue) == self._queue.maxlen:
                    self.dropped += 1
                self._queue.append(out)
                self._history[rel].append(out)
                self._latest[rel] = out
                self._cv.notify_all()
            if self.on_output is not None:
                try:
                    self.on_output(out)
                except Exception:  # a failing hook must not end the receiver
                    log.exception("on_output failed")

    @staticmethod
    def _decode(rel: str, payload: bytes, t: float) -> Output:
        if rel in EVENT_KEYS:
            obj = wire.decode_json(payload, max_bytes=1 << 20)
            tick = int(obj.get("tick", -1)) if isinstance(obj, dict) else -1
            st = float(obj.get("sim_time", 0.0) or 0.0) if isinstance(obj, dict) else 0.0
            seq = 0
            if isinstance(obj, dict):
                seq = int(((obj.get("inputs") or {}).get("control_seq")) or 0)
            return Output(rel, obj, tick, st, seq, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), t)
        f = wire.decode_array(payload)
        return Output(rel, f.data, f.tick, f.sim_time, f.control_seq, f.flags, tuple(f.origin),
                      tuple(f.spacing), t)

    def poll(self) -> list[Output]:
        """Every output received since the last poll (non-blocking), oldest first."""
        with self._cv:
            out = list(self._queue)
            self._queue.clear()
        return out

    def outputs(self, timeout: float | None = None) -> Iterator[Output]:
        """Yield outputs as they arrive; stops after ``timeout`` s without one (None = never)."""
        while True:
            with self._cv:
                if not self._queue:
                    self._cv.wait_for(lambda: bool(self._queue) or self._session is None, timeout)
                if not self._queue:
                    return
                item = self._queue.popleft()
            yield item

    def latest(self, key: str) -> Output | None:
        """The most recent output on ``key`` (or None)."""
        with self._cv:
            return self._latest.get(key)

    def history(self, key: str) -> list[Output]:
        """The outputs received on ``key`` since the start (or :meth:`clear_history`), oldest
        first; at most ``keep`` of them."""
        with self._cv:
            return list(self._history.get(key, ()))

    def clear_history(self) -> None:
        """Forget the history of every key (and the latest outputs)."""
        with self._cv:
            for d in self._history.values():
                d.clear()
            self._latest.clear()

    def wait_for(self, key: str, pred: Callable[[Output], bool] = lambda o: True, timeout: float = 10.0, *,
                 history: bool = False) -> Output:
        """Block until the latest output on ``key`` satisfies ``pred`` (with ``history``: the
        first output in the key's history that does); raises TimeoutError."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while True:
                cand = self._history.get(key, ()) if history else [self._latest.get(key)]
                for o in list(cand):
                    if o is not None and pred(o):
                        return o
                left = deadline - time.monotonic()
                if left <= 0 or self._session is None:
                    raise TimeoutError(f"no {key} output matched within {timeout} s "
                                       f"({self.received[key]} received)")
                self._cv.wait(min(left, 0.1))

    # -- sending -------------------------------------------------------------------------------
    def send_control(self, controls: dict[str, float], seq: int | None = None, *, block: bool = False) -> int:
        """Publish a control message (SI units, names as the service's model); returns its seq.

        ``seq`` defaults to the previous one + 1 (starting at 1). ``block``: congestion control
        BLOCK instead of DROP (lockstep, where every control must arrive before its step; in
        real time a late control is better dropped than queued).
        """
        if not isinstance(controls, dict):
            raise ValueError("controls must be a dict of name -> value")
        self.seq = self.seq + 1 if seq is None else int(seq)
        t = time.perf_counter()
        payload = wire.encode_control(self.seq, controls, t_sent=time.time())
        self.latency.sent(self.seq, t)
        self.session  # raises if closed
        (self.publisher("in/control", block=True) if block else self._pubs["in/control"]).put(payload)
        return self.seq

    def send_height_map(self, heights: np.ndarray, origin, spacing) -> None:
        """Publish a sensed height map: (mx, my) world z, m; ``origin``/``spacing`` (2 or 3,) m."""
        h = np.asarray(heights, dtype=np.float32)
        if h.ndim != 2:
            raise ValueError(f"height map must be 2D (mx, my), got shape {h.shape}")
        o = tuple(float(v) for v in origin) + (0.0,) * (3 - len(origin))
        d = tuple(float(v) for v in spacing) + (0.0,) * (3 - len(spacing))
        self.session
        self._pubs["in/height_map"].put(wire.encode_array(h, origin=o[:3], spacing=d[:3]))

    def publisher(self, rel: str, *, block: bool = False):
        """The zenoh publisher of key ``rel`` (relative to the instance, e.g. ``"in/control"``,
        or any other key a test wants to send to), declared on first use. ``block``: congestion
        control BLOCK (a flood is sent in full instead of dropped at the sender)."""
        if not block and rel in self._pubs:
            return self._pubs[rel]
        pub = self._raw_pubs.get((rel, block))
        if pub is None:
            cc = self._zenoh.CongestionControl.BLOCK if block else self._zenoh.CongestionControl.DROP
            pub = self._raw_pubs[(rel, block)] = self.session.declare_publisher(self.keys.key(rel),
                                                                               congestion_control=cc)
        return pub

    def publish(self, rel: str, payload: bytes, *, block: bool = False) -> None:
        """Publish raw ``payload`` bytes on key ``rel`` (see :meth:`publisher`); no checks."""
        self.publisher(rel, block=block).put(payload)

    # -- queries -------------------------------------------------------------------------------
    def query(self, rel: str, payload: bytes | None = None, timeout: float = 10.0) -> list[tuple[bool, bytes]]:
        """Send a raw query to key ``rel``; the replies as ``(ok, payload bytes)``."""
        out = []
        for r in self.session.get(self.keys.key(rel), payload=payload, timeout=timeout):
            if r.ok is not None:
                out.append((True, r.ok.payload.to_bytes()))
            else:
                out.append((False, r.err.payload.to_bytes()))
        return out

    def _query(self, rel: str, payload: bytes | None, timeout: float):
        replies = self.query(rel, payload, timeout)
        if not replies:
            raise ClientError(f"no reply to {rel} within {timeout} s: is the service running "
                              f"(instance {self.keys.instance!r}, endpoints {self.conn.connect})?")
        ok, body = replies[0]
        if ok:
            return wire.decode_json(body, max_bytes=1 << 20)
        try:
            reason = wire.decode_json(body).get("error")
        except Exception:
            reason = body.decode("utf-8", "replace")
        raise ClientError(f"{rel}: {reason}")

    def status(self, timeout: float = 5.0) -> dict:
        """The service's status (the ``q/status`` queryable)."""
        return self._query("q/status", None, timeout)

    def step(self, n: int = 1, *, wait_outputs: bool = True, timeout: float = 10.0) -> dict:
        """Lockstep: advance ``n`` ticks; returns ``{"tick", "sim_time"}``.

        With ``wait_outputs``, also waits until the velocity output of the returned tick has
        arrived (when the service has a model and this client subscribes to velocity).
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"step count must be a positive integer, got {n!r}")
        res = self._query("q/step", wire.encode_json({"n": n}), timeout)
        if wait_outputs and "velocity" in self.want:
            tick = int(res["tick"])
            try:
                self.wait_for("velocity", lambda o: o.tick >= tick or o.tick < tick - n, timeout)
            except TimeoutError:
                if self.received["velocity"]:
                    raise
        return res

    def wait_alive(self, timeout: float = 10.0) -> None:
        """Block until the service's liveliness token is visible; raises ClientError."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if list(self.session.liveliness().get(self.keys.alive, timeout=1.0)):
                return
            time.sleep(0.05)
        raise ClientError(f"no granrom service instance {self.keys.instance!r} seen at "
                          f"{self.conn.connect} within {timeout} s")

    def latency_summary(self) -> dict:
        return self.latency.summary()


def control_names(status: dict) -> list[str]:
    """The control names the running model accepts, from a status dict."""
    return sorted(((status.get("inputs") or {}).get("controls") or {}).keys())


__all__ = ["GranromClient", "Output", "ClientError", "LatencyTracker", "control_names", "DATA_KEYS",
           "EVENT_KEYS", "json"]
