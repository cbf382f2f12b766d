"""Print the service's status (the q/status queryable) and exit.

    python -m granrom.clients.examples.z_status --connect tcp/127.0.0.1:7447
"""
from __future__ import annotations

import argparse
import json

from granrom.clients import config
from granrom.clients.config import ConnectionConfig
from granrom.clients.session import GranromClient


def main(conf: ConnectionConfig, timeout: float = 5.0) -> dict:
    with GranromClient(conf, keys=()) as c:
        c.wait_alive(timeout)
        st = c.status(timeout)
    print(json.dumps({k: st.get(k) for k in ("scene", "model", "mode", "tick", "sim_time", "lockstep",
                                             "missed_deadlines", "work_ms")}, indent=2))
    return st


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="z_status", description=__doc__.splitlines()[0])
    config.add_arguments(p)
    p.add_argument("--timeout", type=float, default=5.0)
    a = p.parse_args()
    main(config.from_args(a), a.timeout)
