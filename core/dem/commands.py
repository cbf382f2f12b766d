"""`granrom validate dem` and `granrom bench dem` (handlers import lazily)."""
from __future__ import annotations

import argparse
import json


def _validate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="write {'tests': [...]} here")
    p.add_argument("--only", default="", help="comma-separated subset of: hertz, restitution, oblique, "
                   "sliding, rolling, momentum, tunnelling, settled, resting, rejected, resting_bench (the "
                   "benchmark's 5,000 bed held 6,000 steps at the accepted step)")


def _validate(args: argparse.Namespace) -> int:
    from granrom.core.dem import validate as V

    names = [s for s in args.only.split(",") if s]
    unknown = set(names) - set(V.SUITE)
    if unknown:
        raise ValueError(f"unknown validation test(s): {', '.join(sorted(unknown))}")
    rows = V.run_all(names or None)
    print(V.format_table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"tests": rows}, f, indent=2)
    failed = sum(not r["passed"] for r in rows)
    print(f"{len(rows) - failed}/{len(rows)} passed")
    return 1 if failed else 0


def _ints(s: str) -> list[int]:
    try:
        return [int(v) for v in s.split(",") if v]
    except ValueError:
        raise ValueError(f"expected comma-separated integers, got {s!r}") from None


def _bench_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", default="5000,20000", help="particle counts (comma-separated)")
    p.add_argument("--threads", default="1,2", help="thread counts (comma-separated)")
    p.add_argument("--steps", type=int, default=2000, help="timed steps per case")
    p.add_argument("--vs-lammps", action="store_true", help="also time LAMMPS GRANULAR on the same states")
    p.add_argument("--cache", default=".cache/bench_dem", help="folder for the settled beds")
    p.add_argument("--repeat", type=int, default=1,
                   help="time each case this many times (engines interleaved) and keep the fastest run")
    p.add_argument("--wait-policy", choices=("active", "passive"), default="active",
                   help="OpenMP wait policy of the timed granrom processes (default active: the bench "
                        "times dedicated cores; granrom itself defaults to passive)")
    p.add_argument("--case", default="settled,collapse", help="cases (comma-separated): settled, collapse (first 0.3 s), flowing (the collapse after 0.5 s)")
    p.add_argument("--skin", type=float, default=None, help="Verlet skin of both engines, m (default 0.02)")
    p.add_argument("--skin-steps", type=int, default=None, metavar="K",
                   help="granrom's speed-scaled skins: a row at speed |v| gets the half skin max(skin/2, |v| K dt) "
                        "at each build, up to 2 skins (default: the engine's default, 100; 0: one skin for all "
                        "rows, as LAMMPS)")
    p.add_argument("--json", metavar="FILE", help="write the results here")


def _bench(args: argparse.Namespace) -> int:
    from granrom.core.dem import bench

    res = bench.run(_ints(args.n), _ints(args.threads), args.steps, args.vs_lammps, args.cache, args.repeat,
                    args.wait_policy, tuple(c for c in args.case.split(",") if c),
                    args.skin if args.skin is not None else bench.SKIN,
                    bench.SKIN_STEPS if args.skin_steps is None else (args.skin_steps or None))
    print(bench.format_table(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


def register(tree) -> None:
    tree.add("validate", "dem", help="DEM engine vs theory (Chung & Ooi 1-4, sliding, rolling, conservation)",
             configure=_validate_args, handler=_validate)
    tree.add("bench", "dem", help="DEM particle-steps/s on a settled polydisperse bed and its collapse (optionally vs LAMMPS)",
             configure=_bench_args, handler=_bench)
