"""``granrom bench loop``: the loop's tick work time and deadlines at 60 Hz, and the zenoh
control-to-output latency seen by a client on loopback.

Each case runs the real loop thread (absolute deadlines) with a real zenoh bridge (peer on a free
loopback port) for ``--seconds`` of wall time while a client in the same process (the clients'
:class:`~granrom.clients.session.GranromClient`) publishes a control message every period and
times the first output that echoes its sequence number (or a later one). Cases:
``predict`` (the sensor-driven predictor runtime) and, for each ``--particles`` count, the fully
reduced runtime with that many particles. Prints a table and writes JSON
``{"cases": [{"particles", "mode", "seconds", "ticks", "missed", "work_ms_p50", "work_ms_p99",
"work_ms_max"}...], "latency_ms_p50", "latency_ms_p99"}``.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
import threading
import time

import numpy as np


def _model_path(args, tmp: str):
    from granrom.server.shipped import shipped_model
    from granrom.server.testing import make_test_model

    if args.model:
        return args.model, "given"
    m = shipped_model(args.scene)
    if m is not None:
        return str(m), "shipped"
    return str(make_test_model(os.path.join(tmp, f"{args.scene}-synthetic.h5"), scene=args.scene)), \
        "synthetic (no shipped model yet)"


def run_case(runtime, seconds: float, rate: float, controls_names, envelope, threads: int = 0,
             priority: int = 0) -> dict:
    """Run the loop with ``runtime`` for ``seconds``; returns timing stats and latencies (ms)."""
    from granrom.core import wire
    from granrom.core.connection import ConnectionConfig
    from granrom.server.loop import Loop, LoopConfig
    from granrom.server.loop.bridge import ZenohBridge, bridge_config
    from granrom.server.testing import connect_client, free_port

    keys = wire.Keys("bench")
    ep = f"tcp/127.0.0.1:{free_port()}"
    bridge = ZenohBridge(keys, bridge_config(ConnectionConfig(mode="peer", listen=[ep], connect=[])))
    n_window = int(math.ceil(seconds * rate)) + 100
    loop = Loop(LoopConfig(rate_hz=rate, stats_window=n_window, watchdog_s=1.0, threads=threads,
                           priority=priority), runtime, io=bridge)
    sent: dict[int, float] = {}
    got: dict[int, float] = {}
    lock = threading.Lock()

    def on_output(o) -> None:  # arrival of the first output echoing each sequence number
        with lock:
            if o.control_seq not in got:
                got[o.control_seq] = o.t_recv

    zc = connect_client(keys, ep, keys=("velocity",), on_output=on_output)
    try:
        zc.wait_alive()
        loop.start()
        time.sleep(0.5)
        loop.work.reset()
        loop.late.reset()
        m0, t0_tick = loop.missed, loop.tick
        t_end = time.perf_counter() + seconds
        seq = 0
        lo, hi = envelope
        period = 1.0 / rate
        nxt = time.perf_counter()
        while time.perf_counter() < t_end:
            seq += 1
            val = {n: lo.get(n, 0.0) + (hi.get(n, 0.0) - lo.get(n, 0.0)) * (0.5 + 0.4 * math.sin(seq / 30))
                   for n in controls_names}
            t = time.perf_counter()
            with lock:
                sent[seq] = t
            zc.send_control(val, seq=seq)
            nxt += period * 1.37  # not phase-locked to the loop
            time.sleep(max(0.0, nxt - time.perf_counter()))
        time.sleep(0.2)
        st = loop.status()
        ticks, missed = loop.tick - t0_tick, loop.missed - m0
    finally:
        loop.stop()
        zc.close()
        bridge.close()
    lat = []
    with lock:
        seqs = sorted(got)
        # first output echoing seq s or a later one
        for s, ts in sent.items():
            i = np.searchsorted(seqs, s)
            if i < len(seqs):
                lat.append(1e3 * (min(got[x] for x in seqs[i:i + 3]) - ts))
    w = st["work_ms"]
    return {"ticks": ticks, "missed": missed, "work_ms_p50": w["p50"], "work_ms_p99": w["p99"],
            "work_ms_max": w["max"], "lateness_ms_p99": st["lateness_ms"]["p99"],
            "scheduling": st["scheduling"],
            "latency_ms": lat, "controls_sent": len(sent), "controls_echoed": len(lat)}


def main(args) -> int:
    import sys

    from granrom.server.settings import Settings

    # the service's process-wide GIL switch interval (Service.start sets it the same way)
    sys.setswitchinterval(Settings.model_fields["gil_switch_interval_ms"].default / 1e3)
    if getattr(args, "priority", None) is None:  # the service's default real-time priority
        args.priority = Settings.model_fields["loop_priority"].default
    memory = "not locked"
    if getattr(args, "lock_memory", False):
        from granrom.server.loop.realtime import lock_memory

        memory = lock_memory()
        print(f"memory: {memory}")
    from granrom.server.modelinfo import envelope_of
    from granrom.core.rom.scene_setup import fit_diameter_scale
    from granrom.server.runtimes.predict import PredictRuntime
    from granrom.server.service import load_predictor

    counts = [int(float(x)) for x in args.particles.split(",") if x.strip()] if args.particles else []
    with tempfile.TemporaryDirectory() as tmp:
        path, origin = _model_path(args, tmp)
        model, pred = load_predictor(path)
    env = envelope_of(model)
    lo = {k: v[0] for k, v in env.items()}
    hi = {k: v[1] for k, v in env.items()}
    names = list(model.control_names)
    print(f"bench loop: scene {args.scene}, model {path} ({origin}), {args.rate:g} Hz, {args.seconds:g} s per case")
    cases, all_lat = [], []
    plan = [] if getattr(args, "no_predict", False) else [("predict", 0, 1.0)]
    for n in counts:
        plan.append(("reduced", n, fit_diameter_scale(model, n)))
    if args.adaptive != 0:
        plan.append(("adaptive", None if args.adaptive < 0 else args.adaptive, 1.0))
    for mode, n, dscale in plan:
        if mode == "predict":
            rt = PredictRuntime(model, pred)
        else:
            from granrom.server.runtimes.scene import SceneRuntime

            try:
                rt = SceneRuntime(model, pred, None, mode=mode, n_particles=n, diameter_scale=dscale)
            except Exception as exc:  # e.g. a grid that is not a scene's
                print(f"  {mode} {n}: skipped ({exc})")
                continue
            n = rt.particles.n
            print(f"  {mode} {n}: {rt.initial_source}, diameters x{dscale:.3g}, scale {rt.spec.scale:g}, "
                  f"initial state in {rt.initial_seconds:.2f} s")
        r = run_case(rt, args.seconds, args.rate, names, (lo, hi), getattr(args, "threads", 0),
                     getattr(args, "priority", 0))
        lat = r.pop("latency_ms")
        all_lat.extend(lat)
        case = {"particles": n, "mode": mode, "seconds": args.seconds, **r, "diameter_scale": dscale,
                "latency_ms_p50": float(np.percentile(lat, 50)) if lat else None,
                "latency_ms_p99": float(np.percentile(lat, 99)) if lat else None}
        if mode != "predict":
            case["scene"] = rt.status()
        cases.append(case)
    hdr = f"{'mode':<8} {'particles':>9} {'ticks':>6} {'missed':>6} {'work p50':>9} {'p99':>8} {'max':>8} " \
          f"{'lat p50':>8} {'lat p99':>8}  (ms)"
    print(hdr)
    for c in cases:
        f = lambda v: f"{v:8.2f}" if v is not None else "       -"  # noqa: E731
        print(f"{c['mode']:<8} {c['particles']:>9} {c['ticks']:>6} {c['missed']:>6} {c['work_ms_p50']:9.2f} "
              f"{c['work_ms_p99']:8.2f} {c['work_ms_max']:8.2f} {f(c['latency_ms_p50'])} {f(c['latency_ms_p99'])}")
    out = {"cases": cases, "latency_ms_p50": float(np.percentile(all_lat, 50)) if all_lat else None,
           "latency_ms_p99": float(np.percentile(all_lat, 99)) if all_lat else None,
           "model": str(path), "model_origin": origin, "rate_hz": args.rate, "loop_threads": getattr(args, "threads", 0),
           "loop_priority": getattr(args, "priority", 0), "memory": memory,
           "note": "predict = sensor-driven predictor runtime; reduced = SceneRuntime fully reduced on the "
                   "model's scene (walls, outlet, packed pile of N particles; diameters scaled down only when N "
                   "does not fit the hopper); adaptive = SceneRuntime with the resolved engine"}
    print(f"zenoh control-to-output latency over loopback: p50 {out['latency_ms_p50']:.2f} ms, "
          f"p99 {out['latency_ms_p99']:.2f} ms" if all_lat else "no latency samples")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
        print(f"wrote {args.json}")
    return 0
