"""``granrom bench reliability``: bad input, faults and load against a real ``granrom serve``.

The bench starts the service itself (a ``granrom serve`` subprocess on free loopback ports, with a
synthetic model from :func:`granrom.server.testing.make_test_model`; :mod:`.process`), tries each
case and records ``Case(name, kind, held, detail)``. One module per kind: :mod:`.zenoh_inputs`,
:mod:`.rest`, :mod:`.faults`, :mod:`.load`; zenoh traffic goes through the clients'
:class:`~granrom.clients.session.GranromClient`. Kinds:

* ``zenoh``: malformed inputs over zenoh (wrong magic, version, dtype, shape, truncated and
  oversized payloads up to 64 MB, NaN/inf, negative/huge controls, height maps of the wrong
  grid, unknown keys), each at 60 Hz and as a flood (10 kHz). Held when the service stays up,
  every case is rejected, counted and reported on ``out/error``, the last good control stays in
  force and the server's RSS (``/proc/<pid>/status``) grows by less than ``RSS_BOUND_MB``.
  Deadline misses are reported per case (they are load-dependent, not a pass criterion).
* ``rest``: truncated/corrupted HDF5, wrong shapes, NaN coefficients, another scene's model,
  1 GB uploads (streamed from a generator; 413), names with separators or traversal,
  concurrent uploads/activations of one name, missing/wrong tokens (401/403), schemathesis
  against the OpenAPI schema (no 5xx).
* ``fault``: a client killed mid-stream, the zenoh router restarted under a client-mode
  service, the model directory made immutable (``chattr +i``) or full (a small tmpfs) during
  an upload, SIGKILL during an upload and during an activation (then restart: registry
  consistent, no partial files, last active model restored), a campaign worker killed.
* ``load``: REST at a fixed request rate (status, list, metrics) plus an upload + activation
  every 10 s while the loop runs; missed deadlines and latency percentiles.

The functions here are also used by tests/server/bench/test_reliability_fast.py (with short
durations).
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from granrom.core import wire
from granrom.server.bench.reliability.faults import (fault_campaign_worker, fault_client_vanishes, fault_router_restart,
                                                     fault_sigkill, fault_storage)
from granrom.server.bench.reliability.load import load_case
from granrom.server.bench.reliability.process import RSS_BOUND_MB, TOKEN, Case, ServiceProcess
from granrom.server.bench.reliability.rest import registry_consistent, rest_cases
from granrom.server.bench.reliability.zenoh_inputs import LISTEN_KEYS, bad_inputs, zenoh_input_cases

__all__ = ["Case", "RSS_BOUND_MB", "ServiceProcess", "TOKEN", "bad_inputs", "fault_campaign_worker",
           "fault_client_vanishes", "fault_router_restart", "fault_sigkill", "fault_storage", "load_case",
           "registry_consistent", "rest_cases", "run_all", "zenoh_input_cases"]


def run_all(quick: bool = False, seconds: float | None = None, particles: int | None = None,
            only: set[str] | None = None, service_settings: dict | None = None, log=print) -> dict:
    """Every case (``service_settings``: extra Settings of the service in the load case); returns ``{"cases": [...], "missed_deadlines": {...}, "held": n, "total": n}``."""
    from granrom.core.rom.modelfile import load_model
    from granrom.server.modelinfo import allowed_ranges
    from granrom.server.testing import connect_client, make_test_model

    kinds = only or {"zenoh", "rest", "fault", "load"}
    t_all = time.perf_counter()
    root = Path(tempfile.mkdtemp(prefix="granrom-reliability-"))
    cases: list[Case] = []
    try:
        model_path = make_test_model(root / "pile.h5")
        blade = make_test_model(root / "blade.h5", scene="blade")
        model = load_model(model_path)
        ranges = allowed_ranges(model, 2.0, {})
        if "zenoh" in kinds or "rest" in kinds:
            log("service: zenoh inputs and REST")
            with ServiceProcess(root / "main", model_path, max_upload_bytes=(32 << 20) if quick else (256 << 20)) as svc:
                if "zenoh" in kinds:
                    L = connect_client(wire.Keys(), svc.endpoint, keys=LISTEN_KEYS, keep=8192)
                    try:
                        cases += zenoh_input_cases(svc, L, model.grid, model.control_names, ranges,
                                                   seconds_60hz=0.5 if quick else 5.0,
                                                   seconds_flood=0.5 if quick else 10.0,
                                                   big_flood_count=4 if quick else 40, log=log)
                    finally:
                        L.close()
                if "rest" in kinds:
                    cases += rest_cases(svc, model_path, blade, root, big_bytes=(256 << 20) if quick else (1 << 30),
                                        schemathesis_examples=10 if quick else 50,
                                        schemathesis_seconds=30 if quick else 180, log=log)
                if "fault" in kinds:
                    cases.append(fault_client_vanishes(svc, log=log))
        if "fault" in kinds:
            log("faults")
            cases.append(fault_router_restart(root, model_path, log=log))
            cases += fault_storage(root, model_path, log=log)
            cases += fault_sigkill(root, model_path, log=log)
            cases.append(fault_campaign_worker(root, log=log))
        if "load" in kinds:
            secs = seconds if seconds is not None else (20.0 if quick else 600.0)
            log(f"load: {secs:g} s")
            cases.append(load_case(root, model_path, secs, particles=particles,
                                   service_settings=service_settings, log=log))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    missed = {c.name: c.detail.get("missed_deadlines") for c in cases if c.detail.get("missed_deadlines") is not None}
    return {"cases": [c.to_dict() for c in cases], "missed_deadlines": missed,
            "missed_deadlines_total": int(sum(v for v in missed.values() if v)),
            "held": sum(c.held for c in cases), "total": len(cases),
            "wall_time_s": round(time.perf_counter() - t_all, 1), "quick": quick}
