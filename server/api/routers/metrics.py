"""``GET /metrics``: the status in Prometheus text format (prometheus-client).

A custom collector reads the loop's status at scrape time, so the loop does no extra work.
"""
from __future__ import annotations

from fastapi import APIRouter, Depends, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

from granrom.server.api.deps import get_service

router = APIRouter(tags=["status"])


class LoopCollector:
    def __init__(self, svc) -> None:
        self.svc = svc

    def collect(self):
        st = self.svc.status()
        yield GaugeMetricFamily("granrom_ready", "1 when the service is ready", value=float(st.get("ready", False)))
        yield CounterMetricFamily("granrom_ticks", "loop ticks since start/reset", value=st.get("tick", 0))
        yield GaugeMetricFamily("granrom_sim_time_seconds", "simulated time", value=st.get("sim_time", 0.0))
        rtf = st.get("real_time_factor")
        yield GaugeMetricFamily("granrom_real_time_factor", "sim time / wall time", value=rtf or 0.0)
        yield CounterMetricFamily("granrom_missed_deadlines", "missed tick deadlines",
                                  value=st.get("missed_deadlines", 0))
        for name, key in (("granrom_tick_work_ms", "work_ms"), ("granrom_wake_lateness_ms", "lateness_ms")):
            g = GaugeMetricFamily(name, f"{key} over the stats window", labels=["stat"])
            for stat, v in (st.get(key) or {}).items():
                g.add_metric([stat], v)
            yield g
        inp = st.get("inputs") or {}
        c = CounterMetricFamily("granrom_inputs_received", "inputs received", labels=["kind"])
        for k, v in (inp.get("received") or {}).items():
            c.add_metric([k], v)
        yield c
        c = CounterMetricFamily("granrom_inputs_rejected", "inputs rejected", labels=["kind"])
        for k, v in (inp.get("rejected") or {}).items():
            c.add_metric([k], v)
        yield c
        yield CounterMetricFamily("granrom_controls_clamped", "control messages clamped", value=inp.get("clamped", 0))
        wd = st.get("watchdog") or {}
        yield GaugeMetricFamily("granrom_watchdog_active", "1 while controls are stale", value=float(wd.get("active", False)))
        yield CounterMetricFamily("granrom_watchdog_trips", "times controls went stale", value=wd.get("trips", 0))
        p = st.get("particles") or {}
        g = GaugeMetricFamily("granrom_particles", "particles by set", labels=["set"])
        for k in ("resolved", "reduced"):
            g.add_metric([k], p.get(k, 0))
        yield g


def _registry(request: Request, svc) -> CollectorRegistry:
    reg = getattr(request.app.state, "prometheus_registry", None)
    if reg is None:
        reg = CollectorRegistry()
        reg.register(LoopCollector(svc))
        request.app.state.prometheus_registry = reg
    return reg


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
def metrics(request: Request, svc=Depends(get_service)) -> Response:
    return Response(generate_latest(_registry(request, svc)), media_type=CONTENT_TYPE_LATEST)
