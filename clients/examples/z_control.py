"""Send a sinusoidal control signal at a fixed rate and print the control-to-output latency.

    python -m granrom.clients.examples.z_control --connect tcp/127.0.0.1:7447 --name outlet_velocity
"""
from __future__ import annotations

import argparse
import math
import time

from granrom.clients import config
from granrom.clients.config import ConnectionConfig
from granrom.clients.session import GranromClient


def main(conf: ConnectionConfig, name: str = "outlet_velocity", mean: float = 0.25, amplitude: float = 0.2,
         period: float = 4.0, rate: float = 30.0, seconds: float = 5.0) -> dict:
    with GranromClient(conf, keys=("velocity",)) as c:
        c.wait_alive()
        t0 = time.perf_counter()
        nxt = t0
        while (t := time.perf_counter() - t0) < seconds:
            seq = c.send_control({name: mean + amplitude * math.sin(2 * math.pi * t / period)})
            nxt += 1.0 / rate
            time.sleep(max(0.0, nxt - time.perf_counter()))
        time.sleep(0.2)
        lat = c.latency_summary()
    print(f"sent {seq} controls; latency p50 {lat['p50_ms']} ms, p99 {lat['p99_ms']} ms (n={lat['n']})")
    return lat


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="z_control", description=__doc__.splitlines()[0])
    config.add_arguments(p)
    p.add_argument("--name", default="outlet_velocity", help="control name (the model's)")
    p.add_argument("--mean", type=float, default=0.25)
    p.add_argument("--amplitude", type=float, default=0.2)
    p.add_argument("--period", type=float, default=4.0, help="s")
    p.add_argument("--rate", type=float, default=30.0, help="Hz")
    p.add_argument("--seconds", type=float, default=5.0)
    a = p.parse_args()
    main(config.from_args(a), a.name, a.mean, a.amplitude, a.period, a.rate, a.seconds)
