"""`granrom serve` as a subprocess (smoke), `granrom bench loop` JSON, the reduced runtime."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from granrom.core import wire
from granrom.core.cli import main as cli
from granrom.server.testing import ServiceHarness, free_port


def test_bench_loop_json(tmp_path, model_files):
    out = tmp_path / "b.json"
    assert cli(["bench", "loop", "--seconds", "0.5", "--particles", "300", "--model", str(model_files["pile"]),
                "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert [c["mode"] for c in d["cases"]] == ["predict", "reduced"]
    for c in d["cases"]:
        for k in ("particles", "mode", "seconds", "ticks", "missed", "work_ms_p50", "work_ms_p99", "work_ms_max"):
            assert k in c
        assert c["ticks"] > 0 and c["work_ms_max"] >= c["work_ms_p50"] > 0
    assert d["cases"][1]["particles"] == 300
    assert d["latency_ms_p50"] is not None and d["latency_ms_p99"] >= d["latency_ms_p50"] > 0


def test_reduced_runtime_in_lockstep(tmp_path, model_files):
    with ServiceHarness(tmp_path, lockstep=True, model=model_files["pile"], mode="reduced",
                        reduced_particles=500) as h:
        h.zc.send_control({"outlet_velocity": 0.3}, seq=1)
        h.drain()
        h.step(3)
        st = h.client.get("/status").json()
        assert st["mode"] == "reduced" and st["particles"]["reduced"] == 500
        d = h.zc.wait_for("density", lambda f: f.tick == 3, history=True)
        assert d.data.sum() > 0 and np.isfinite(d.data).all()
        assert h.client.post("/scene/mode", json={"mode": "predict"}).json()["active_from_tick"] == 4
        r = h.client.post("/scene/mode", json={"mode": "adaptive"})
        assert r.status_code == 200, r.text
        h.step(2)
        st = h.client.get("/status").json()
        assert st["mode"] == "adaptive"
        sc = st["scene_state"]
        assert sc["resolved"] + sc["reduced"] + sc["in_outlet"] <= sc["particles"]
        assert sc["particles"] > 0 and "engine_dt" in sc


def test_mode_switch_keeps_the_material_where_it_is(tmp_path, model_files):
    """reduced -> adaptive -> reduced continues from the current particles, time and outlet
    counts; predict -> reduced starts from the initial state."""
    with ServiceHarness(tmp_path, lockstep=True, model=model_files["pile"], mode="reduced",
                        reduced_particles=400) as h:
        h.zc.send_control({"outlet_velocity": 0.5}, seq=1)
        h.drain()
        h.step(30)
        rt = h.service.loop.runtime
        ids, x, t = rt.particles.ids[: rt.particles.n].copy(), rt.particles.x[: rt.particles.n].copy(), rt.sim.t
        exited = rt.outlet.count_out
        r = h.client.post("/scene/mode", json={"mode": "adaptive"}).json()
        assert r["state"] == "continued"
        new = h.service.loop.runtime
        assert new is not rt and new.mode == "adaptive"
        p = new.particles
        np.testing.assert_array_equal(p.ids[: p.n], ids)
        np.testing.assert_array_equal(p.x[: p.n], x)
        assert new.sim.t == t and new.outlet.count_out == exited
        h.step(2)
        assert h.client.post("/scene/mode", json={"mode": "reduced"}).json()["state"] == "continued"
        assert h.service.loop.runtime.sim.t > t
        h.client.post("/scene/mode", json={"mode": "predict"})
        assert h.client.post("/scene/mode", json={"mode": "reduced"}).json()["state"] == "initial"
        assert h.service.loop.runtime.sim.t == 0.0


@pytest.mark.slow
def test_serve_subprocess_smoke(tmp_path, model_files):
    port, zport = free_port(), free_port()
    env = dict(os.environ, GRANROM_MODEL_DIR=str(tmp_path / "reg"))
    cmd = [sys.executable, "-m", "granrom.core.cli", "serve", "--port", str(port), "--model",
           str(model_files["pile"]), "--zenoh-listen", f"tcp/127.0.0.1:{zport}", "--log-level", "warning"]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        ready = None
        while time.monotonic() < deadline and p.poll() is None:
            try:
                ready = httpx.get(url + "/health/ready", timeout=1.0)
                if ready.status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        assert ready is not None and ready.status_code == 200, p.stdout.read() if p.poll() is not None else ""
        st = httpx.get(url + "/status").json()
        assert st["scene"] == "pile" and st["lockstep"] is False
        assert httpx.get(url + "/openapi.json").json()["paths"]["/models"]
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    assert p.returncode == 0


def test_serve_refuses_public_bind_without_token(tmp_path):
    rc = cli(["serve", "--host", "0.0.0.0", "--model-dir", str(tmp_path)])
    assert rc == 2


def test_shipped_state_is_found_beside_the_model(tmp_path):
    from granrom.server.serve import shipped_state

    model = tmp_path / "pile-1.h5"
    model.write_bytes(b"")
    assert shipped_state(model) is None
    (tmp_path / "states").mkdir()
    (tmp_path / "states" / "pile-1.h5").write_bytes(b"")
    assert shipped_state(model) == tmp_path / "states" / "pile-1.h5"


def test_shipped_model_is_the_highest_version_not_the_last_name(tmp_path):
    from granrom.server.serve import shipped_model

    assert shipped_model("blade", root=tmp_path) is None
    for name in ("blade-5.h5", "blade-10.h5", "blade-9.h5", "pile-1.h5"):
        (tmp_path / name).write_bytes(b"")
    assert shipped_model("blade", root=tmp_path) == tmp_path / "blade-10.h5"
    assert shipped_model("pile", root=tmp_path) == tmp_path / "pile-1.h5"


def test_shipped_model_follows_the_scale_and_refuses_a_missing_one(tmp_path):
    import shutil

    from granrom.server.serve import shipped_model

    repo_models = Path(__file__).resolve().parents[2] / "models"
    shutil.copy(repo_models / "blade-5.h5", tmp_path / "blade-5.h5")  # scale 0.25
    shutil.copy(repo_models / "blade-scale1-1.h5", tmp_path / "blade-scale1-1.h5")  # scale 1, higher "version"
    assert shipped_model("blade", root=tmp_path) == tmp_path / "blade-5.h5"  # the default scale, quickest
    assert shipped_model("blade", root=tmp_path, scale=1.0) == tmp_path / "blade-scale1-1.h5"
    with pytest.raises(ValueError, match="scale 0.5"):
        shipped_model("blade", root=tmp_path, scale=0.5)


def test_a_model_trained_at_another_scale_or_scene_is_refused():
    from granrom.core.rom.modelfile import load_model
    from granrom.core.rom.scene_setup import resolve_scene_spec

    repo_models = Path(__file__).resolve().parents[2] / "models"
    m = load_model(repo_models / "blade-5.h5")
    spec, _ = resolve_scene_spec(m, scene="blade", scale=0.25)
    assert spec.scale == 0.25
    with pytest.raises(ValueError, match="scale 0.25, not 1"):
        resolve_scene_spec(m, scene="blade", scale=1.0)
    with pytest.raises(ValueError, match="blade scene, not 'pile'"):
        resolve_scene_spec(m, scene="pile")


def test_serve_refuses_a_model_of_another_scale_before_starting(tmp_path):
    model = Path(__file__).resolve().parents[2] / "models" / "pile-1.h5"  # trained at scale 0.25
    proc = subprocess.run([sys.executable, "-m", "granrom.core.cli", "serve", "--scene", "pile", "--scale", "1",
                           "--model", str(model), "--model-dir", str(tmp_path / "reg")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "trained at scale 0.25, not 1" in proc.stderr + proc.stdout


def test_scale_asked_wins_over_a_registry_model_of_another_scale(tmp_path):
    """`granrom serve --scene pile --scale 0.5` after a scale-0.25 session: the registry's active
    model (pile-1, scale 0.25) is not used; the shipped scale-0.5 model is."""
    from granrom.server.registry import Registry
    from granrom.server.serve import with_shipped_model
    from granrom.server.settings import Settings

    repo_models = Path(__file__).resolve().parents[2] / "models"
    shipped = sorted(repo_models.glob("pile-scale0.5-*.h5"))
    if not shipped:
        pytest.skip("needs the shipped scale-0.5 pile model")
    reg = Registry(tmp_path / "reg", "pile")
    e = reg.store_path(repo_models / "pile-1.h5")
    reg.set_active(e["name"], e["version"])
    s, notes = with_shipped_model(Settings(scene="pile", scene_scale=0.5, model_dir=tmp_path / "reg"))
    assert Path(s.model).name.startswith("pile-scale0.5-") and "scale 0.25, not 0.5" in notes[0]
    assert Path(s.initial_state).name == Path(s.model).name  # its state, models/states/<model file name>
    s, notes = with_shipped_model(Settings(scene="pile", scene_scale=0.25, model_dir=tmp_path / "reg"))
    assert s.model is None and notes == []  # the active model has the scale asked: it stays
    s, notes = with_shipped_model(Settings(scene="pile", model_dir=tmp_path / "reg"))
    assert s.model is None and notes == []  # no scale asked: the active model stays
