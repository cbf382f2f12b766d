"""``granrom zenoh router``: a zenoh router for deployments beyond loopback (docs/security.md).

The router is zenoh's own, run by the ``eclipse-zenoh`` package that granrom installs anyway
(zenohd is a separate download): its configuration file carries authentication
(``transport/auth/usrpwd``), access control (``access_control``) and TLS settings; the command
adds the listen endpoints given on the command line and scouting off, then runs until SIGINT or
SIGTERM. Relative paths inside the file (the ``users.txt`` dictionary, certificates) are taken
relative to the configuration file.
"""
from __future__ import annotations

import json
import os
import signal
import threading
from pathlib import Path


def open_router(config_file: str | os.PathLike | None, listen: list[str] | None = None):
    """Open a zenoh session in router mode from ``config_file`` (JSON5); returns the session."""
    import zenoh

    if config_file is not None:
        path = Path(config_file).resolve()
        if not path.is_file():
            raise FileNotFoundError(f"zenoh config file {path} not found")
        here = os.getcwd()
        os.chdir(path.parent)  # zenoh resolves relative paths in the file against the cwd
        try:
            c = zenoh.Config.from_file(str(path))
            c.insert_json5("mode", json.dumps("router"))
            if listen:
                c.insert_json5("listen/endpoints", json.dumps(list(listen)))
            c.insert_json5("scouting/multicast/enabled", "false")
            return zenoh.open(c)
        finally:
            os.chdir(here)
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("router"))
    c.insert_json5("listen/endpoints", json.dumps(list(listen or ["tcp/127.0.0.1:7447"])))
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def _configure(p) -> None:
    p.add_argument("--config", help="zenoh JSON5 config (auth, access control, TLS), e.g. "
                                    "docs/examples/zenoh/router-acl.json5")
    p.add_argument("--listen", action="append", metavar="EP", help="listen endpoint (repeatable; overrides the file)")


def _run(args) -> int:
    session = open_router(args.config, args.listen)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"zenoh router up (config {args.config or 'default'}); Ctrl-C to stop", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return 0


def register(tree) -> None:
    tree.add("zenoh", "router", help="run a zenoh router (authentication, access control, TLS from a config file)",
             configure=_configure, handler=_run)
