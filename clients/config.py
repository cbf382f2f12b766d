"""Shared zenoh connection arguments of every granrom client and example.

One set of options, in the style of zenoh-python's examples::

    --mode peer|client     zenoh session mode (default peer)
    --connect EP           endpoint to connect to (repeatable; default tcp/127.0.0.1:7447)
    --listen EP            endpoint to listen on (repeatable; peers only; default none)
    --instance NAME        service instance: keys granrom/<instance>/...
    --config FILE          a zenoh JSON5 config file (the flags above override it)

Multicast scouting is off: on loopback the endpoints are explicit, so a client never finds (or
disturbs) another engineer's service by accident.
"""
from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass, field

from granrom.core import wire

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
MODES = ("peer", "client")


@dataclass
class ConnectionConfig:
    """Where and how a client connects.

    Attributes:
        mode: ``"peer"`` (talk directly to the service's peer) or ``"client"`` (through a router
            or peer given in ``connect``).
        connect: zenoh endpoints to connect to, e.g. ``["tcp/127.0.0.1:7447"]``.
        listen: endpoints to listen on (peer mode only).
        instance: the service instance name (keys ``<prefix>/<instance>/...``).
        prefix: key prefix (default ``granrom``).
        config_file: optional zenoh JSON5 configuration to start from.
        multicast: enable multicast scouting (off by default).
    """

    mode: str = "peer"
    connect: list[str] = field(default_factory=lambda: [DEFAULT_CONNECT])
    listen: list[str] = field(default_factory=list)
    instance: str = wire.DEFAULT_INSTANCE
    prefix: str = wire.DEFAULT_PREFIX
    config_file: str | None = None
    multicast: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"zenoh mode must be one of {MODES}, got {self.mode!r}")
        if self.mode == "client" and not self.connect:
            raise ValueError("zenoh client mode needs at least one --connect endpoint")
        if self.mode == "client" and self.listen:
            raise ValueError("zenoh client mode cannot --listen; use --mode peer")
        for ep in list(self.connect) + list(self.listen):
            if "/" not in ep:
                raise ValueError(f"zenoh endpoint {ep!r} must look like tcp/127.0.0.1:7447")
        self.keys = wire.Keys(self.instance, self.prefix)  # validates the names

    def zenoh_config(self):
        """A ``zenoh.Config`` for this connection."""
        import zenoh

        c = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        c.insert_json5("mode", json.dumps(self.mode))
        c.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.mode == "peer":
            c.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        c.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.multicast)))
        return c


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the shared connection options to ``p``."""
    g = p.add_argument_group("zenoh connection")
    g.add_argument("--mode", "-m", choices=MODES, default="peer", help="zenoh session mode (default peer)")
    g.add_argument("--connect", "-e", action="append", metavar="EP",
                   help=f"endpoint to connect to (repeatable; default {DEFAULT_CONNECT}, or GRANROM_ZENOH_CONNECT)")
    g.add_argument("--listen", "-l", action="append", metavar="EP", help="endpoint to listen on (peer mode; repeatable)")
    g.add_argument("--instance", default=os.environ.get("GRANROM_INSTANCE", wire.DEFAULT_INSTANCE),
                   help="service instance (keys granrom/<instance>/...)")
    g.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file to start from")


def from_args(args: argparse.Namespace) -> ConnectionConfig:
    """The :class:`ConnectionConfig` described by parsed :func:`add_arguments` options."""
    connect = args.connect
    if not connect:
        env = os.environ.get("GRANROM_ZENOH_CONNECT")
        connect = [e for e in env.split(",") if e] if env else [DEFAULT_CONNECT]
    return ConnectionConfig(mode=args.mode, connect=list(connect), listen=list(args.listen or []),
                            instance=args.instance, config_file=args.zenoh_config)
