"""``granrom campaign SCENE --runs N --out DIR [--workers W] [--scheduler ADDR] [--profile P]``."""
from __future__ import annotations

import argparse
import json

import numpy as np


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", choices=["pile", "blade"])
    p.add_argument("--out", required=True, help="campaign folder (resumes if it exists)")
    p.add_argument("--profile", default="standard", help="quick | standard (see docs/campaign.md)")
    p.add_argument("--runs", type=int, default=None, help="number of discharge/push runs (profile default)")
    p.add_argument("--initial", type=int, default=None, help="pile: number of initial states")
    p.add_argument("--scale", type=float, default=None, help="scene scale (profile default)")
    p.add_argument("--duration", type=float, default=None, help="seconds per run (profile default)")
    p.add_argument("--transient", type=float, default=None,
                   help="seconds discarded at the start of each run before sampling (profile default)")
    p.add_argument("--sample-time", type=float, default=None,
                   help="seconds of snapshots averaged into one sample (profile default; pile 1 s, blade 1/6 s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: cores)")
    p.add_argument("--scheduler", default=None, help="dask.distributed scheduler, e.g. tcp://host:8786")
    p.add_argument("--plan-only", action="store_true", help="write the manifest and print the plan, run nothing")
    p.add_argument("--no-progress", action="store_true")


def _run(args: argparse.Namespace) -> int:
    from granrom.core.campaign.runner import Campaign
    from granrom.core.campaign.plans import plan, profile, profile_dict

    over = {"runs": args.runs, "scale": args.scale, "duration": args.duration, "transient": args.transient,
            "sample_time": args.sample_time}
    if args.transient is not None and not (np.isfinite(args.transient) and args.transient >= 0):
        raise SystemExit(f"--transient must be a finite number >= 0 s, got {args.transient}")
    if args.sample_time is not None and not (np.isfinite(args.sample_time) and args.sample_time > 0):
        raise SystemExit(f"--sample-time must be a finite number > 0 s, got {args.sample_time}")
    if args.scene == "pile":
        over["n_initial"] = args.initial
    prof = profile(args.scene, args.profile, **over)
    specs = plan(args.scene, prof, seed=args.seed)
    camp = Campaign(args.out, specs, meta={"scene": args.scene, f"seed{args.seed}": {
        "profile": args.profile, "settings": profile_dict(prof)}})
    todo = camp.todo()
    print(f"campaign {args.scene} ({args.profile}): {len(specs)} runs planned, {len(todo)} to do, in {args.out}")
    if args.plan_only:
        print(json.dumps(camp.summary()))
        return 0
    summary = camp.run(workers=args.workers, scheduler=args.scheduler, progress=not args.no_progress)
    print(json.dumps(summary))
    return 0 if summary["failed"] == 0 else 1


def register(tree) -> None:
    tree.add("campaign", help="run a resumable training-data campaign of resolved DEM runs",
             configure=_configure, handler=_run)
