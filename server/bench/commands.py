"""``granrom bench loop``, ``granrom bench stalls`` and ``granrom bench reliability`` (registered by
granrom.server.commands)."""
from __future__ import annotations

import argparse


def _configure_bench(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=10.0, help="wall time per case, s")
    p.add_argument("--particles", default="",
                   help="comma-separated particle counts for the fully reduced runtime, e.g. 1e3,1e4,1e5 "
                        "(empty: only the predict runtime)")
    p.add_argument("--scene", choices=("pile", "blade"), default="pile")
    p.add_argument("--model", help="model file (default: the shipped one, else a synthetic test model)")
    p.add_argument("--rate", type=float, default=60.0)
    p.add_argument("--adaptive", type=int, default=0, metavar="N",
                   help="also run the adaptive runtime with N pile particles (-1: its natural size, the packed "
                        "half-full hopper of the model's scene; default 0 = skip)")
    p.add_argument("--threads", type=int, default=0, help="numba threads of the loop thread (0: all)")
    p.add_argument("--priority", type=int, default=None,
                   help="SCHED_FIFO priority of the loop thread (0: normal; default: the service's loop_priority "
                        "default)")
    p.add_argument("--lock-memory", action="store_true", help="mlockall the process (as the service's lock_memory)")
    p.add_argument("--no-predict", action="store_true",
                   help="skip the predict-runtime case (e.g. a 10-minute run of the reduced cases only)")
    p.add_argument("--json", help="write the results here")


def _bench(args: argparse.Namespace) -> int:
    from granrom.server.bench.loop import main

    return main(args)


def _configure_stalls(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=60.0, help="probe duration, s")
    p.add_argument("--rate", type=float, default=60.0, help="tick rate, Hz")
    p.add_argument("--work-ms", type=float, default=4.0,
                   help="fixed work per tick, ms (the fully reduced tick at 1e5 particles: about 4)")
    p.add_argument("--priority", type=int, default=None,
                   help="SCHED_FIFO priority of the probe thread (default: the service's loop_priority)")
    p.add_argument("--json", help="write the result here")


def _stalls(args: argparse.Namespace) -> int:
    import json

    from tqdm import tqdm

    from granrom.server.settings import Settings
    from granrom.server.bench.stalls import format_table, run

    prio = Settings.model_fields["loop_priority"].default if args.priority is None else args.priority
    n = int(round(args.seconds * args.rate))
    with tqdm(total=n, unit="tick", desc="stall probe", leave=False) as bar:
        def progress(k, total):
            bar.n = k
            bar.refresh()

        res = run(args.seconds, args.rate, args.work_ms, prio, progress=progress)
    print(format_table(res))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
        print(f"wrote {args.json}")
    return 0


def _configure_reliability(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", help="write the results here")
    p.add_argument("--quick", action="store_true", help="short floods and a 20 s load run")
    p.add_argument("--seconds", type=float, help="load run duration, s (default 600, --quick 20)")
    p.add_argument("--particles", type=float, default=None,
                   help="load run in 'reduced' mode with this many particles (e.g. 1e5; default: predict mode)")
    p.add_argument("--only", default="", help="comma-separated kinds: zenoh,rest,fault,load (default all)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a service setting for the load case, e.g. loop_priority=10 (VALUE read as JSON, else "
                        "as a string; repeatable)")


def parse_settings(items: list[str]) -> dict:
    """``["loop_priority=10", "lock_memory=true"]`` -> ``{"loop_priority": 10, "lock_memory": True}``;
    each key must be a service setting."""
    from granrom.core.cli import parse_assignments
    from granrom.server.settings import Settings

    out = parse_assignments(items)
    for key in out:
        if key not in Settings.model_fields:
            raise ValueError(f"--set {key}: not a service setting (see granrom.server.settings.Settings)")
    return out


def _reliability(args: argparse.Namespace) -> int:
    import json

    from granrom.server.bench.reliability import run_all

    only = {k.strip() for k in args.only.split(",") if k.strip()} or None
    res = run_all(quick=args.quick, seconds=args.seconds,
                  particles=int(args.particles) if args.particles else None, only=only,
                  service_settings=parse_settings(args.set))
    print(f"\n{'case':62s} {'kind':6s} held")
    for c in res["cases"]:
        print(f"{c['name'][:62]:62s} {c['kind']:6s} {'yes' if c['held'] else 'NO'}")
    print(f"\n{res['held']}/{res['total']} held; missed deadlines over all timed cases: "
          f"{res['missed_deadlines_total']}; {res['wall_time_s']} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1, default=str)
        print(f"wrote {args.json}")
    return 0 if res["held"] == res["total"] else 1


def register(tree) -> None:
    tree.add("bench", "loop", help="loop tick time and jitter at 60 Hz, and zenoh control-to-output latency",
             configure=_configure_bench, handler=_bench)
    tree.add("bench", "stalls", help="can this machine hold 60 Hz? fixed work per tick, each slow tick "
             "classified (preempted, faulting, steal, blocked, cpu_slow)", configure=_configure_stalls, handler=_stalls)
    tree.add("bench", "reliability", help="bad input, faults and load against a real granrom serve",
             configure=_configure_reliability, handler=_reliability)
