"""Zenoh connection settings shared by the service and its clients, and the one config builder.

    conn = ConnectionConfig(mode="peer", connect=["tcp/127.0.0.1:7447"])
    session = zenoh.open(conn.zenoh_config())

The service (``granrom.server.settings.Settings``: ``zenoh_mode``, ``zenoh_listen``,
``zenoh_connect``, ``zenoh_multicast``, ``instance``, ``key_prefix``) and every client
(``granrom.clients.config``) describe their session with :class:`ConnectionConfig`; endpoint
lists from the environment (``GRANROM_ZENOH_CONNECT``, ``GRANROM_ZENOH_LISTEN``) are read by
:func:`parse_endpoints`, which takes both forms: a JSON list (``'["tcp/10.0.0.2:7447"]'``) or
comma-separated endpoints (``tcp/10.0.0.2:7447,tcp/10.0.0.3:7447``).

Multicast scouting is off by default: on loopback the endpoints are explicit, so a session never
finds (or disturbs) another engineer's service by accident.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from granrom.core import wire

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""The service's default peer endpoint (and the clients' default to connect to)."""
MODES = ("peer", "client", "router")


def parse_endpoints(value) -> list[str]:
    """Endpoints from a list, a JSON list string or a comma-separated string (blanks dropped).

    >>> parse_endpoints('["tcp/a:1", "tcp/b:2"]') == parse_endpoints("tcp/a:1, tcp/b:2") == ["tcp/a:1", "tcp/b:2"]
    True
    """
    if value is None:
        return []
    if isinstance(value, str):
        s = value.strip()
        if s.startswith("["):
            try:
                value = json.loads(s)
            except json.JSONDecodeError as exc:
                raise ValueError(f"endpoint list {value!r} is not valid JSON: {exc}") from None
        else:
            value = s.split(",")
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"endpoints must be a list or a comma-separated string, got {type(value).__name__}")
    out = [str(e).strip() for e in value if str(e).strip()]
    for ep in out:
        if "/" not in ep:
            raise ValueError(f"zenoh endpoint {ep!r} must look like {DEFAULT_ENDPOINT}")
    return out


@dataclass
class ConnectionConfig:
    """Where and how a zenoh session connects.

    Attributes:
        mode: ``"peer"`` (talk directly to other peers), ``"client"`` (through a router or peer
            given in ``connect``) or ``"router"``.
        connect: zenoh endpoints to connect to, e.g. ``["tcp/127.0.0.1:7447"]``.
        listen: endpoints to listen on (peer and router mode only).
        instance: the service instance name (keys ``<prefix>/<instance>/...``).
        prefix: key prefix (default ``granrom``).
        config_file: optional zenoh JSON5 configuration to start from.
        multicast: enable multicast scouting (off by default).
    """

    mode: str = "peer"
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    listen: list[str] = field(default_factory=list)
    instance: str = wire.DEFAULT_INSTANCE
    prefix: str = wire.DEFAULT_PREFIX
    config_file: str | None = None
    multicast: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"zenoh mode must be one of {MODES}, got {self.mode!r}")
        self.connect = parse_endpoints(self.connect)
        self.listen = parse_endpoints(self.listen)
        if self.mode == "client" and not self.connect:
            raise ValueError("zenoh client mode needs at least one connect endpoint (e.g. tcp/127.0.0.1:7447)")
        if self.mode == "client" and self.listen:
            raise ValueError("zenoh client mode cannot listen; use peer mode")
        self.keys = wire.Keys(self.instance, self.prefix)  # validates the names

    def zenoh_config(self, max_message_size: int | None = None):
        """A ``zenoh.Config`` for this connection. ``max_message_size`` (bytes) bounds what one
        received message may occupy (zenoh's default is 1 GiB; the service sets its wire limit)."""
        import zenoh

        c = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        c.insert_json5("mode", json.dumps(self.mode))
        if self.mode != "client":
            c.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        c.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        c.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.multicast)))
        if max_message_size is not None:
            c.insert_json5("transport/link/rx/max_message_size", json.dumps(int(max_message_size)))
        return c


__all__ = ["ConnectionConfig", "DEFAULT_ENDPOINT", "MODES", "parse_endpoints"]
