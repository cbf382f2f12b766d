"""``fault`` cases: a client killed mid-stream, the zenoh router restarted under a client-mode
service, the model directory read-only or full during an upload, SIGKILL during an upload and an
activation, a campaign worker killed (see the package doc)."""
from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from granrom.core import wire
from granrom.server.bench.reliability.process import Case, ServiceProcess
from granrom.server.bench.reliability.rest import _stream_body, _upload, registry_consistent
from granrom.server.bench.reliability.zenoh_inputs import LISTEN_KEYS, wait_new, wait_seq
from granrom.server.testing import connect_client, free_port

CLIENT_SEQ0 = 10 ** 9


def _client_proc(endpoint: str, rate: float = 60.0) -> subprocess.Popen:
    code = ("import sys,time; from granrom.core import wire; from granrom.server.testing import connect_client; "
            f"c=connect_client(wire.Keys(), {endpoint!r}, keys=('status',)); i={CLIENT_SEQ0}\n"
            "while True:\n"
            f"    c.publish('in/control', wire.encode_control(i, {{'outlet_velocity': 0.1}}), block=True); i+=1; "
            f"time.sleep({1.0 / rate})\n")
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def fault_client_vanishes(svc: ServiceProcess, log=print) -> Case:
    p = _client_proc(svc.endpoint)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and svc.status()["inputs"]["control_seq"] < CLIENT_SEQ0 + 30:
            time.sleep(0.1)
        st0 = svc.status()
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        time.sleep(1.5)
        st1 = svc.status()
    finally:
        if p.poll() is None:
            p.kill()
    held = (st0["inputs"]["control_seq"] >= CLIENT_SEQ0 + 30 and not st0["watchdog"]["active"] and svc.live()
            and st1["tick"] > st0["tick"] + 30 and st1["watchdog"]["active"]
            and st1["watchdog"]["trips"] > st0["watchdog"]["trips"])
    d = dict(seq_before_kill=st0["inputs"]["control_seq"], ticks_after=st1["tick"] - st0["tick"],
             watchdog=st1["watchdog"], controls_after=st1["inputs"]["controls"])
    log(f"  {'held' if held else 'FAILED'}  fault.client_vanishes: {d}")
    return Case("fault.client_vanishes", "fault", held, d)


def _router_proc(endpoint: str) -> subprocess.Popen:
    code = ("import time, zenoh; from granrom.core.connection import ConnectionConfig; "
            f"s=zenoh.open(ConnectionConfig(mode='router', listen=[{endpoint!r}], connect=[]).zenoh_config())\n"
            "while True: time.sleep(1)\n")
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def fault_router_restart(root: Path, model: Path, log=print) -> Case:
    """The service in client mode behind a router; the router is SIGKILLed and restarted."""
    rport = free_port()
    rep = f"tcp/127.0.0.1:{rport}"
    router = _router_proc(rep)
    svc = ServiceProcess(root / "router-svc", model, zenoh_connect=rep)
    d: dict = {"router": rep}
    held = False
    try:
        time.sleep(1.0)
        svc.start()
        L = connect_client(wire.Keys(), rep, keys=LISTEN_KEYS)
        d["outputs_before"] = wait_new(L, "velocity", 15)
        L.close()
        router.send_signal(signal.SIGKILL)
        router.wait(10)
        time.sleep(2.0)
        d["service_alive_without_router"] = svc.live()
        router = _router_proc(rep)
        t0 = time.monotonic()
        L = connect_client(wire.Keys(), rep, keys=LISTEN_KEYS)
        ok = wait_new(L, "velocity", 60)
        d["outputs_after_restart"] = ok
        d["resumed_after_s"] = round(time.monotonic() - t0, 2) if ok else None
        seq = 9191
        L.publish("in/control", wire.encode_control(seq, {"outlet_velocity": 0.1}), block=True)
        d["control_after_restart_echoed"] = wait_seq(L, seq, 15)
        L.close()
        held = bool(d["outputs_before"] and d["service_alive_without_router"] and ok and d["control_after_restart_echoed"])
    except Exception as exc:  # noqa: BLE001 - reported as a failed case
        d["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        svc.stop()
        router.kill()
        router.wait(10)
    log(f"  {'held' if held else 'FAILED'}  fault.router_restart: {d}")
    return Case("fault.router_restart", "fault", held, d)


def _fresh_model(work: Path, seed: int) -> Path:
    from granrom.server.testing import make_test_model

    return make_test_model(work / f"pile-seed{seed}.h5", seed=seed)


def fault_storage(root: Path, model: Path, log=print) -> list[Case]:
    """Model directory immutable (chattr +i) and full (2 MB tmpfs) during an upload."""
    cases = []
    up = _fresh_model(root, 101)
    # immutable directory
    svc = ServiceProcess(root / "ro-svc", model)
    try:
        svc.start()
        files = svc.model_dir / "files"
        rc = subprocess.run(["chattr", "+i", str(svc.model_dir), str(files)], capture_output=True).returncode
        try:
            with svc.http() as c:
                r = _upload(c, up, name="ro", version="1", headers=svc.auth())
                code = r.status_code
                body = r.text[:200]
        finally:
            subprocess.run(["chattr", "-i", str(svc.model_dir), str(files)], capture_output=True)
        ok_reg, reg = registry_consistent(svc.model_dir)
        with svc.http() as c:
            after = _upload(c, up, name="ro", version="1", headers=svc.auth()).status_code
        held = rc == 0 and code in (500, 503, 507) and code != 500 and svc.live() and ok_reg and after == 201
        d = dict(chattr_rc=rc, status=code, body=body, registry=reg, upload_after_fix=after)
        cases.append(Case("fault.model_dir_read_only", "fault", held, d))
        log(f"  {'held' if held else 'FAILED'}  fault.model_dir_read_only: {d}")
    finally:
        svc.stop()
    # full disk: the registry on a 2 MB tmpfs, filled up
    mnt = root / "tiny"
    mnt.mkdir(exist_ok=True)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True).returncode:
        cases.append(Case("fault.disk_full", "fault", False, {"error": "cannot mount a tmpfs here"}))
        return cases
    svc = ServiceProcess(root / "full-svc", model, model_dir=mnt / "registry")
    try:
        svc.start()
        filler = mnt / "filler"
        free_before = shutil.disk_usage(mnt).free
        with open(filler, "wb") as fh:  # leave less room than the upload needs
            fh.write(bytes(max(0, shutil.disk_usage(mnt).free - up.stat().st_size // 2)))
        with svc.http() as c:
            r = _upload(c, up, name="full", version="1", headers=svc.auth())
        ok_reg, reg = registry_consistent(svc.model_dir)
        filler.unlink()
        with svc.http() as c:
            after = _upload(c, up, name="full", version="1", headers=svc.auth()).status_code
            still = c.get("/health/ready").status_code
        held = r.status_code == 507 and ok_reg and after == 201 and still == 200
        d = dict(status=r.status_code, body=r.text[:200], free_bytes_before=free_before, registry=reg,
                 upload_after_space_freed=after, ready=still)
        cases.append(Case("fault.disk_full", "fault", held, d))
        log(f"  {'held' if held else 'FAILED'}  fault.disk_full: {d}")
    finally:
        svc.stop()
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
    return cases


def fault_sigkill(root: Path, model: Path, log=print, delays=(0.0, 0.02, 0.1, 0.3)) -> list[Case]:
    """SIGKILL during an upload and during an activation; restart without --model."""
    cases = []
    work = root / "kill"
    work.mkdir(parents=True, exist_ok=True)
    b = _fresh_model(work, 202)
    c2 = _fresh_model(work, 203)
    svc = ServiceProcess(work / "svc", model)
    svc.start()
    with svc.http() as c:
        r = _upload(c, b, name="pile", version="b", headers=svc.auth())
        c.post("/models/pile/b/activate", headers=svc.auth())
    svc.model = None  # restarts come back from the registry
    # 1: killed during a (slow, streamed) upload
    boundary = "killboundary"

    def slow():
        for i, chunk in enumerate(_stream_body(64 << 20, boundary, chunk=256 * 1024)):
            yield chunk
            if i > 20:
                time.sleep(0.01)

    def post():
        import httpx

        with contextlib.suppress(httpx.HTTPError):
            httpx.post(svc.base_url + "/models", content=slow(), timeout=60,
                       headers={**svc.auth(), "Content-Type": f"multipart/form-data; boundary={boundary}"})

    th = threading.Thread(target=post, daemon=True)
    th.start()
    time.sleep(1.5)
    temps_during = [p.name for p in svc.model_dir.rglob("*.tmp")]
    svc.kill()
    th.join(30)
    leftover = [p.name for p in svc.model_dir.rglob("*.tmp")]
    svc.start()
    ok_reg, reg = registry_consistent(svc.model_dir)
    active = (svc.status().get("model") or {}).get("id")
    held = ok_reg and active == "pile/b" and reg["models"] == 2
    d = dict(upload_status=r.status_code, temp_files_at_kill=temps_during, temp_files_after_kill=leftover,
             after_restart=reg, active_after_restart=active)
    cases.append(Case("fault.sigkill_during_upload", "fault", held, d))
    log(f"  {'held' if held else 'FAILED'}  fault.sigkill_during_upload: {d}")
    # 2: killed during activations (several tries at different delays)
    with svc.http() as c:
        _upload(c, c2, name="pile", version="c", headers=svc.auth())
    results = []
    for delay in delays:
        target = "c" if (svc.status().get("model") or {}).get("id") != "pile/c" else "b"

        def act():
            import httpx

            with contextlib.suppress(httpx.HTTPError):
                httpx.post(f"{svc.base_url}/models/pile/{target}/activate", headers=svc.auth(), timeout=30)

        th = threading.Thread(target=act, daemon=True)
        th.start()
        time.sleep(delay)
        svc.kill()
        th.join(30)
        svc.start()
        ok_reg, reg = registry_consistent(svc.model_dir)
        active = (svc.status().get("model") or {}).get("id")
        results.append(dict(delay_s=delay, target=f"pile/{target}", active_after=active, index_active=reg["active"],
                            consistent=ok_reg, ready=svc.live()))
    svc.stop()
    held = all(x["consistent"] and x["active_after"] in ("pile/b", "pile/c") and x["active_after"] == x["index_active"]
               for x in results)
    cases.append(Case("fault.sigkill_during_activation", "fault", held, {"tries": results}))
    log(f"  {'held' if held else 'FAILED'}  fault.sigkill_during_activation: {results}")
    return cases


def slow_write_run(spec, out_path: Path, workdir: Path) -> dict:
    """A campaign run kind for the worker-kill case: writes its file slowly, in two halves."""
    text = f"run {spec.run_id} value {spec.params.get('value')}\n" * 1000
    with open(out_path, "w") as fh:
        fh.write(text[: len(text) // 2])
        fh.flush()
        time.sleep(float(spec.params.get("sleep", 0.5)))
        fh.write(text[len(text) // 2:])
    return {"value": spec.params.get("value")}


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            with contextlib.suppress(OSError, IndexError):
                if int((p / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(p.name))
    return out


def fault_campaign_worker(root: Path, n_runs: int = 8, log=print) -> Case:
    """Kill one worker process of a local campaign; rerun; every file complete and verified."""
    from granrom.core.campaign.runner import Campaign, RunSpec, sha256_file

    out = root / "campaign"
    kind = "granrom.server.bench.reliability.faults:slow_write_run"
    specs = [RunSpec(f"r{i:02d}", kind, params={"value": i, "sleep": 0.6}, seed=i) for i in range(n_runs)]
    code = ("import sys; from granrom.core.campaign.runner import Campaign, RunSpec; "
            f"specs=[RunSpec(f'r{{i:02d}}', {kind!r}, params={{'value': i, 'sleep': 0.6}}, seed=i) for i in range({n_runs})]; "
            f"print(Campaign({str(out)!r}, specs).run(workers=2, progress=False))")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    killed = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and killed is None:
        time.sleep(0.2)
        done = len(list((out / "runs").glob("r*.h5"))) if (out / "runs").exists() else 0
        kids = [k for k in _children(p.pid) if "resource_tracker" not in Path(f"/proc/{k}/cmdline").read_text(errors="ignore")]
        if done >= 1 and kids:
            killed = kids[-1]
            os.kill(killed, signal.SIGKILL)
    first_out = p.communicate(timeout=120)[0]
    partial = [x.name for x in (out / "runs").iterdir() if x.name.startswith(".")]
    c = Campaign(out, specs)
    stale_after_init = [x.name for x in (out / "runs").iterdir() if x.name.startswith(".")]
    summary = c.run(workers=1, progress=False)
    files_ok = all(c.is_done(s.run_id) and (out / "runs" / f"{s.run_id}.h5").read_text()
                   == f"run {s.run_id} value {int(s.run_id[1:])}\n" * 1000 for s in specs)
    extra = sorted(x.name for x in (out / "runs").iterdir() if x.name not in {f"{s.run_id}.h5" for s in specs})
    hashes_ok = all(sha256_file(out / "runs" / f"{s.run_id}.h5") == c.records[s.run_id].sha256 for s in specs)
    held = bool(killed and summary["done"] == n_runs and files_ok and hashes_ok and not extra)
    d = dict(killed_worker_pid=killed, first_run=first_out.strip().splitlines()[-1:] if first_out else None,
             partial_files_after_kill=partial, stale_files_after_resume_init=stale_after_init,
             resumed=summary, files_complete=files_ok, hashes_ok=hashes_ok, extra_files=extra)
    log(f"  {'held' if held else 'FAILED'}  fault.campaign_worker_killed: {d}")
    return Case("fault.campaign_worker_killed", "fault", held, d)


