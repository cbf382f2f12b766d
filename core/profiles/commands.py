"""``granrom profiles list|show``: the built-in and held-out control profiles, and exporting
one to a CSV/JSON file that ``--profile`` reads back (docs/profiles.md)."""
from __future__ import annotations

import argparse
import json


def _list(args: argparse.Namespace) -> int:
    from granrom.core.profiles import ALIASES, BUILTIN

    for name in sorted(BUILTIN):
        al = sorted(k for k, v in ALIASES.items() if v == name)
        doc = (BUILTIN[name].__doc__ or "").strip().splitlines()[0]
        print(f"{name:22s} {doc}" + (f" (aliases: {', '.join(al)})" if al else ""))
    print(f"{'heldout-pile-S-K':22s} held-out pile profile K of generator seed S (granrom.core.profiles.heldout)")
    print(f"{'heldout-blade-S-K':22s} held-out blade trajectory K of generator seed S")
    return 0


def _configure_show(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", help="a built-in profile, heldout-pile-S-K / heldout-blade-S-K, or a CSV/JSON file")
    p.add_argument("--scale", type=float, default=None,
                   help="scene scale of the blade and held-out profiles (default: blade-standard 1, held-out 0.25)")
    p.add_argument("--interp", choices=("linear", "previous", "step"), default=None,
                   help="interpolation of a file (default: what the file states, else linear)")
    p.add_argument("--out", help="write the profile here (.csv, else JSON); --profile reads it back")


def _show(args: argparse.Namespace) -> int:
    from granrom.core.profiles import profile_by_name, write_profile

    p = profile_by_name(args.name, interp=args.interp, scale=args.scale)
    print(f"{p.name}: {len(p.t)} knots over {p.duration:g} s, interp {p.interp}")
    for k in p.names:
        lo, hi = p.range(k)
        print(f"  {k:26s} {lo:10.4g} .. {hi:10.4g}")
    if p.meta:
        print("  meta: " + json.dumps(p.meta, default=float))
    if args.out:
        write_profile(p, args.out)
        print(f"wrote {args.out}")
    else:
        print(p.to_csv_text(), end="")
    return 0


def register(tree) -> None:
    tree.group("profiles", help="control profiles: built in, held out, from files (docs/profiles.md)")
    tree.add("profiles", "list", help="list the built-in profiles", handler=_list)
    tree.add("profiles", "show", help="print a profile (built in, held out or a file) or write it to a file",
             configure=_configure_show, handler=_show)
