"""The service's zenoh session: subscribers, publishers, queryables, liveliness (zenoh 1.x).

Implements :class:`granrom.server.loop.io.LoopIO`. No work happens in zenoh callbacks: every
input and query lands in a ``zenoh.handlers.RingChannel`` (bounded, latest wins, never blocks
the network, filled without the GIL, so a control put before a lockstep step query is in its ring
when the query is answered) that the loop thread drains with ``try_recv``. A put on a wildcard
key such as ``in/*`` matches every input subscription: such samples are recognised by their key
when drained and reported as unknown keys, and the control ring is large
(``INPUT_RINGS``), so a wildcard flood of up to about a thousand samples per tick cannot evict
the latest real control (a 3 kHz flood is 50 per tick; with a ring of 8 only 15-21 % of good
controls were applied). Outputs are declared publishers with
``CongestionControl.DROP`` and ``Priority.REAL_TIME`` (status and errors: ``DATA_HIGH``).
Everything is undeclared before ``session.close()``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

from granrom.core import wire
from granrom.core.connection import ConnectionConfig
from granrom.server.loop.io import Oversized

log = logging.getLogger("granrom.server.zenoh")

OUTPUT_KEYS = ("out/velocity", "out/density", "out/surface", "out/blade_force")
EVENT_KEYS = ("out/status", "out/error")
INPUT_RINGS = {"in/control": 1024, "in/height_map": 4}
"""Ring sizes per input key: each key has its own ring, so a flood on one key (or on unknown
keys) cannot push another key's latest value out."""
OTHER_RING = 4
MAX_MESSAGE_BYTES = wire.MAX_PAYLOAD_BYTES + (1 << 20)
"""Largest zenoh message a session of the service accepts (bytes): the wire's 64 MiB array limit
plus a margin, so an oversized payload is still received and rejected with a reason, while a
bigger one is dropped by the transport and never buffered."""
QUERY_RING = 16


def bridge_config(conn: ConnectionConfig):
    """The service session's ``zenoh.Config``: ``conn`` (mode, endpoints, multicast scouting)
    with the received message size bounded to :data:`MAX_MESSAGE_BYTES` (zenoh's default is
    1 GiB): a flood of huge payloads on a ring of n samples then holds at most n times this."""
    return conn.zenoh_config(max_message_size=MAX_MESSAGE_BYTES)


@dataclass
class _Query:
    """A received query, answered (once) from the loop thread."""

    kind: str
    payload: bytes | None
    _q: object
    _key: str

    def reply(self, payload: bytes) -> None:
        try:
            self._q.reply(self._key, payload)
        finally:
            self._finish()

    def reply_err(self, payload: bytes) -> None:
        try:
            self._q.reply_err(payload)
        finally:
            self._finish()

    def _finish(self) -> None:
        drop = getattr(self._q, "drop", None)
        if drop is not None:
            drop()
        self._q = None


class ZenohBridge:
    """Opens the session and declares everything under ``keys.base``.

    Args:
        keys: the instance's key names.
        config: a zenoh.Config (see :func:`bridge_config`).
    """

    def __init__(self, keys: wire.Keys, config) -> None:
        import zenoh

        self.keys = keys
        self._zenoh = zenoh
        self.session = zenoh.open(config)
        self._undeclare: list = []
        try:
            self._inputs = [(rel, self.session.declare_subscriber(keys.key(rel), zenoh.handlers.RingChannel(n)))
                            for rel, n in INPUT_RINGS.items()]
            # everything else under in/ (reported as unknown keys)
            self._inputs.append(("*", self.session.declare_subscriber(keys.inputs_wildcard,
                                                                        zenoh.handlers.RingChannel(OTHER_RING))))
            self._undeclare.extend(sub for _, sub in self._inputs)
            self._pubs = {}
            for rel in OUTPUT_KEYS:
                self._pubs[rel] = self.session.declare_publisher(
                    keys.key(rel), congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.REAL_TIME)
            for rel in EVENT_KEYS:
                self._pubs[rel] = self.session.declare_publisher(
                    keys.key(rel), congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.DATA_HIGH)
            self._undeclare.extend(self._pubs.values())
            self._queries = {
                "status": self.session.declare_queryable(keys.query_status, zenoh.handlers.RingChannel(QUERY_RING)),
                "step": self.session.declare_queryable(keys.query_step, zenoh.handlers.RingChannel(QUERY_RING)),
            }
            self._undeclare.extend(self._queries.values())
            self._token = self.session.liveliness().declare_token(keys.alive)
            self._undeclare.append(self._token)
        except BaseException:
            self.close()
            raise
        self.is_open = True
        self._base = keys.base + "/"
        self.dropped_inputs = 0

    # -- LoopIO ----------------------------------------------------------------------------
    def poll_inputs(self) -> list[tuple[str, bytes]]:
        out = []
        for which, sub in self._inputs:
            while True:
                s = sub.try_recv()
                if s is None:
                    break
                k = str(s.key_expr)
                rel = k[len(self._base):] if k.startswith(self._base) else k
                if which == "*":
                    if rel not in INPUT_RINGS:  # known keys come through their own ring
                        out.append((rel, b""))  # an unknown key: its payload is not needed
                    continue
                if rel != which:
                    continue  # a wildcard put (in/*, in/**) that matched this key: the "*" ring reports it
                n = len(s.payload)  # no copy
                limit = wire.INPUT_LIMITS.get(rel, wire.MAX_PAYLOAD_BYTES)
                out.append((rel, Oversized(n, limit) if n > limit else s.payload.to_bytes()))
        return out

    def poll_queries(self) -> list[_Query]:
        out = []
        for kind, qa in self._queries.items():
            while True:
                q = qa.try_recv()
                if q is None:
                    break
                p = q.payload
                out.append(_Query(kind, None if p is None else p.to_bytes(), q, str(q.key_expr)))
        return out

    def publish(self, rel_key: str, payload: bytes) -> None:
        pub = self._pubs.get(rel_key)
        if pub is None:
            raise KeyError(f"no publisher for {rel_key!r}")
        pub.put(payload)

    # -- shutdown --------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare every entity, then close the session (idempotent)."""
        self.is_open = False
        for e in reversed(self._undeclare):
            try:
                e.undeclare()
            except Exception:  # pragma: no cover
                log.debug("undeclare failed", exc_info=True)
        self._undeclare = []
        s = getattr(self, "session", None)
        if s is not None:
            try:
                s.close()
            except Exception:  # pragma: no cover
                log.debug("session close failed", exc_info=True)
            self.session = None
