"""``granrom client drive|sensor|plot`` and ``granrom models list|show|upload|activate|delete``."""
from __future__ import annotations

import argparse
import json
import os
import sys


# -- client drive -------------------------------------------------------------------------------
def _configure_drive(p: argparse.ArgumentParser) -> None:
    from granrom.clients import config

    p.add_argument("scene", choices=("pile", "blade"), help="scene the service runs (picks the default profile)")
    p.add_argument("--profile", help="built-in profile (granrom profiles list: pile-fill-discharge, blade-standard, "
                   "heldout-...) or a CSV/JSON file of t + control columns, the format of simulate/bench rom "
                   "--profile (docs/profiles.md; default: the scene's built-in one)")
    p.add_argument("--interp", choices=("linear", "previous", "step"), default=None,
                   help="interpolation of a profile file (default: what the file states, else linear)")
    p.add_argument("--lockstep", action="store_true", help="step the service tick by tick (it must run --lockstep)")
    p.add_argument("--duration", type=float, help="profile seconds to play (default: the whole profile)")
    p.add_argument("--rate", type=float, help="control rate, Hz (default: the service's loop rate)")
    p.add_argument("--out", help="record everything received to this HDF5 file")
    p.add_argument("--json", help="write the summary here")
    config.add_arguments(p)


def _drive(args: argparse.Namespace) -> int:
    from granrom.clients import config
    from granrom.clients.drive import drive, format_summary
    from granrom.clients.profiles import default_profile, load_profile
    from granrom.clients.recorder import Recorder
    from granrom.clients.session import ClientError, GranromClient

    try:
        conn = config.from_args(args)
        prof = load_profile(args.profile or default_profile(args.scene), scene=args.scene, interp=args.interp)
    except (ValueError, FileNotFoundError) as exc:
        print(f"granrom client drive: {exc}", file=sys.stderr)
        return 2
    rec = None
    try:
        with GranromClient(conn, realtime=not args.lockstep) as c:
            c.wait_alive()
            if args.out:
                rec = Recorder(args.out, meta={"scene": args.scene, "profile": prof.name,
                                               "mode": "lockstep" if args.lockstep else "real time",
                                               "connect": conn.connect, "instance": conn.instance})
            s = drive(c, prof, lockstep=args.lockstep, duration=args.duration, rate_hz=args.rate, recorder=rec)
    except (ClientError, ValueError, TimeoutError) as exc:
        print(f"granrom client drive: {exc}", file=sys.stderr)
        return 1
    finally:
        if rec is not None:
            rec.close()
    print(f"granrom client drive: {args.scene}")
    print(format_summary(s))
    if args.out:
        print(f"  recorded to {args.out}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(s, fh, indent=2)
    return 0


# -- client sensor ------------------------------------------------------------------------------
def _configure_sensor(p: argparse.ArgumentParser) -> None:
    from granrom.clients import config

    p.add_argument("--from", dest="source", default="synthetic",
                   help="'synthetic' (a moving pile) or a snapshot file RUN.h5 of a resolved run")
    p.add_argument("--rate", type=float, default=10.0, help="maps per second (default 10)")
    p.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C)")
    p.add_argument("--scene", choices=("pile", "blade"), default="pile",
                   help="scene grid to use if the service publishes no surface to learn its grid from")
    p.add_argument("--period", type=float, default=10.0, help="synthetic pile: crest period, s")
    config.add_arguments(p)


def _sensor(args: argparse.Namespace) -> int:
    from granrom.clients import config
    from granrom.clients.sensor import ColumnGrid, RecordedSurface, SyntheticPile, run_sensor
    from granrom.clients.session import ClientError, GranromClient

    try:
        conn = config.from_args(args)
        with GranromClient(conn, keys=("density",)) as c:
            c.wait_alive()
            try:
                cols = ColumnGrid.from_output(c.wait_for("density", timeout=3.0))
                how = "from the service's out/density"
            except TimeoutError:
                from granrom.core.scene.spec import load_scene_spec

                cols = ColumnGrid.of(load_scene_spec(args.scene).grid())
                how = f"the {args.scene} scene's default grid (the service published no surface)"
            if args.source == "synthetic":
                src = SyntheticPile(cols, period=args.period)
            else:
                if not os.path.exists(args.source):
                    raise ValueError(f"no such file {args.source!r} (use --from synthetic or a snapshot file)")
                src = RecordedSurface(args.source, cols)
            print(f"granrom client sensor: {args.source} -> {conn.keys.height_map}, {cols.shape[0]}x{cols.shape[1]} "
                  f"columns ({how}), {args.rate:g} Hz")
            try:
                n = run_sensor(c, src, cols, rate_hz=args.rate, duration=args.duration)
            except KeyboardInterrupt:
                n = None
    except (ClientError, ValueError) as exc:
        print(f"granrom client sensor: {exc}", file=sys.stderr)
        return 1
    if n is not None:
        print(f"  published {n} height maps")
    return 0


# -- client plot --------------------------------------------------------------------------------
def _configure_plot(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", help="a recording from granrom client drive --out")
    p.add_argument("--out-dir", help="output directory (default: next to the recording)")
    p.add_argument("--every", type=int, default=1, help="every N-th frame")
    p.add_argument("--max-frames", type=int, default=200)
    p.add_argument("--no-video", action="store_true", help="PNG only")


def _plot(args: argparse.Namespace) -> int:
    from granrom.clients.plot import render

    try:
        res = render(args.recording, args.out_dir, every=args.every, max_frames=args.max_frames,
                     video=not args.no_video)
    except (OSError, ValueError, KeyError) as exc:
        print(f"granrom client plot: {exc}", file=sys.stderr)
        return 1
    print(f"granrom client plot: {len(res['pngs'])} PNG(s) in {os.path.dirname(res['pngs'][0])}")
    if res["mp4"]:
        print(f"  video {res['mp4']}")
    elif res["reason"]:
        print(f"  {res['reason']}")
    return 0


# -- models -------------------------------------------------------------------------------------
def _rest_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", help="service URL (default $GRANROM_URL or http://127.0.0.1:8000)")
    p.add_argument("--token", help="bearer token (default $GRANROM_TOKEN)")
    p.add_argument("--json", action="store_true", help="print the raw JSON reply")


def _with_models(fn):
    def handler(args: argparse.Namespace) -> int:
        from granrom.clients.rest import ModelsClient, RestError

        try:
            with ModelsClient(args.url, args.token) as m:
                res = fn(m, args)
        except (RestError, ValueError) as exc:
            print(f"granrom models: {exc}", file=sys.stderr)
            return 1
        if args.json or not isinstance(res, list):
            print(json.dumps(res, indent=2, default=str))
        else:
            print(_table(res))
        return 0
    return handler


def _table(models: list[dict]) -> str:
    if not models:
        return "(no models stored)"
    rows = [("", "id", "scene", "size", "sha256")]
    for e in models:
        rows.append(("*" if e.get("active") else "", str(e.get("id", f"{e.get('name')}/{e.get('version')}")),
                     str(e.get("scene", "")), str(e.get("size", e.get("bytes", ""))), str(e.get("sha256", ""))[:12]))
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w[i]) for i, c in enumerate(r)).rstrip() for r in rows)


def _id_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="NAME/VERSION")
    _rest_args(p)


def _configure_upload(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="model file (.h5)")
    p.add_argument("--name")
    p.add_argument("--version")
    p.add_argument("--activate", action="store_true", help="activate it after the upload")
    _rest_args(p)


def _do_upload(m, a):
    res = m.upload(a.file, a.name, a.version)
    if a.activate:
        from granrom.clients.rest import split_id

        res = {"uploaded": res, "activated": m.activate(*split_id(res["id"]))}
    return res


def split_id(model_id: str) -> tuple[str, str]:
    """``name/version`` -> (name, version) (:func:`granrom.clients.rest.split_id`, imported late:
    httpx is not needed to build the parser)."""
    from granrom.clients.rest import split_id as split

    return split(model_id)


def register(tree) -> None:
    tree.group("client", help="HIL/operator clients of a running service (zenoh)")
    tree.group("models", help="the service's model registry over REST")
    tree.add("client", "drive", help="play a control profile against the service, record, summarise",
             configure=_configure_drive, handler=_drive)
    tree.add("client", "sensor", help="publish height maps (range sensor) from a recorded run or a synthetic pile",
             configure=_configure_sensor, handler=_sensor)
    tree.add("client", "plot", help="render a recording to PNG (and MP4 with ffmpeg)",
             configure=_configure_plot, handler=_plot)
    tree.add("models", "list", help="stored models (* = active)", configure=_rest_args,
             handler=_with_models(lambda m, a: m.list()))
    tree.add("models", "show", help="one model's metadata", configure=_id_arg,
             handler=_with_models(lambda m, a: m.show(*split_id(a.model))))
    tree.add("models", "upload", help="upload a model file (validated by the service)", configure=_configure_upload,
             handler=_with_models(_do_upload))
    tree.add("models", "activate", help="swap a stored model in at the next tick", configure=_id_arg,
             handler=_with_models(lambda m, a: m.activate(*split_id(a.model))))
    tree.add("models", "delete", help="delete a stored model (not the active one)", configure=_id_arg,
             handler=_with_models(lambda m, a: m.delete(*split_id(a.model))))
