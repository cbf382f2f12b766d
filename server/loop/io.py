"""The loop's view of the network: a small interface the zenoh bridge implements.

Keeping the loop behind this interface lets it run without zenoh (REST only, benchmarks) and
keeps every zenoh call in one module (granrom.server.loop.bridge).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class Oversized:
    """Stands in for an input payload that was larger than its key's limit
    (:data:`granrom.core.wire.INPUT_LIMITS`); the bytes were never copied."""

    nbytes: int
    limit: int


class PendingQuery(Protocol):
    """A query received by a queryable, answered from the loop thread."""

    kind: str            # "status" or "step"
    payload: bytes | None

    def reply(self, payload: bytes) -> None: ...

    def reply_err(self, payload: bytes) -> None: ...


class LoopIO(Protocol):
    is_open: bool

    def poll_inputs(self) -> list[tuple[str, "bytes | Oversized"]]:
        """Inputs received since the last poll, as (key relative to the prefix, payload);
        never blocks. Each input key keeps only its latest values (ring buffer). A payload over
        its key's limit comes as :class:`Oversized` (not copied); unknown keys may come with an
        empty payload (only the key matters)."""

    def poll_queries(self) -> list[PendingQuery]: ...

    def publish(self, rel_key: str, payload: bytes) -> None:
        """Publish an output (non-blocking; dropped under congestion)."""


class NullIO:
    """No network: nothing comes in, outputs go nowhere."""

    is_open = False

    def poll_inputs(self) -> list[tuple[str, bytes]]:
        return []

    def poll_queries(self) -> list:
        return []

    def publish(self, rel_key: str, payload: bytes) -> None:
        pass


class MemoryIO:
    """In-memory LoopIO for unit tests: ``feed(rel_key, payload)``; outputs in ``published``."""

    is_open = True

    def __init__(self, keep: int = 1000) -> None:
        import collections
        import threading

        self._lock = threading.Lock()
        self._inputs: list[tuple[str, bytes]] = []
        self._queries: list = []
        self.published: collections.deque = collections.deque(maxlen=keep)

    def feed(self, rel_key: str, payload: bytes) -> None:
        with self._lock:
            self._inputs.append((rel_key, payload))

    def feed_query(self, q) -> None:
        with self._lock:
            self._queries.append(q)

    def poll_inputs(self):
        with self._lock:
            out, self._inputs = self._inputs, []
        return out

    def poll_queries(self):
        with self._lock:
            out, self._queries = self._queries, []
        return out

    def publish(self, rel_key: str, payload: bytes) -> None:
        self.published.append((rel_key, payload))

    def of(self, rel_key: str) -> list[bytes]:
        return [p for k, p in list(self.published) if k == rel_key]
