"""Co-simulation in lockstep: set a control, advance N ticks, read the fields of each tick.

    granrom serve --lockstep &
    python -m granrom.clients.examples.z_step --connect tcp/127.0.0.1:7447 --ticks 10
"""
from __future__ import annotations

import argparse

import numpy as np

from granrom.clients import config
from granrom.clients.config import ConnectionConfig
from granrom.clients.session import GranromClient


def main(conf: ConnectionConfig, ticks: int = 10, name: str = "outlet_velocity", value: float = 0.3) -> list[dict]:
    rows = []
    with GranromClient(conf, keys=("velocity", "surface"), realtime=False) as c:
        c.wait_alive()
        for _ in range(ticks):
            seq = c.send_control({name: value})
            r = c.step(1)
            v = c.latest("velocity")
            rows.append({"tick": r["tick"], "sim_time": r["sim_time"], "applied_seq": v.control_seq, "sent_seq": seq,
                         "mean_speed": float(np.linalg.norm(v.data, axis=-1).mean())})
            print(f"tick {r['tick']:>5} t={r['sim_time']:.3f} s applied seq {v.control_seq} "
                  f"mean speed {rows[-1]['mean_speed']:.4f} m/s")
    return rows


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="z_step", description=__doc__.splitlines()[0])
    config.add_arguments(p)
    p.add_argument("--ticks", type=int, default=10)
    p.add_argument("--name", default="outlet_velocity")
    p.add_argument("--value", type=float, default=0.3)
    a = p.parse_args()
    main(config.from_args(a), a.ticks, a.name, a.value)
