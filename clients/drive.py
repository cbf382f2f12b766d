"""Play a control profile against a service (real time or lockstep), record, summarise.

Real time: controls are sent at ``rate`` Hz on absolute deadlines (``next += period``; a late
wake-up skips, it does not burst), profile time = wall time since the start. Lockstep: one
control message, then one step request per tick; profile time = ``tick * dt`` with ``dt`` the
service's period, so the run is deterministic.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from granrom.clients.profiles import Profile
from granrom.clients.session import ClientError, GranromClient, control_names


@dataclass
class TickStats:
    """Ticks seen on one output key: count, distinct ticks, gaps (missing ticks between seen ones)."""

    received: int = 0
    first: int | None = None
    last: int | None = None
    gaps: int = 0
    restarts: int = 0
    _prev: int | None = field(default=None, repr=False)

    def add(self, tick: int) -> None:
        self.received += 1
        if self.first is None:
            self.first = tick
        p = self._prev
        if p is not None:
            if tick > p + 1:
                self.gaps += tick - p - 1
            elif tick < p:
                self.restarts += 1
        self._prev = tick
        self.last = tick


def service_controls(client: GranromClient, timeout: float = 5.0) -> tuple[list[str], dict]:
    """(control names the active model accepts, status)."""
    st = client.status(timeout)
    if not st.get("model"):
        raise ClientError("the service has no active model (granrom models activate NAME/VERSION)")
    return control_names(st), st


def drive(client: GranromClient, profile: Profile, *, lockstep: bool, duration: float | None = None,
          rate_hz: float | None = None, recorder=None, progress=None, settle_s: float = 0.3) -> dict:
    """Play ``profile`` for ``duration`` s (default: the profile's duration); returns the summary.

    Args:
        client: an open client.
        profile: the controls; columns the service does not accept are left out (listed in the
            summary as ``ignored_columns``).
        lockstep: step the service (it must run with ``--lockstep``) instead of real time.
        rate_hz: control rate (real time) or 1/dt (lockstep); default the service's rate.
        recorder: a :class:`granrom.clients.recorder.Recorder` or None.
        progress: optional callable(t_profile) called about once per second of profile time.
    """
    names, st = service_controls(client)
    if bool(st.get("lockstep")) != bool(lockstep):
        want = "lockstep" if lockstep else "real time"
        have = "lockstep" if st.get("lockstep") else "real time"
        raise ClientError(f"asked to drive in {want} but the service runs in {have}"
                          + (" (start it with --lockstep)" if lockstep else " (drop --lockstep)"))
    ignored = [k for k in profile.names if k not in names]
    prof = profile.select(names)
    rate = float(rate_hz or st.get("rate_hz") or 60.0)
    if not rate > 0:
        raise ValueError(f"rate must be > 0 Hz, got {rate}")
    period = 1.0 / rate
    T = prof.duration if duration is None else float(duration)
    if not T > 0:
        raise ValueError(f"duration must be > 0 s, got {T}")
    n_ticks = max(1, int(round(T * rate)))
    stats: dict[str, TickStats] = {}
    errors: list[dict] = []
    tick0 = int(st.get("tick", 0))

    def drain() -> None:
        for o in client.poll():
            if recorder is not None:
                recorder.add_output(o)
            if o.key == "error":
                errors.append(o.data)
            elif o.key != "status":
                stats.setdefault(o.key, TickStats()).add(o.tick)

    sent = 0
    last_progress = -1
    t_start = time.perf_counter()
    if lockstep:
        for k in range(n_ticks):
            tp = k * period
            ctl = prof.at(tp)
            seq = client.send_control(ctl, block=True)  # lockstep: every control before its step
            if recorder is not None:
                recorder.add_control(seq, time.perf_counter(), tp, ctl)
            sent += 1
            client.step(1)
            drain()
            if progress is not None and int(tp) != last_progress:
                last_progress = int(tp)
                progress(tp)
    else:
        nxt = t_start
        skipped = 0
        while True:
            now = time.perf_counter()
            if now < nxt:
                time.sleep(nxt - now)
            tp = time.perf_counter() - t_start
            if tp >= T:
                break
            ctl = prof.at(tp)
            seq = client.send_control(ctl)
            if recorder is not None:
                recorder.add_control(seq, time.perf_counter(), tp, ctl)
            sent += 1
            drain()
            if progress is not None and int(tp) != last_progress:
                last_progress = int(tp)
                progress(tp)
            nxt += period
            late = time.perf_counter() - nxt
            if late > 0:
                k = int(late // period) + 1
                skipped += k
                nxt += k * period
    wall = time.perf_counter() - t_start
    time.sleep(settle_s)
    drain()
    lat = client.latency_summary()
    vel = stats.get("velocity") or TickStats()
    summary = {
        "profile": profile.name,
        "mode": "lockstep" if lockstep else "real time",
        "duration_s": T,
        "rate_hz": rate,
        "wall_s": wall,
        "controls_sent": sent,
        "controls": prof.names,
        "ignored_columns": ignored,
        "ticks_received": vel.received,
        "first_tick": vel.first,
        "last_tick": vel.last,
        "gaps": vel.gaps,
        "restarts": vel.restarts,
        "start_tick": tick0,
        "per_key": {k: {"received": s.received, "gaps": s.gaps} for k, s in stats.items()},
        "latency_ms": lat,
        "errors": len(errors),
        "last_error": errors[-1].get("reason") if errors else None,
        "decode_errors": client.decode_errors,
        "dropped": client.dropped,
    }
    if not lockstep:
        summary["control_deadlines_skipped"] = skipped
    if recorder is not None:
        recorder.set_summary(summary)
    return summary


def format_summary(s: dict) -> str:
    """A small human-readable table of a drive summary."""
    lat = s["latency_ms"]

    def ms(v):
        return "-" if v is None else f"{v:.2f} ms"

    rows = [
        ("profile", s["profile"]), ("mode", s["mode"]),
        ("profile time", f"{s['duration_s']:.3g} s at {s['rate_hz']:g} Hz (wall {s['wall_s']:.2f} s)"),
        ("controls sent", f"{s['controls_sent']} ({', '.join(s['controls'])})"),
        ("ticks received", f"{s['ticks_received']} (ticks {s['first_tick']}..{s['last_tick']})"),
        ("gaps", str(s["gaps"])),
        ("latency p50 / p99", f"{ms(lat['p50_ms'])} / {ms(lat['p99_ms'])} (n={lat['n']}, max {ms(lat['max_ms'])})"),
        ("service errors", str(s["errors"]) + (f" (last: {s['last_error']})" if s["last_error"] else "")),
    ]
    if s["ignored_columns"]:
        rows.append(("not sent (service has no such control)", ", ".join(s["ignored_columns"])))
    if s.get("control_deadlines_skipped"):
        rows.append(("control deadlines skipped", str(s["control_deadlines_skipped"])))
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


__all__ = ["drive", "format_summary", "service_controls", "TickStats", "np"]
