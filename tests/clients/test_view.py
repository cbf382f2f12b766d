"""The live view (/view + /view/ws): WebSocket frames and the page in a real headless Chromium."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time

import httpx
import pytest

from .conftest import Served

# Runs `granrom serve` with the view router mounted if the app does not include it (yet).
LAUNCH = """
import sys
import granrom.server.api.app as appmod
from granrom.server.api.routers import view
_orig = appmod.create_app
def create_app(*a, **k):
    app = _orig(*a, **k)
    if not any(getattr(r, "path", None) == "/view" for r in app.routes):
        app.include_router(view.router)
    return app
appmod.create_app = create_app
from granrom.core.cli import main
sys.exit(main(sys.argv[1:]))
"""

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
                  "--remote-debugging-port=0"]


@pytest.fixture(scope="module")
def viewed(tmp_path_factory, models):
    s = Served(tmp_path_factory.mktemp("serve-view"), models["blade"], scene="blade", lockstep=False,
               launcher=[sys.executable, "-c", LAUNCH])
    yield s
    s.stop()


def test_page_is_served(viewed):
    r = httpx.get(viewed.url + "/view", timeout=5)
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert 'id="tick"' in r.text and "/view/ws" in r.text


def test_websocket_streams_frames_at_10hz_or_more(viewed):
    from websockets.sync.client import connect

    ws_url = viewed.url.replace("http", "ws") + "/view/ws?hz=20"
    frames = []
    with connect(ws_url, open_timeout=5) as ws:
        t0 = time.monotonic()
        while len(frames) < 20:
            frames.append(json.loads(ws.recv(timeout=5)))
        dt = time.monotonic() - t0
    assert 19 / dt >= 10.0, f"{19 / dt:.1f} frames/s"
    ticks = [f["tick"] for f in frames]
    assert ticks == sorted(ticks) and ticks[-1] > ticks[0]        # the loop advances between frames
    f = frames[-1]
    g = f["grid"]
    assert f["scene"] == "blade" and g["nx"] >= 1 and g["nz"] >= 1
    assert len(f["surface"]) == g["nx"] and len(f["u"]) == g["nx"] and len(f["u"][0]) == g["nz"]
    assert len(f["force"]) == 3                                    # the blade model has a force head


def _cdp_evaluate(ws, expr: str, msg_id: int):
    ws.send(json.dumps({"id": msg_id, "method": "Runtime.evaluate", "params": {"expression": expr,
                                                                                "returnByValue": True}}))
    while True:
        m = json.loads(ws.recv(timeout=10))
        if m.get("id") == msg_id:
            res = m.get("result", {})
            if "exceptionDetails" in res or "value" not in res.get("result", {}):
                return None   # the page is still loading
            return res["result"]["value"]


def test_page_updates_in_headless_chromium(viewed, tmp_path):
    exe = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if exe is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium chromium-driver)")
    from websockets.sync.client import connect

    proc = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", viewed.url + "/view"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        port = None
        deadline = time.monotonic() + 30
        while port is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line and proc.poll() is not None:
                pytest.fail(f"chromium exited with {proc.returncode}")
            if "DevTools listening on ws://" in line:
                port = int(line.split("ws://")[1].split("/")[0].rsplit(":", 1)[1])
        assert port is not None, "chromium did not report its DevTools endpoint"
        page = None
        while page is None and time.monotonic() < deadline:
            targets = httpx.get(f"http://127.0.0.1:{port}/json/list", timeout=5).json()
            page = next((t for t in targets if t.get("type") == "page" and "/view" in t.get("url", "")), None)
            time.sleep(0.1)
        assert page is not None, "no /view page target in chromium"
        with connect(page["webSocketDebuggerUrl"], open_timeout=10, max_size=None) as ws:
            expr = ("JSON.stringify({tick: document.getElementById('tick').textContent, "
                    "frames: +document.getElementById('frames').textContent, "
                    "fps: document.getElementById('fps').textContent, "
                    "state: document.getElementById('state').textContent})")
            first = None
            deadline = time.monotonic() + 20
            n = 0
            while time.monotonic() < deadline:
                n += 1
                v = _cdp_evaluate(ws, expr, n)
                first = json.loads(v) if v else None
                if first and first["frames"] > 0:
                    break
                time.sleep(0.1)
            assert first and first["frames"] > 0, f"the page received no frame: {first}"
            time.sleep(2.0)
            second = json.loads(_cdp_evaluate(ws, expr, n + 1))
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert int(second["tick"]) > int(first["tick"]), (first, second)
    rate = (second["frames"] - first["frames"]) / 2.0
    assert rate >= 10.0, f"page updated at {rate:.1f} frames/s: {first} -> {second}"
    assert float(second["fps"]) >= 10.0
    print(f"chromium: {rate:.1f} frames/s, ticks {first['tick']} -> {second['tick']}, state {second['state']}")
