"""The live view (/view, /view/ws, /view/frame) in a real headless Chromium, checked against the data.

The service runs in-process (:class:`granrom.server.testing.ServiceHarness` plus a real HTTP
port) in lockstep with the shipped models in the reduced scene, so the state is frozen between
steps: what the page draws can be compared pixel by pixel with what the loop computed. The page
exposes its axis mapping and the frame it drew on ``window.__view``; the screenshot is taken over
the DevTools protocol (``Page.captureScreenshot``) and decoded with Pillow if present, else here.

Checks: the surface line at a known column is drawn at the pixel row the page's own z mapping
gives for the loop's surface height there (and the page's mapping is metres: two ticks of the
axis one metre apart are ``scale`` px apart); a particle and the blade are drawn where the data
puts them; the extrapolation warning is hidden in a normal in-range run and shown, naming the
control, its value and range, when a control is out of the training envelope. The screenshots
go to docs/img/ when ``GRANROM_VIEW_SHOTS`` names a folder (how docs/img/view-*.png were made).
"""
from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import struct
import subprocess
import time
import zlib
from pathlib import Path

import httpx
import numpy as np
import pytest

from granrom.server.testing import ServiceHarness

ROOT = Path(__file__).resolve().parents[2]
MODELS = ROOT / "models"

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
                  "--hide-scrollbars", "--force-device-scale-factor=1", "--window-size=1020,1300",
                  "--remote-debugging-port=0"]


# -- PNG decoding (8-bit RGB/RGBA, non-interlaced: what Chromium writes) -------------------------
def decode_png(data: bytes) -> np.ndarray:
    """(h, w, 3) uint8 RGB of a PNG: Pillow when it is installed (matplotlib brings it), else the
    pure decoder below (seconds per screenshot, the same pixels)."""
    try:
        import io

        from PIL import Image
    except ImportError:
        return _decode_png(data)
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _decode_png(data: bytes) -> np.ndarray:
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, hdr = 8, [], None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    w, h, depth, ctype, _, _, interlace = hdr
    assert depth == 8 and ctype in (2, 6) and interlace == 0, hdr
    bpp = 3 if ctype == 2 else 4
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), dtype=np.uint8).reshape(h, 1 + w * bpp)
    out = np.zeros((h, w * bpp), dtype=np.int32)
    prev = np.zeros(w * bpp, dtype=np.int32)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 0xFF
        else:  # sub (1), average (3), paeth (4): sequential in x
            cur = np.zeros_like(line)
            for x in range(w * bpp):
                a = cur[x - bpp] if x >= bpp else 0
                b = prev[x]
                c = prev[x - bpp] if x >= bpp else 0
                if f == 1:
                    p = a
                elif f == 3:
                    p = (a + b) >> 1
                else:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[x] = (line[x] + p) & 0xFF
        out[y] = cur
        prev = cur
    return out.reshape(h, w, bpp)[:, :, :3].astype(np.uint8)


# -- a minimal DevTools-protocol client ---------------------------------------------------------
class Chromium:
    """Headless Chromium on ``url``, driven over its DevTools WebSocket."""

    def __init__(self, exe: str, url: str, profile: Path) -> None:
        from websockets.sync.client import connect

        self.proc = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", url],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self._id = 0
        self._stack = contextlib.ExitStack()
        try:
            port = None
            deadline = time.monotonic() + 30
            while port is None and time.monotonic() < deadline:
                line = self.proc.stderr.readline()
                if not line and self.proc.poll() is not None:
                    raise RuntimeError(f"chromium exited with {self.proc.returncode}")
                if "DevTools listening on ws://" in line:
                    port = int(line.split("ws://")[1].split("/")[0].rsplit(":", 1)[1])
            assert port is not None, "chromium did not report its DevTools endpoint"
            page = None
            while page is None and time.monotonic() < deadline:
                targets = httpx.get(f"http://127.0.0.1:{port}/json/list", timeout=5).json()
                page = next((t for t in targets if t.get("type") == "page" and "/view" in t.get("url", "")), None)
                time.sleep(0.1)
            assert page is not None, "no /view page target in chromium"
            self.ws = self._stack.enter_context(connect(page["webSocketDebuggerUrl"], open_timeout=10, max_size=None))
        except BaseException:
            self.close()
            raise

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            m = json.loads(self.ws.recv(timeout=30))
            if m.get("id") == self._id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})

    def evaluate(self, expr: str):
        """The JSON-able value of ``expr`` in the page, or None while it throws (still loading)."""
        res = self.call("Runtime.evaluate", expression=expr, returnByValue=True)
        if "exceptionDetails" in res:
            return None
        return res.get("result", {}).get("value")

    def wait_for(self, expr: str, timeout: float = 20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            v = self.evaluate(expr)
            if v:
                return v
            time.sleep(0.1)
        raise TimeoutError(f"page condition not met: {expr}")

    def screenshot(self) -> bytes:
        h = int(self.evaluate("Math.ceil(document.body.getBoundingClientRect().bottom) + 12") or 1300)
        self.call("Emulation.setDeviceMetricsOverride", width=1020, height=h, deviceScaleFactor=1, mobile=False)
        time.sleep(0.3)  # a frame or two at the new size
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        self._stack.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def chromium_exe() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if exe is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium chromium-driver)")
    return exe


def save_shot(png: bytes, name: str) -> None:
    d = os.environ.get("GRANROM_VIEW_SHOTS")
    if d:
        Path(d).mkdir(parents=True, exist_ok=True)
        (Path(d) / name).write_bytes(png)


DRAWN = "(window.__view && window.__view.drawnTick === {tick}) ? JSON.stringify(window.__view.lastFrame) : null"
CANVAS = ("(() => {{ const r = document.getElementById('{id}').getBoundingClientRect(); "
          "return [r.left, r.top]; }})()")


def page_px(br: Chromium, expr: str) -> float:
    return float(br.evaluate(f"window.__view.{expr}"))


# -- fixtures -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pile(tmp_path_factory):
    with ServiceHarness(tmp_path_factory.mktemp("view-pile"), lockstep=True, scene="pile", mode="reduced",
                        model=MODELS / "pile-1.h5", initial_state=MODELS / "states" / "pile-1.h5") as h:
        h.serve_http()
        yield h


@pytest.fixture(scope="module")
def blade(tmp_path_factory):
    with ServiceHarness(tmp_path_factory.mktemp("view-blade"), lockstep=True, scene="blade", mode="reduced",
                        model=MODELS / "blade-5.h5") as h:
        h.serve_http()
        yield h


def _advance(h: ServiceHarness, controls: dict, seq: int, n: int) -> dict:
    h.zc.send_control(controls, seq=seq)
    h.drain(0.1)
    h.step(n)
    return h.client.get("/view/frame").json()


# -- the data -----------------------------------------------------------------------------------
def test_page_and_frame_are_served(pile):
    r = httpx.get(pile.url + "/view", timeout=5)
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert "/view/ws" in r.text and "window.__view" in r.text
    assert "http://" not in r.text and "https://" not in r.text   # self-hosted: no external assets
    f = _advance(pile, {"outlet_velocity": 0.2}, 1, 2)
    geo = f["geometry"]
    names = {w["name"] for w in geo["walls"]}
    assert names == {"hopper_left", "hopper_right"} and geo["outlet"]["x0"] < 0 < geo["outlet"]["x1"]
    assert f["particles"]["n"] == pile.loop.runtime.particles.n and len(f["particles"]["x"]) == f["particles"]["shown"]
    p, P = pile.loop.runtime.particles, f["particles"]
    assert np.allclose(np.asarray(P["x"]) * P["unit"], p.x[:p.n, 0], atol=1e-4)   # lockstep: frozen, all shown
    assert np.allclose(np.asarray(P["r"]) * P["unit"], p.radius[:p.n], atol=1e-4)
    small = pile.client.get("/view/frame", params={"particles": 100}).json()["particles"]
    assert small["shown"] <= 100 and len(small["z"]) == small["shown"]
    assert [c["name"] for c in f["controls"]] == ["outlet_velocity", "emitter_rate", "emitter_x"]


def test_websocket_streams_frames(pile):
    from websockets.sync.client import connect

    with connect(pile.url.replace("http", "ws") + "/view/ws?hz=20&particles=50", open_timeout=5) as ws:
        frames = [json.loads(ws.recv(timeout=5)) for _ in range(3)]
        pile.step(1)
        t = frames[-1]["tick"]
        deadline = time.monotonic() + 10
        while frames[-1]["tick"] == t and time.monotonic() < deadline:
            frames.append(json.loads(ws.recv(timeout=5)))
    assert frames[-1]["tick"] == t + 1
    f = frames[-1]
    g = f["grid"]
    assert len(f["surface"]) == g["nx"] and len(f["u"]) == g["nx"] and len(f["u"][0]) == g["nz"]
    assert f["particles"]["shown"] <= 50


def test_envelope_warning_names_the_input(pile):
    """A fresh service runs at zero controls: the predictor's strict flag may be on (0 m/s is
    below the smallest sampled outlet velocity) but the material is at rest and the view does
    not warn; a control beyond the envelope is named with its value and range."""
    f = _advance(pile, {"outlet_velocity": 0.0}, 10, 1)
    assert f["envelope"]["outside"] is False and f["envelope"]["at_rest"] is True
    f = _advance(pile, {"outlet_velocity": 0.2}, 11, 1)
    assert f["envelope"]["outside"] is False and f["envelope"]["message"] is None
    f = _advance(pile, {"outlet_velocity": 0.9}, 12, 1)
    env = f["envelope"]
    assert env["outside"] and [c["name"] for c in env["controls"]] == ["outlet_velocity"]
    assert "outlet_velocity = 0.9 m/s" in env["message"] and "[0.00616, 0.469]" in env["message"]


# -- the page in Chromium -----------------------------------------------------------------------
def _surface_rows(img: np.ndarray, x: int, y_lo: int, y_hi: int) -> list[int]:
    """Rows in column x (image px) between y_lo and y_hi whose colour is the surface's red."""
    col = img[y_lo:y_hi, x].astype(int)
    red = (col[:, 0] > 180) & (col[:, 1] < 90) & (col[:, 2] < 90)
    return (np.flatnonzero(red) + y_lo).tolist()


def _play(h: ServiceHarness, br: Chromium, phases, seq: int, chunk: int = 5) -> dict:
    """Step through ``phases`` ((controls, ticks), ...) ``chunk`` ticks at a time, waiting for the
    page to draw each (so its time plots get a point per chunk); returns the last frame."""
    for controls, n in phases:
        seq += 1
        h.zc.send_control(controls, seq=seq)
        h.drain(0.1)
        for _ in range(n // chunk):
            tick = h.step(chunk)["tick"]
            br.wait_for(DRAWN.format(tick=tick))
    return h.client.get("/view/frame").json()


def test_pile_page_draws_what_the_loop_computed(pile, tmp_path):
    exe = chromium_exe()
    _advance(pile, {"outlet_velocity": 0.1}, 20, 1)
    br = Chromium(exe, pile.url + "/view", tmp_path / "profile")
    try:
        br.wait_for("window.__view && window.__view.frames > 0")
        f = _play(pile, br, [({"outlet_velocity": 0.1}, 16),
                             ({"outlet_velocity": 0.3, "emitter_rate": 80.0, "emitter_x": 1.2}, 32),
                             ({"outlet_velocity": 0.2, "emitter_rate": 80.0, "emitter_x": 1.2}, 32)], 20, chunk=8)
        tick = f["tick"]
        out = pile.loop.last_outputs
        surface = np.asarray(out.surface, dtype=np.float64).mean(axis=1)    # what the loop computed
        drawn = json.loads(br.wait_for(DRAWN.format(tick=tick)))
        assert drawn["envelope"]["outside"] is False
        assert br.evaluate("document.getElementById('warn').hidden") is True
        assert br.evaluate("getComputedStyle(document.getElementById('warn')).display") == "none"
        png = br.screenshot()
        left, top = br.evaluate(CANVAS.format(id="field"))
        g = drawn["grid"]
        # the tallest column: its surface is well inside the plot
        i = int(np.argmax(surface))
        xc = g["x0"] + (i + 0.5) * g["dx"]
        px = round(left + page_px(br, f"xToPx({xc})"))
        want = top + page_px(br, f"zToPx({surface[i]})")
        one_metre = page_px(br, "zToPx(0)") - page_px(br, "zToPx(1)")
        assert one_metre == pytest.approx(page_px(br, "scale")) and one_metre > 50
        assert page_px(br, "xToPx(1)") - page_px(br, "xToPx(0)") == pytest.approx(one_metre)   # equal aspect
        # a particle of the sample, drawn at its position
        P = drawn["particles"]
        k = int(np.argmax(np.where(np.asarray(P["state"]) == 0, P["r"], 0.0)))   # the largest reduced one
        px_, pz_ = P["x"][k] * P["unit"], P["z"][k] * P["unit"]
        ppx = (round(left + page_px(br, f"xToPx({px_})")), round(top + page_px(br, f"zToPx({pz_})")))
        # the left hopper wall: the midpoint of the sidewall
        (xa, za), (xb, zb) = drawn["geometry"]["walls"][0]["pts"][2:4]
        wpx = (round(left + page_px(br, f"xToPx({(xa + xb) / 2})")), round(top + page_px(br, f"zToPx({(za + zb) / 2})")))
        # now push the outlet past its envelope: the warning appears and names it
        f2 = _advance(pile, {"outlet_velocity": 0.9}, 40, 1)
        br.wait_for(DRAWN.format(tick=f2["tick"]))
        warn = br.wait_for("(() => { const w = document.getElementById('warn'); "
                           "return !w.hidden && getComputedStyle(w).display !== 'none' ? w.textContent : null; })()")
        png_warn = br.screenshot()
        plot = br.evaluate("window.__view.plot")
        wbox = br.evaluate("(() => { const r = document.getElementById('warn').getBoundingClientRect(); "
                           "return [r.left, r.top, r.width, r.height]; })()")
    finally:
        br.close()
        _advance(pile, {"outlet_velocity": 0.2}, 41, 1)
    save_shot(png, "view-pile.png")
    save_shot(png_warn, "view-pile-outside.png")
    img = decode_png(png)
    rows = _surface_rows(img, px, int(top + plot["top"]), int(top + plot["top"] + plot["height"]))
    assert rows, f"no surface line drawn in column {px}"
    assert min(abs(r - want) for r in rows) <= 2.0, (rows, want, surface[i])
    # particle: sand/brown, not the white background
    r, gr, b = img[ppx[1], ppx[0]].astype(int)
    assert r > gr > b and r - b > 40, (ppx, img[ppx[1], ppx[0]])   # warm sand, whatever the speed tint
    # hopper wall: dark grey
    assert img[wpx[1], wpx[0]].astype(int).max() < 90, (wpx, img[wpx[1], wpx[0]])
    assert "outlet_velocity = 0.9 m/s" in warn and "training range [0.00616, 0.469]" in warn
    iw = decode_png(png_warn)
    cy, cx = int(wbox[1] + wbox[3] / 2), int(wbox[0] + 4)
    rr, gg, bb = iw[cy, cx].astype(int)
    assert rr > 150 and gg < 70 and bb < 70, iw[cy, cx]          # the red banner is on screen


def test_blade_page_draws_blade_and_force(blade, tmp_path):
    exe = chromium_exe()
    _advance(blade, {"blade_velocity": 0.0}, 1, 1)
    br = Chromium(exe, blade.url + "/view", tmp_path / "profile")
    try:
        br.wait_for("window.__view && window.__view.frames > 0")
        # the page accumulates the controls and the force over these ticks
        f = _play(blade, br, [({"blade_velocity": 0.5, "blade_vertical_velocity": 0.0}, 24),
                              ({"blade_velocity": 0.8, "blade_vertical_velocity": -0.05}, 24),
                              ({"blade_velocity": 0.6, "blade_vertical_velocity": 0.0}, 24)], 1, chunk=8)
        drawn = json.loads(br.wait_for(DRAWN.format(tick=f["tick"])))
        assert br.evaluate("document.getElementById('warn').hidden") is True
        png = br.screenshot()
        left, top = br.evaluate(CANVAS.format(id="field"))
        (xe, ze), (xj, zj) = drawn["geometry"]["blade"][:2]
        bpx = (round(left + page_px(br, f"xToPx({(xe + xj) / 2})")), round(top + page_px(br, f"zToPx({(ze + zj) / 2})")))
        fl, ft = br.evaluate(CANVAS.format(id="force"))
        fx = drawn["force"][0]
        fpx = (round(fl + page_px(br, f"series.force.T({drawn['sim_time']})")),
               round(ft + page_px(br, f"series.force.Y({fx})")))
        n_hist = br.evaluate("window.__view.series.force ? 1 : 0")
    finally:
        br.close()
    save_shot(png, "view-blade.png")
    img = decode_png(png)
    assert drawn["force"] == pytest.approx([float(v) for v in blade.loop.last_outputs.blade_force[:3]], rel=1e-6)
    rgb = img[bpx[1], bpx[0]].astype(int)
    assert rgb[2] > 130 and rgb[0] < 80, (bpx, rgb)            # the blade's blue at its data position
    assert n_hist == 1
    # the fx trace ends at the latest force value (red line within 2 px of its row)
    col = img[fpx[1] - 4:fpx[1] + 5, fpx[0] - 2].astype(int)
    assert ((col[:, 0] > 150) & (col[:, 2] < 110)).any(), (fpx, col.tolist())


def test_fallback_png_decoder_matches_pillow():
    Image = pytest.importorskip("PIL.Image")
    import io

    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (23, 17, 3), dtype=np.uint8)
    img[5:12] = img[5]                       # flat rows and gradients: the encoder mixes filters
    img[:, 3:9] = np.arange(6, dtype=np.uint8)[None, :, None] * 40
    for mode in ("RGB", "RGBA"):
        buf = io.BytesIO()
        Image.fromarray(img).convert(mode).save(buf, format="PNG", optimize=True)
        assert np.array_equal(_decode_png(buf.getvalue()), img)


def test_realtime_predict_page_follows_the_loop(tmp_path):
    """Real-time loop, sensor-driven predict runtime (the shipped blade model, envelope
    blade_velocity [-1.50, 1.49] m/s): the page keeps drawing new ticks, and its warning follows
    the control in and out of the envelope."""
    exe = chromium_exe()
    with ServiceHarness(tmp_path / "svc", lockstep=False, scene="blade", mode="predict", watchdog_s=5.0,
                        model=MODELS / "blade-5.h5") as h:
        h.serve_http()
        h.zc.send_control({"blade_velocity": 0.5}, seq=1)
        br = Chromium(exe, h.url + "/view", tmp_path / "profile")
        try:
            first = br.wait_for("window.__view && window.__view.lastFrame && window.__view.lastFrame.envelope "
                                "&& !window.__view.lastFrame.envelope.outside ? window.__view.drawnTick : null")
            assert br.evaluate("document.getElementById('warn').hidden") is True
            br.wait_for(f"window.__view.drawnTick > {first} + 5")   # ticks keep coming
            assert br.evaluate("window.__view.lastFrame.geometry.blade.length") == 3
            h.zc.send_control({"blade_velocity": 2.0}, seq=2)
            warn = br.wait_for("(() => { const w = document.getElementById('warn'); "
                               "return w.hidden ? null : w.textContent; })()")
            assert "blade_velocity = 2 m/s is outside the training range [-1.5, 1.49] m/s" in warn, warn
            h.zc.send_control({"blade_velocity": 0.6}, seq=3)
            br.wait_for("document.getElementById('warn').hidden")
        finally:
            br.close()
