"""``load`` case: REST at a fixed request rate plus model swaps while the loop runs (see the
package doc)."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from granrom.server.bench.reliability.faults import _fresh_model
from granrom.server.bench.reliability.process import Case, ServiceProcess, cpu_seconds
from granrom.server.bench.reliability.rest import _upload

def load_case(root: Path, model: Path, seconds: float, rate: float = 200.0, particles: int | None = None,
              swap_every_s: float = 10.0, threads: int = 16, service_settings: dict | None = None,
              log=print) -> Case:
    """REST at ``rate`` req/s (status, list, metrics) + upload/activate every ``swap_every_s``.

    ``service_settings``: further Settings fields of the service under load (e.g.
    ``{"loop_priority": 10}``)."""
    from concurrent.futures import ThreadPoolExecutor

    settings = {"mode": "reduced", "reduced_particles": int(particles), "diameter_scale": 0} if particles else {}
    settings.update(service_settings or {})
    work = root / "load"
    work.mkdir(parents=True, exist_ok=True)
    n_swaps = int(seconds // swap_every_s) + 1
    models = [_fresh_model(work, 1000 + i) for i in range(n_swaps)]
    svc = ServiceProcess(work / "svc", model, **settings)
    svc.start(timeout=600)
    paths = ("/status", "/models", "/metrics")
    lat: dict[str, list[float]] = {p: [] for p in paths}
    errors: list[str] = []
    lock = threading.Lock()
    stop = threading.Event()
    local = threading.local()

    def one(i: int, due: float) -> None:
        import httpx

        d = due - time.perf_counter()
        if d > 0:
            time.sleep(d)
        c = getattr(local, "c", None)
        if c is None:
            c = local.c = httpx.Client(base_url=svc.base_url, timeout=30.0)
        p = paths[i % 3]
        t0 = time.perf_counter()
        try:
            r = c.get(p)
            dt = time.perf_counter() - t0
            with lock:
                lat[p].append(dt)
                if r.status_code != 200:
                    errors.append(f"{p}: {r.status_code}")
        except httpx.HTTPError as exc:
            with lock:
                errors.append(f"{p}: {type(exc).__name__}")

    swaps: list[dict] = []

    def swapper() -> None:
        i = 0
        with svc.http(timeout=120.0) as c:
            while not stop.wait(0 if i == 0 else swap_every_s) and i < len(models):
                t0 = time.perf_counter()
                r = _upload(c, models[i], name="load", version=f"v{i}", headers=svc.auth())
                t1 = time.perf_counter()
                a = c.post(f"/models/load/v{i}/activate", headers=svc.auth())
                swaps.append(dict(upload=r.status_code, upload_ms=round(1e3 * (t1 - t0), 1), activate=a.status_code,
                                  activate_ms=round(1e3 * (time.perf_counter() - t1), 1)))
                i += 1

    st0 = svc.status()
    rss0 = svc.rss()
    cpu_svc0, cpu_cli0 = cpu_seconds(svc.pid), time.process_time()
    sw = threading.Thread(target=swapper, daemon=True)
    sw.start()
    t_start = time.perf_counter() + 0.2
    n = int(seconds * rate)
    with ThreadPoolExecutor(threads) as ex:
        for fut in [ex.submit(one, i, t_start + i / rate) for i in range(n)]:
            fut.result()
    wall = time.perf_counter() - t_start
    cpu_svc, cpu_cli = cpu_seconds(svc.pid) - cpu_svc0, time.process_time() - cpu_cli0
    stop.set()
    sw.join(130)
    st1 = svc.status()
    rss1 = svc.rss()
    svc.stop()
    allv = sorted(x for v in lat.values() for x in v)

    def pct(v, q):
        return round(1e3 * float(np.percentile(v, q)), 2) if v else None

    d = dict(seconds=round(wall, 1), mode=st1.get("mode"), particles=particles, requests=n,
             achieved_rate=round(len(allv) / wall, 1), errors=len(errors), error_examples=errors[:5],
             latency_ms={"p50": pct(allv, 50), "p90": pct(allv, 90), "p99": pct(allv, 99), "max": pct(allv, 100)},
             latency_ms_by_path={p: {"p50": pct(v, 50), "p99": pct(v, 99)} for p, v in lat.items()},
             swaps=swaps, ticks=st1["tick"] - st0["tick"], missed_deadlines=st1["missed_deadlines"] - st0["missed_deadlines"],
             work_ms=st1.get("work_ms"), scheduling=st1.get("scheduling"), memory=st1.get("memory"),
             service_settings=dict(service_settings or {}),
             cpu_share={"service": round(cpu_svc / wall, 3), "load_generator": round(cpu_cli / wall, 3)},
             rss_mb_before=round(rss0, 1), rss_mb_after=round(rss1, 1))
    held = bool(not errors and swaps and all(s["upload"] == 201 and s["activate"] == 200 for s in swaps))
    log(f"  {'held' if held else 'FAILED'}  load: {d}")
    return Case("load.rest_200rps_with_swaps", "load", held, d)
