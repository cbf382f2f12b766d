"""``zenoh`` cases: malformed inputs over zenoh, each at 60 Hz and as a flood (see the package doc).

The bench's zenoh session is the clients' :class:`~granrom.clients.session.GranromClient`
(:func:`granrom.server.testing.connect_client`, subscribed to :data:`LISTEN_KEYS`); floods use
its blocking publishers, so they are sent in full instead of dropped at the sender.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from granrom.core import wire
from granrom.server.bench.reliability.process import RSS_BOUND_MB, Case, ServiceProcess

LISTEN_KEYS = ("velocity", "error")
"""The outputs a reliability client follows: the velocity (control echo) and out/error."""


def wait_seq(client, seq: int, timeout: float = 10.0) -> bool:
    """True once the latest out/velocity frame echoes control ``seq``."""
    try:
        client.wait_for("velocity", lambda o: o.control_seq == seq, timeout)
        return True
    except TimeoutError:
        return False


def wait_new(client, key: str = "velocity", timeout: float = 10.0) -> bool:
    """True once an output on ``key`` arrives after this call."""
    n0 = client.received[key]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if client.received[key] > n0:
            return True
        time.sleep(0.02)
    return False


def error_snapshot(client) -> tuple[int, list[dict]]:
    """(out/error messages received so far, the last ones kept: their JSON objects)."""
    return client.received["error"], [o.data for o in client.history("error")]


def _patch(b: bytes, offset: int, new: bytes) -> bytes:
    return b[:offset] + new + b[offset + len(new):]


def bad_inputs(grid, names: list[str], ranges: dict[str, tuple[float, float]]) -> list[tuple[str, str, str, Callable[[], bytes]]]:
    """The malformed inputs: (name, key relative to the prefix, expected error kind, make payload).

    ``grid`` is the model's GridSpec, ``ranges`` the service's allowed control ranges.
    Payloads are built lazily (the oversized one is 64 MB).
    """
    nx, ny, _ = grid.shape
    vs = grid.voxel_size
    top = float(grid.origin[2] + 0.5 * grid.extent[2])
    good_map = np.full((nx, ny), top, dtype=np.float32)
    org = (float(grid.origin[0]), float(grid.origin[1]), 0.0)
    sp = (float(vs[0]), float(vs[1]), 0.0)

    def hm(a, origin=org, spacing=sp) -> bytes:
        return wire.encode_array(a, origin=origin, spacing=spacing)

    good = hm(good_map)
    name = names[0]
    lo, hi = ranges.get(name, (-1.0, 1.0))
    span = max(hi - lo, 1.0)

    def ctl(text: str) -> Callable[[], bytes]:
        return lambda: text.encode()

    def oversized() -> bytes:
        # a valid header for a (4097, 4097) float32 map: 64 MiB + 80 bytes, above the 64 MiB limit
        n = 4097
        head = wire.HEADER.pack(wire.MAGIC, wire.VERSION, 1, 2, n, n, 0, 0, 0, 0.0, 0, 0, n * n * 4, *org, *sp)
        return head + bytes(n * n * 4)

    nanmap = good_map.copy()
    nanmap[0, 0] = np.nan
    infmap = good_map.copy()
    infmap[-1, -1] = np.inf
    return [
        ("height_map.bad_magic", "in/height_map", "height_map", lambda: b"XXXX" + good[4:]),
        ("height_map.bad_version", "in/height_map", "height_map", lambda: _patch(good, 4, (7).to_bytes(2, "little"))),
        ("height_map.unknown_dtype", "in/height_map", "height_map", lambda: _patch(good, 6, bytes([9]))),
        ("height_map.float64", "in/height_map", "height_map", lambda: hm(good_map.astype(np.float64))),
        ("height_map.3d_shape", "in/height_map", "height_map", lambda: hm(good_map[..., None])),
        ("height_map.unused_shape_nonzero", "in/height_map", "height_map",
         lambda: _patch(good, 8 + 4 * 3, (5).to_bytes(4, "little"))),
        ("height_map.data_bytes_lie", "in/height_map", "height_map",
         lambda: _patch(good, 52, (len(good)).to_bytes(4, "little"))),
        ("height_map.truncated_header", "in/height_map", "height_map", lambda: good[:40]),
        ("height_map.truncated_data", "in/height_map", "height_map", lambda: good[:-3]),
        ("height_map.empty", "in/height_map", "height_map", lambda: b""),
        ("height_map.oversized_64MB", "in/height_map", "height_map", oversized),
        ("height_map.beyond_transport_limit_100MB", "in/height_map", None, lambda: bytes(100 << 20)),
        ("height_map.nan", "in/height_map", "height_map", lambda: hm(nanmap)),
        ("height_map.inf", "in/height_map", "height_map", lambda: hm(infmap)),
        ("height_map.nan_spacing", "in/height_map", "height_map", lambda: hm(good_map, spacing=(np.nan, sp[1], 0.0))),
        ("height_map.zero_spacing", "in/height_map", "height_map", lambda: hm(good_map, spacing=(0.0, 0.0, 0.0))),
        ("height_map.wrong_grid", "in/height_map", "height_map",
         lambda: hm(good_map[: max(1, nx // 2), :], origin=(org[0] + grid.extent[0], org[1], 0.0))),
        ("control.not_json", "in/control", "control", ctl("\xff\xfe not json")),
        ("control.nan", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": NaN}}}}')),
        ("control.inf", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": 1e999}}}}')),
        ("control.negative", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": {lo - 10 * span}}}}}')),
        ("control.huge", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": 1e300}}}}')),
        ("control.unknown_name", "in/control", "control", ctl('{"seq": 5, "controls": {"no_such_control": 0.1}}')),
        ("control.negative_seq", "in/control", "control", ctl(f'{{"seq": -1, "controls": {{"{name}": {lo}}}}}')),
        ("control.string_value", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": "0.1"}}}}')),
        ("control.deep_nesting", "in/control", "control", ctl("[" * 2000 + "]" * 2000)),
        ("control.too_long", "in/control", "control", ctl('{"seq": 5, "controls": {}, "t_sent": ' + "1" * 5000 + "}")),
        ("control.array_payload", "in/control", "control", lambda: good),
        # a valid JSON integer too large for a float64 (OverflowError in float(); killed the loop)
        ("control.400_digit_int", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": {"9" * 400}}}}}')),
        ("control.400_digit_t_sent", "in/control", "control", ctl('{"seq": 5, "controls": {}, "t_sent": ' + "9" * 400 + "}")),
        ("control.5000_digit_int", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": {"9" * 5000}}}}}')),
        # issue 16.8: controls without bounds (the loop dropped to 7 Hz at emitter_rate 1e9)
        ("control.emitter_rate_1e9", "in/control", "control", ctl('{"seq": 5, "controls": {"emitter_rate": 1e9}}')),
        ("control.emitter_x_1e6", "in/control", "control", ctl('{"seq": 5, "controls": {"emitter_x": 1e6}}')),
        # issue 16.4: puts on wildcard keys match every input subscription; sorted as unknown keys
        ("wildcard.in_star", "in/*", "other", ctl('{"seq": 5, "controls": {}}')),
        ("wildcard.in_double_star", "in/**", "other", ctl('{"seq": 5, "controls": {}}')),
        ("unknown_key.in_foo", "in/foo", "other", lambda: b"hello"),
        ("unknown_key.in_control_sub", "in/control/extra", "other", ctl('{"seq": 1, "controls": {}}')),
    ]


def _send(client, rel: str, payload: bytes, rate_hz: float, seconds: float,
          max_count: int | None = None) -> tuple[int, float]:
    """Publish ``payload`` at ``rate_hz`` for ``seconds`` (batched pacing); returns (sent, wall s)."""
    pub = client.publisher(rel, block=True)
    t0 = time.perf_counter()
    n = 0
    end = t0 + seconds
    while True:
        now = time.perf_counter()
        if now >= end or (max_count is not None and n >= max_count):
            break
        due = int((now - t0) * rate_hz) + 1
        while n < due and (max_count is None or n < max_count):
            pub.put(payload)
            n += 1
        nxt = t0 + n / rate_hz
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(min(d, 0.01))
    return n, time.perf_counter() - t0


def zenoh_input_cases(svc: ServiceProcess, client, grid, names, ranges, *,
                      seconds_60hz: float = 1.0, seconds_flood: float = 1.0, flood_hz: float = 10_000.0,
                      big_flood_count: int = 20, only: str | None = None, log=print) -> list[Case]:
    """Each bad input at 60 Hz and as a flood; see the package docstring for what 'held' means.
    ``client``: an open GranromClient following :data:`LISTEN_KEYS` of the service."""
    cases = []
    good_seq = 4242
    lo, hi = ranges.get(names[0], (0.0, 1.0))
    good_val = float(np.clip(0.5 * (lo + hi), lo, hi))
    client.publish("in/control", wire.encode_control(good_seq, {names[0]: good_val}), block=True)
    if not wait_seq(client, good_seq, 15.0):
        return [Case("zenoh.setup", "zenoh", False, {"error": "the service did not echo a good control"})]
    for name, rel, kind, make in bad_inputs(grid, names, ranges):
        if only and only not in name:
            continue
        payload = make()
        big = len(payload) > 1 << 20
        for style, rate, secs in (("60Hz", 60.0, seconds_60hz), ("flood", flood_hz, seconds_flood)):
            st0 = svc.status()
            ne0, _ = error_snapshot(client)
            rss0 = svc.rss()
            cap = big_flood_count if big else None
            if big and style == "60Hz":
                cap = max(2, int(min(secs * 60, big_flood_count)))
            sent, wall = _send(client, rel, payload, rate, secs, max_count=cap)
            # keep the watchdog quiet and prove good input still gets through after the bad one
            good_seq += 1
            client.publish("in/control", wire.encode_control(good_seq, {names[0]: good_val}), block=True)
            through = wait_seq(client, good_seq, 10.0)
            time.sleep(0.2)
            st1 = svc.status()
            ne1, errs = error_snapshot(client)
            rss1 = svc.rss()
            if kind is None:  # beyond the transport's message limit: dropped, never buffered
                rej = sum(st1["inputs"]["rejected"].values()) - sum(st0["inputs"]["rejected"].values())
                rcv = sum(st1["inputs"]["received"].values()) - sum(st0["inputs"]["received"].values()) - 1
                held = bool(svc.live() and through and (rss1 - rss0) < RSS_BOUND_MB)
                d = dict(style=style, key=rel, payload_bytes=len(payload), sent=sent, received=rcv,
                         dropped_by_transport=True, good_control_after=through,
                         missed_deadlines=st1["missed_deadlines"] - st0["missed_deadlines"],
                         rss_mb_before=round(rss0, 1), rss_mb_after=round(rss1, 1))
                cases.append(Case(f"zenoh.{name}.{style}", "zenoh", held, d))
                log(f"  {'held' if held else 'FAILED'}  zenoh.{name}.{style}: sent {sent}, {rcv} reached the loop, "
                    f"good control after: {through}, rss {rss0:.0f}->{rss1:.0f} MB")
                continue
            rej = st1["inputs"]["rejected"].get(kind, 0) - st0["inputs"]["rejected"].get(kind, 0)
            rcv = st1["inputs"]["received"].get(kind, 0) - st0["inputs"]["received"].get(kind, 0)
            mine = [e for e in errs[max(0, len(errs) - (ne1 - ne0)):] if e.get("kind") == kind] if ne1 > ne0 else []
            reason = mine[-1]["reason"] if mine else None
            controls_kept = abs(st1["inputs"]["controls"].get(names[0], np.nan) - good_val) < 1e-9
            missed = st1["missed_deadlines"] - st0["missed_deadlines"]
            if kind == "control":
                rcv -= 1  # the good control sent after the bad ones
            held = bool(svc.live() and rej >= 1 and rej == rcv and (ne1 - ne0) >= 1 and reason
                        and through and controls_kept and (rss1 - rss0) < RSS_BOUND_MB)
            d = dict(style=style, key=rel, payload_bytes=len(payload), sent=sent, send_rate_hz=round(sent / wall, 1),
                     received=rcv, rejected=rej, out_error_messages=ne1 - ne0, reason=reason,
                     good_control_after=through, controls_kept=controls_kept, missed_deadlines=missed,
                     rss_mb_before=round(rss0, 1), rss_mb_after=round(rss1, 1))
            cases.append(Case(f"zenoh.{name}.{style}", "zenoh", held, d))
            log(f"  {'held' if held else 'FAILED'}  zenoh.{name}.{style}: sent {sent} at {d['send_rate_hz']} Hz, "
                f"rejected {rej}/{rcv} received, {ne1 - ne0} on out/error, missed {missed}, "
                f"rss {rss0:.0f}->{rss1:.0f} MB; {reason}")
    return cases
