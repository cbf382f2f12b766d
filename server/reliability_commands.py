"""``granrom bench reliability`` (registered by granrom.server.commands)."""
from __future__ import annotations

import argparse


def _configure(p: argparse.ArgumentParser) -> None:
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
    import json

    from granrom.server.settings import Settings

    out = {}
    for it in items:
        key, sep, val = it.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set expects KEY=VALUE, got {it!r}")
        if key not in Settings.model_fields:
            raise ValueError(f"--set {key}: not a service setting (see granrom.server.settings.Settings)")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


def _run(args: argparse.Namespace) -> int:
    import json

    from granrom.server.reliability import run_all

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
    tree.add("bench", "reliability", help="bad input, faults and load against a real granrom serve (issue 8)",
             configure=_configure, handler=_run)
