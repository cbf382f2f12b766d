"""Shared zenoh connection arguments of every granrom client and example.

One set of options, in the style of zenoh-python's examples::

    --mode peer|client     zenoh session mode (default peer)
    --connect EP           endpoint to connect to (repeatable; default tcp/127.0.0.1:7447, or
                           GRANROM_ZENOH_CONNECT: a JSON list or comma-separated endpoints)
    --listen EP            endpoint to listen on (repeatable; peers only; default none)
    --instance NAME        service instance: keys granrom/<instance>/...
    --config FILE          a zenoh JSON5 config file (the flags above override it)

The connection settings themselves are :class:`granrom.core.connection.ConnectionConfig`, the
model the service's settings use too (one config builder, ``ConnectionConfig.zenoh_config``).
Multicast scouting is off: on loopback the endpoints are explicit, so a client never finds (or
disturbs) another engineer's service by accident.
"""
from __future__ import annotations

import argparse
import os

from granrom.core import wire
from granrom.core.connection import DEFAULT_ENDPOINT, ConnectionConfig, parse_endpoints

DEFAULT_CONNECT = DEFAULT_ENDPOINT
MODES = ("peer", "client")
"""The session modes a client may choose."""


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
        connect = parse_endpoints(os.environ.get("GRANROM_ZENOH_CONNECT")) or [DEFAULT_CONNECT]
    return ConnectionConfig(mode=args.mode, connect=list(connect), listen=list(args.listen or []),
                            instance=args.instance, config_file=args.zenoh_config)


__all__ = ["ConnectionConfig", "DEFAULT_CONNECT", "MODES", "add_arguments", "from_args"]
