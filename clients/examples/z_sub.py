"""Subscribe to the service's outputs and print one line per received frame.

    python -m granrom.clients.examples.z_sub --connect tcp/127.0.0.1:7447 --count 20
"""
from __future__ import annotations

import argparse

import numpy as np

from granrom.clients import config
from granrom.clients.config import ConnectionConfig
from granrom.clients.session import DATA_KEYS, GranromClient


def main(conf: ConnectionConfig, count: int = 20, timeout: float = 10.0) -> int:
    n = 0
    with GranromClient(conf, keys=DATA_KEYS) as c:
        for o in c.outputs(timeout=timeout):
            a = np.asarray(o.data)
            print(f">> [{o.key:<11}] tick {o.tick:>6} t={o.sim_time:8.3f} s seq {o.control_seq:>5} "
                  f"shape {a.shape} max|x| {float(np.abs(a).max()) if a.size else 0.0:.4g}")
            n += 1
            if n >= count:
                break
    return n


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="z_sub", description=__doc__.splitlines()[0])
    config.add_arguments(p)
    p.add_argument("--count", type=int, default=20)
    a = p.parse_args()
    main(config.from_args(a), a.count)
