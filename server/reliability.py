"""``granrom bench reliability``: bad input, faults and load against a real ``granrom serve``.

The bench starts the service itself (a ``granrom serve`` subprocess on free loopback ports, with a
synthetic model from :func:`granrom.server.testing.make_test_model`), tries each case and records
``Case(name, kind, held, detail)``. Kinds:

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

The functions here are also used by tests/hardening (with short durations).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from granrom.core import wire
from granrom.server.testing import die_with_parent

RSS_BOUND_MB = 256.0
"""A zenoh or REST case 'keeps memory bounded' when the server's RSS grows by less than this."""

TOKEN = "reliability-token"


@dataclass
class Case:
    """One tried case: ``held`` is whether the service behaved as required; ``detail`` says what
    was tried and measured."""

    name: str
    kind: str
    held: bool
    detail: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float:
    """Resident set size of process ``pid`` in MB (from /proc), or nan if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` (all its threads) in s (from /proc), or nan."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def granrom_command() -> list[str]:
    """How to run the ``granrom`` console script of this interpreter."""
    exe = Path(sys.executable).with_name("granrom")
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-c", "import sys; from granrom.core.cli import main; sys.exit(main())"]


# ------------------------------------------------------------------------------ the service
class ServiceProcess:
    """A ``granrom serve`` subprocess on free loopback ports with its own model directory.

    Args:
        root: working directory (model registry, config, log).
        model: model file to register and activate at start (None: the registry's active one).
        token: bearer token for state-changing calls.
        zenoh_connect: router endpoint (client mode) instead of listening as a peer.
        settings: further Settings fields (e.g. ``mode``, ``reduced_particles``,
            ``max_upload_bytes``).
    """

    def __init__(self, root: str | os.PathLike, model: str | os.PathLike | None = None, *,
                 token: str = TOKEN, zenoh_connect: str | None = None, model_dir=None,
                 preexec: Callable[[], None] | None = None, **settings) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.model = model
        self.token = token
        self.port = free_port()
        self.zenoh_port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.zenoh_connect = zenoh_connect
        self.model_dir = Path(model_dir) if model_dir is not None else self.root / "registry"
        self.settings = dict(settings)
        self.preexec = preexec
        self.proc: subprocess.Popen | None = None
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.log_path = self.root / "serve.log"

    def config(self) -> dict:
        c = dict(scene="pile", model_dir=str(self.model_dir), host="127.0.0.1", port=self.port,
                 token=self.token, status_hz=10.0, check_scene_grid=False)
        if self.model is not None:
            c["model"] = str(self.model)
        if self.zenoh_connect:
            c.update(zenoh_mode="client", zenoh_connect=[self.zenoh_connect])
        else:
            c.update(zenoh_listen=[self.endpoint])
        c.update(self.settings)
        return c

    def start(self, timeout: float = 180.0) -> "ServiceProcess":
        cfg = self.root / "serve.json"
        cfg.write_text(json.dumps(self.config()))
        env = {k: v for k, v in os.environ.items() if not k.startswith("GRANROM_")}
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(granrom_command() + ["serve", "--config", str(cfg), "--log-level", "warning"],
                                     stdout=log, stderr=subprocess.STDOUT, env=env, cwd=self.root,
                                     preexec_fn=self._preexec)
        log.close()
        self.wait_ready(timeout)
        return self

    def _preexec(self) -> None:
        die_with_parent()
        if self.preexec is not None:
            self.preexec()

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait_ready(self, timeout: float = 180.0, need_model: bool = True) -> None:
        import httpx

        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            if not self.alive():
                raise RuntimeError(f"granrom serve exited ({self.proc.returncode}); log:\n{self.log_tail()}")
            try:
                r = httpx.get(self.base_url + "/health/ready", timeout=2.0)
                last = r.json()
                if r.status_code == 200 or (not need_model and last.get("loop_ticking")):
                    return
            except (httpx.HTTPError, ValueError) as exc:
                last = str(exc)
            time.sleep(0.2)
        raise TimeoutError(f"service not ready in {timeout} s: {last}; log:\n{self.log_tail()}")

    def log_tail(self, n: int = 3000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def http(self, **kw):
        import httpx

        return httpx.Client(base_url=self.base_url, timeout=kw.pop("timeout", 30.0), **kw)

    def auth(self, token: str | None = None) -> dict:
        return {"Authorization": f"Bearer {token or self.token}"}

    def status(self) -> dict:
        import httpx

        return httpx.get(self.base_url + "/status", timeout=10.0).json()

    def live(self) -> bool:
        import httpx

        try:
            return self.alive() and httpx.get(self.base_url + "/health/live", timeout=5.0).status_code == 200
        except httpx.HTTPError:
            return False

    def rss(self) -> float:
        return rss_mb(self.pid) if self.alive() else float("nan")

    def kill(self) -> None:
        """SIGKILL (no cleanup at all)."""
        if self.alive():
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.kill()

    def __enter__(self) -> "ServiceProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class Listener:
    """A zenoh peer connected to the service: publishes inputs, counts outputs and errors."""

    def __init__(self, keys: wire.Keys, endpoint: str) -> None:
        import zenoh

        from granrom.server.zenoh_bridge import make_config

        self.keys = keys
        self.session = zenoh.open(make_config("peer", listen=(), connect=(endpoint,)))
        self._lock = threading.Lock()
        self.errors: list[dict] = []
        self.n_errors = 0
        self.last_velocity: tuple[float, bytes] | None = None
        self.n_velocity = 0
        self._subs = [self.session.declare_subscriber(keys.error, self._on_error),
                      self.session.declare_subscriber(keys.velocity, self._on_velocity)]
        self._pubs: dict[str, object] = {}

    def _on_error(self, s) -> None:
        with self._lock:
            self.n_errors += 1
            if len(self.errors) < 5000:
                self.errors.append(json.loads(s.payload.to_bytes()))

    def _on_velocity(self, s) -> None:
        with self._lock:
            self.n_velocity += 1
            self.last_velocity = (time.perf_counter(), s.payload.to_bytes()[:wire.HEADER_SIZE])

    def pub(self, rel: str):
        import zenoh

        p = self._pubs.get(rel)
        if p is None:
            p = self._pubs[rel] = self.session.declare_publisher(
                self.keys.key(rel), congestion_control=zenoh.CongestionControl.BLOCK)
        return p

    def put(self, rel: str, payload: bytes) -> None:
        self.pub(rel).put(payload)

    def last_seq(self) -> int | None:
        with self._lock:
            lv = self.last_velocity
        if lv is None:
            return None
        return int(wire.HEADER.unpack_from(lv[1] + b"\0" * max(0, wire.HEADER_SIZE - len(lv[1])), 0)[10])

    def wait_seq(self, seq: int, timeout: float = 10.0) -> bool:
        """True once an out/velocity frame echoes control ``seq``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.last_seq() == seq:
                return True
            time.sleep(0.01)
        return False

    def wait_velocity(self, timeout: float = 10.0) -> bool:
        with self._lock:
            n0 = self.n_velocity
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if self.n_velocity > n0:
                    return True
            time.sleep(0.02)
        return False

    def error_snapshot(self) -> tuple[int, list[dict]]:
        with self._lock:
            return self.n_errors, list(self.errors)

    def close(self) -> None:
        for p in self._pubs.values():
            with contextlib.suppress(Exception):
                p.undeclare()
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()


# --------------------------------------------------------------------------- bad payloads
def _patch(b: bytes, offset: int, new: bytes) -> bytes:
    return b[:offset] + new + b[offset + len(new):]


def bad_inputs(grid, names: list[str], ranges: dict[str, tuple[float, float]]) -> list[tuple[str, str, str, Callable[[], bytes]]]:
    """The malformed inputs: (name, key relative to the prefix, expected error kind, make payload).

    ``grid`` is the model's GridSpec, ``ranges`` the service's allowed control ranges.
    Payloads are built lazily (the oversized one is 64 MB).
    """
    nx, ny, _ = grid.shape
    vs = grid.voxel_size
    top = float(grid.origin[2] + 0.5 * grid.extent[2])
    good_map = np.full((nx, ny), top, dtype=np.float32)
    org = (float(grid.origin[0]), float(grid.origin[1]), 0.0)
    sp = (float(vs[0]), float(vs[1]), 0.0)

    def hm(a, origin=org, spacing=sp) -> bytes:
        return wire.encode_array(a, origin=origin, spacing=spacing)

    good = hm(good_map)
    name = names[0]
    lo, hi = ranges.get(name, (-1.0, 1.0))
    span = max(hi - lo, 1.0)

    def ctl(text: str) -> Callable[[], bytes]:
        return lambda: text.encode()

    def oversized() -> bytes:
        # a valid header for a (4097, 4097) float32 map: 64 MiB + 80 bytes, above the 64 MiB limit
        n = 4097
        head = wire.HEADER.pack(wire.MAGIC, wire.VERSION, 1, 2, n, n, 0, 0, 0, 0.0, 0, 0, n * n * 4, *org, *sp)
        return head + bytes(n * n * 4)

    nanmap = good_map.copy()
    nanmap[0, 0] = np.nan
    infmap = good_map.copy()
    infmap[-1, -1] = np.inf
    return [
        ("height_map.bad_magic", "in/height_map", "height_map", lambda: b"XXXX" + good[4:]),
        ("height_map.bad_version", "in/height_map", "height_map", lambda: _patch(good, 4, (7).to_bytes(2, "little"))),
        ("height_map.unknown_dtype", "in/height_map", "height_map", lambda: _patch(good, 6, bytes([9]))),
        ("height_map.float64", "in/height_map", "height_map", lambda: hm(good_map.astype(np.float64))),
        ("height_map.3d_shape", "in/height_map", "height_map", lambda: hm(good_map[..., None])),
        ("height_map.unused_shape_nonzero", "in/height_map", "height_map",
         lambda: _patch(good, 8 + 4 * 3, (5).to_bytes(4, "little"))),
        ("height_map.data_bytes_lie", "in/height_map", "height_map",
         lambda: _patch(good, 52, (len(good)).to_bytes(4, "little"))),
        ("height_map.truncated_header", "in/height_map", "height_map", lambda: good[:40]),
        ("height_map.truncated_data", "in/height_map", "height_map", lambda: good[:-3]),
        ("height_map.empty", "in/height_map", "height_map", lambda: b""),
        ("height_map.oversized_64MB", "in/height_map", "height_map", oversized),
        ("height_map.beyond_transport_limit_100MB", "in/height_map", None, lambda: bytes(100 << 20)),
        ("height_map.nan", "in/height_map", "height_map", lambda: hm(nanmap)),
        ("height_map.inf", "in/height_map", "height_map", lambda: hm(infmap)),
        ("height_map.nan_spacing", "in/height_map", "height_map", lambda: hm(good_map, spacing=(np.nan, sp[1], 0.0))),
        ("height_map.zero_spacing", "in/height_map", "height_map", lambda: hm(good_map, spacing=(0.0, 0.0, 0.0))),
        ("height_map.wrong_grid", "in/height_map", "height_map",
         lambda: hm(good_map[: max(1, nx // 2), :], origin=(org[0] + grid.extent[0], org[1], 0.0))),
        ("control.not_json", "in/control", "control", ctl("\xff\xfe not json")),
        ("control.nan", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": NaN}}}}')),
        ("control.inf", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": 1e999}}}}')),
        ("control.negative", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": {lo - 10 * span}}}}}')),
        ("control.huge", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": 1e300}}}}')),
        ("control.unknown_name", "in/control", "control", ctl('{"seq": 5, "controls": {"no_such_control": 0.1}}')),
        ("control.negative_seq", "in/control", "control", ctl(f'{{"seq": -1, "controls": {{"{name}": {lo}}}}}')),
        ("control.string_value", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": "0.1"}}}}')),
        ("control.deep_nesting", "in/control", "control", ctl("[" * 2000 + "]" * 2000)),
        ("control.too_long", "in/control", "control", ctl('{"seq": 5, "controls": {}, "t_sent": ' + "1" * 5000 + "}")),
        ("control.array_payload", "in/control", "control", lambda: good),
        # a valid JSON integer too large for a float64 (OverflowError in float(); killed the loop)
        ("control.400_digit_int", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": {"9" * 400}}}}}')),
        ("control.400_digit_t_sent", "in/control", "control", ctl('{"seq": 5, "controls": {}, "t_sent": ' + "9" * 400 + "}")),
        ("control.5000_digit_int", "in/control", "control", ctl(f'{{"seq": 5, "controls": {{"{name}": {"9" * 5000}}}}}')),
        ("unknown_key.in_foo", "in/foo", "other", lambda: b"hello"),
        ("unknown_key.in_control_sub", "in/control/extra", "other", ctl('{"seq": 1, "controls": {}}')),
    ]


def _send(listener: Listener, rel: str, payload: bytes, rate_hz: float, seconds: float,
          max_count: int | None = None) -> tuple[int, float]:
    """Publish ``payload`` at ``rate_hz`` for ``seconds`` (batched pacing); returns (sent, wall s)."""
    pub = listener.pub(rel)
    t0 = time.perf_counter()
    n = 0
    end = t0 + seconds
    while True:
        now = time.perf_counter()
        if now >= end or (max_count is not None and n >= max_count):
            break
        due = int((now - t0) * rate_hz) + 1
        while n < due and (max_count is None or n < max_count):
            pub.put(payload)
            n += 1
        nxt = t0 + n / rate_hz
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(min(d, 0.01))
    return n, time.perf_counter() - t0


def zenoh_input_cases(svc: ServiceProcess, listener: Listener, grid, names, ranges, *,
                      seconds_60hz: float = 1.0, seconds_flood: float = 1.0, flood_hz: float = 10_000.0,
                      big_flood_count: int = 20, only: str | None = None, log=print) -> list[Case]:
    """Each bad input at 60 Hz and as a flood; see the module docstring for what 'held' means."""
    cases = []
    good_seq = 4242
    lo, hi = ranges.get(names[0], (0.0, 1.0))
    good_val = float(np.clip(0.5 * (lo + hi), lo, hi))
    listener.put("in/control", wire.encode_control(good_seq, {names[0]: good_val}))
    if not listener.wait_seq(good_seq, 15.0):
        return [Case("zenoh.setup", "zenoh", False, {"error": "the service did not echo a good control"})]
    for name, rel, kind, make in bad_inputs(grid, names, ranges):
        if only and only not in name:
            continue
        payload = make()
        big = len(payload) > 1 << 20
        for style, rate, secs in (("60Hz", 60.0, seconds_60hz), ("flood", flood_hz, seconds_flood)):
            st0 = svc.status()
            ne0, _ = listener.error_snapshot()
            rss0 = svc.rss()
            cap = big_flood_count if big else None
            if big and style == "60Hz":
                cap = max(2, int(min(secs * 60, big_flood_count)))
            sent, wall = _send(listener, rel, payload, rate, secs, max_count=cap)
            # keep the watchdog quiet and prove good input still gets through after the bad one
            good_seq += 1
            listener.put("in/control", wire.encode_control(good_seq, {names[0]: good_val}))
            through = listener.wait_seq(good_seq, 10.0)
            time.sleep(0.2)
            st1 = svc.status()
            ne1, errs = listener.error_snapshot()
            rss1 = svc.rss()
            if kind is None:  # beyond the transport's message limit: dropped, never buffered
                rej = sum(st1["inputs"]["rejected"].values()) - sum(st0["inputs"]["rejected"].values())
                rcv = sum(st1["inputs"]["received"].values()) - sum(st0["inputs"]["received"].values()) - 1
                held = bool(svc.live() and through and (rss1 - rss0) < RSS_BOUND_MB)
                d = dict(style=style, key=rel, payload_bytes=len(payload), sent=sent, received=rcv,
                         dropped_by_transport=True, good_control_after=through,
                         missed_deadlines=st1["missed_deadlines"] - st0["missed_deadlines"],
                         rss_mb_before=round(rss0, 1), rss_mb_after=round(rss1, 1))
                cases.append(Case(f"zenoh.{name}.{style}", "zenoh", held, d))
                log(f"  {'held' if held else 'FAILED'}  zenoh.{name}.{style}: sent {sent}, {rcv} reached the loop, "
                    f"good control after: {through}, rss {rss0:.0f}->{rss1:.0f} MB")
                continue
            rej = st1["inputs"]["rejected"].get(kind, 0) - st0["inputs"]["rejected"].get(kind, 0)
            rcv = st1["inputs"]["received"].get(kind, 0) - st0["inputs"]["received"].get(kind, 0)
            mine = [e for e in errs[len(errs) - (ne1 - ne0):] if e.get("kind") == kind] if ne1 > ne0 else []
            reason = mine[-1]["reason"] if mine else None
            controls_kept = abs(st1["inputs"]["controls"].get(names[0], np.nan) - good_val) < 1e-9
            missed = st1["missed_deadlines"] - st0["missed_deadlines"]
            if kind == "control":
                rcv -= 1  # the good control sent after the bad ones
            held = bool(svc.live() and rej >= 1 and rej == rcv and (ne1 - ne0) >= 1 and reason
                        and through and controls_kept and (rss1 - rss0) < RSS_BOUND_MB)
            d = dict(style=style, key=rel, payload_bytes=len(payload), sent=sent, send_rate_hz=round(sent / wall, 1),
                     received=rcv, rejected=rej, out_error_messages=ne1 - ne0, reason=reason,
                     good_control_after=through, controls_kept=controls_kept, missed_deadlines=missed,
                     rss_mb_before=round(rss0, 1), rss_mb_after=round(rss1, 1))
            cases.append(Case(f"zenoh.{name}.{style}", "zenoh", held, d))
            log(f"  {'held' if held else 'FAILED'}  zenoh.{name}.{style}: sent {sent} at {d['send_rate_hz']} Hz, "
                f"rejected {rej}/{rcv} received, {ne1 - ne0} on out/error, missed {missed}, "
                f"rss {rss0:.0f}->{rss1:.0f} MB; {reason}")
    return cases


# ------------------------------------------------------------------------------ REST cases
def _mutated_models(src: Path, out: Path, other_scene_model: Path | None) -> dict[str, Path]:
    """Bad model files derived from a valid one: truncated, corrupted, wrong shape, NaN, ..."""
    import h5py

    out.mkdir(parents=True, exist_ok=True)
    data = src.read_bytes()
    files = {}
    p = out / "truncated.h5"
    p.write_bytes(data[: len(data) // 2])
    files["truncated_hdf5"] = p
    p = out / "header_only.h5"
    p.write_bytes(data[:512])
    files["header_only_hdf5"] = p
    rng = np.random.default_rng(0)
    b = bytearray(data)
    for i in rng.integers(len(b) // 4, len(b), 64):
        b[i] ^= 0xFF
    p = out / "corrupted.h5"
    p.write_bytes(bytes(b))
    files["corrupted_hdf5"] = p
    p = out / "garbage.h5"
    p.write_bytes(rng.bytes(len(data)))
    files["random_bytes"] = p

    def edit(name: str, fn) -> None:
        q = out / f"{name}.h5"
        shutil.copyfile(src, q)
        with h5py.File(q, "r+") as f:
            fn(f)
        files[name] = q

    def wrong_shape(f):
        c = f["velocity/intercept"][()]
        del f["velocity/intercept"]
        f["velocity/intercept"] = np.concatenate([c, c[:3]])

    def nan_coef(f):
        g = f["velocity/coef"] if "coef" in f["velocity"] else f["velocity/lowrank/left"]
        a = g[()]
        a.flat[0] = np.nan
        g[...] = a

    def wrong_grid_shape(f):
        f["grid"].attrs["shape"] = np.array([2, 2, 2])

    def huge_grid(f):  # metadata claims an enormous grid (checked before any array is read)
        f["grid"].attrs["shape"] = np.array([100000, 100000, 100000])

    def wrong_schema(f):
        f.attrs["schema_version"] = 99

    def neg_alpha(f):
        f.attrs["alpha"] = -1.0
        f["velocity"].attrs["alpha"] = -1.0

    edit("wrong_shape", wrong_shape)
    edit("nan_coefficients", nan_coef)
    edit("wrong_grid_shape", wrong_grid_shape)
    edit("huge_grid_claim", huge_grid)
    edit("wrong_schema_version", wrong_schema)
    edit("negative_alpha", neg_alpha)
    if other_scene_model is not None:
        files["other_scene"] = Path(other_scene_model)
    return files


def _upload(c, path_or_bytes, name=None, version=None, headers=None):
    body = path_or_bytes.read_bytes() if isinstance(path_or_bytes, Path) else path_or_bytes
    data = {k: v for k, v in (("name", name), ("version", version)) if v is not None}
    return c.post("/models", files={"file": ("m.h5", body, "application/octet-stream")}, data=data,
                  headers=headers)


def _stream_body(total: int, boundary: str, chunk: int = 1 << 20) -> Iterator[bytes]:
    """A multipart body with a ``file`` part of ``total`` zero bytes, generated chunk by chunk."""
    yield (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.h5\"\r\n"
           "Content-Type: application/octet-stream\r\n\r\n").encode()
    zero = bytes(chunk)
    left = total
    while left > 0:
        n = min(chunk, left)
        yield zero if n == chunk else zero[:n]
        left -= n
    yield f"\r\n--{boundary}--\r\n".encode()


def big_upload(svc: ServiceProcess, total: int, with_length: bool) -> tuple[int | str, float]:
    """POST a ``total``-byte file from a generator (never held in memory); (status or error, s)."""
    import httpx

    boundary = "granromreliabilityboundary"
    headers = dict(svc.auth())
    headers["Content-Type"] = f"multipart/form-data; boundary={boundary}"
    if with_length:
        head = sum(len(b) for b in _stream_body(0, boundary))
        headers["Content-Length"] = str(head + total)
    t0 = time.perf_counter()
    try:
        r = httpx.post(svc.base_url + "/models", content=_stream_body(total, boundary), headers=headers,
                       timeout=120.0)
        return r.status_code, time.perf_counter() - t0
    except httpx.HTTPError as exc:
        return f"{type(exc).__name__}: {exc}", time.perf_counter() - t0


def registry_consistent(model_dir: Path) -> tuple[bool, dict]:
    """index.json parses, every entry's file exists with its sha256, no temp or orphan files."""
    import hashlib

    d: dict = {}
    try:
        idx = json.loads((model_dir / "index.json").read_text())
    except (OSError, ValueError) as exc:
        return False, {"error": f"index unreadable: {exc}"}
    files = {p.name for p in (model_dir / "files").iterdir()} if (model_dir / "files").exists() else set()
    listed = {e["file"] for e in idx["models"].values()}
    bad_hash = [k for k, e in idx["models"].items() if (model_dir / "files" / e["file"]).is_file()
                and hashlib.sha256((model_dir / "files" / e["file"]).read_bytes()).hexdigest() != e["sha256"]]
    temps = [p.name for p in model_dir.rglob("*.tmp")]
    d.update(models=len(idx["models"]), active=idx.get("active"), missing=sorted(listed - files),
             orphans=sorted(files - listed), bad_hash=bad_hash, temp_files=temps)
    ok = not (d["missing"] or d["orphans"] or bad_hash or temps) and (idx.get("active") in (None, *idx["models"]))
    return ok, d


def rest_cases(svc: ServiceProcess, good_model: Path, other_scene_model: Path | None, work: Path, *,
               big_bytes: int = 1 << 30, schemathesis_examples: int = 20, schemathesis_seconds: float = 60.0,
               schemathesis: bool = True, log=print) -> list[Case]:
    cases: list[Case] = []

    def add(name, held, **d):
        cases.append(Case(f"rest.{name}", "rest", bool(held), d))
        log(f"  {'held' if held else 'FAILED'}  rest.{name}: {d}")

    with svc.http() as c:
        # bad files: 422 with a reason, nothing stored
        for name, p in _mutated_models(good_model, work / "bad", other_scene_model).items():
            n0 = len(c.get("/models").json())
            r = _upload(c, p, headers=svc.auth())
            n1 = len(c.get("/models").json())
            reason = r.json().get("detail") if r.headers.get("content-type", "").startswith("application/json") else r.text
            ok = r.status_code == 422 and n1 == n0 and isinstance(reason, str)
            if name == "corrupted_hdf5" and r.status_code == 201:  # flips that hit only unused bytes
                ok = True
            add(f"upload.{name}", ok, status=r.status_code, reason=str(reason)[:200])
        # size limit
        rss0 = svc.rss()
        for with_len in (True, False):
            st, secs = big_upload(svc, big_bytes, with_len)
            ok_tmp, reg = registry_consistent(svc.model_dir)
            add(f"upload.{big_bytes >> 20}MB.{'content_length' if with_len else 'chunked'}",
                st == 413 and svc.live() and ok_tmp and svc.rss() - rss0 < RSS_BOUND_MB,
                status=st, seconds=round(secs, 2), rss_mb_before=round(rss0, 1), rss_mb_after=round(svc.rss(), 1),
                registry=reg)
        # names
        for bad in ("../evil", "a/b", "..", "a\\b", ".hidden", "x" * 100, "name with space", "%2e%2e", "\x00"):
            r = _upload(c, good_model, name=bad, version="v1", headers=svc.auth())
            r2 = _upload(c, good_model, name="okname", version=bad, headers=svc.auth())
            add(f"name.{bad[:12]!r}", r.status_code == 422 and r2.status_code == 422,
                name_status=r.status_code, version_status=r2.status_code)
        escaped = [p for p in svc.root.rglob("evil*")] + [p for p in svc.model_dir.parent.glob("evil*")]
        for path in ("/models/..%2F..%2Fetc/passwd", "/models/../../etc/passwd", "/models/%2e%2e/x",
                     "/models/..%5c..%5cx/y"):
            r = c.get(path)
            add(f"path.{path}", r.status_code in (404, 422) and not escaped, status=r.status_code)
        # auth
        for meth, path, kw in (("post", "/models", {"files": {"file": ("m.h5", b"x")}}),
                               ("post", "/models/pile/x/activate", {}), ("delete", "/models/pile/x", {}),
                               ("post", "/scene/pause", {}), ("post", "/scene/reset", {}),
                               ("post", "/scene/mode", {"json": {"mode": "predict"}})):
            r0 = getattr(c, meth)(path, **kw)
            r1 = getattr(c, meth)(path, headers=svc.auth("wrong-token"), **kw)
            r2 = getattr(c, meth)(path, headers={"Authorization": "Basic Zm9vOmJhcg=="}, **kw)
            add(f"auth.{meth}.{path}", r0.status_code == 401 and r1.status_code == 403 and r2.status_code in (401, 403),
                no_token=r0.status_code, wrong_token=r1.status_code, basic_auth=r2.status_code)
        # concurrency: the same name/version uploaded 8 times at once: one 201, the rest 409
        from concurrent.futures import ThreadPoolExecutor

        body = good_model.read_bytes()

        def up(_):
            with svc.http() as cc:
                return _upload(cc, body, name="race", version="v1", headers=svc.auth()).status_code

        with ThreadPoolExecutor(8) as ex:
            codes = sorted(ex.map(up, range(8)))
        ok_reg, reg = registry_consistent(svc.model_dir)
        add("concurrent_uploads_same_name", codes.count(201) == 1 and codes.count(409) == 7 and ok_reg,
            statuses=codes, registry=reg)

        def act(_):
            with svc.http() as cc:
                return cc.post("/models/race/v1/activate", headers=svc.auth()).status_code

        with ThreadPoolExecutor(8) as ex:
            codes = sorted(ex.map(act, range(8)))
        st = svc.status()
        ok_reg, reg = registry_consistent(svc.model_dir)
        add("concurrent_activations_same_name", all(x == 200 for x in codes) and ok_reg
            and (st.get("model") or {}).get("id") == "race/v1" and reg["active"] == "race/v1",
            statuses=codes, active=(st.get("model") or {}).get("id"), registry=reg)
        # delete the active one: 409
        r = c.delete("/models/race/v1", headers=svc.auth())
        add("delete_active", r.status_code == 409, status=r.status_code)
    if schemathesis:
        cases.append(schemathesis_case(svc, work, schemathesis_examples, schemathesis_seconds, log))
    return cases


def schemathesis_case(svc: ServiceProcess, work: Path, examples: int, seconds: float, log=print) -> Case:
    """schemathesis (CLI) against the live OpenAPI schema, check not_a_server_error only."""
    st = shutil.which("st") or str(Path(sys.executable).with_name("st"))
    if not Path(st).exists():
        return Case("rest.schemathesis", "rest", False, {"error": "schemathesis is not installed"})
    import schemathesis

    cmd = [st, "run", svc.base_url + "/openapi.json", "--checks", "not_a_server_error", "--max-examples",
           str(examples), "--max-time", str(int(seconds)), "-H", f"Authorization: Bearer {svc.token}",
           "--phases", "examples,coverage,fuzzing", "--request-timeout", "30", "--workers", "1",
           "--exclude-path-regex", "^/view", "--suppress-health-check", "all", "--no-color"]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 3 + 120, cwd=work)
        out, rc = p.stdout + p.stderr, p.returncode
    except subprocess.TimeoutExpired as exc:
        out, rc = (exc.stdout or b"").decode(errors="replace") if isinstance(exc.stdout, bytes) else str(exc.stdout), "timeout"
    secs = time.perf_counter() - t0
    tail = "\n".join(out.strip().splitlines()[-15:])
    server_errors = "Server error" in out or "500 Internal" in out
    held = rc == 0 and not server_errors and svc.live()
    # resume the loop if the fuzzer paused it
    with contextlib.suppress(Exception), svc.http() as c:
        c.post("/scene/resume", headers=svc.auth())
        c.post("/scene/mode", json={"mode": svc.settings.get("mode", "predict")}, headers=svc.auth())
    d = dict(version=schemathesis.__version__ if hasattr(schemathesis, "__version__") else "?", exit_code=rc,
             seconds=round(secs, 1), max_examples=examples, summary=tail)
    log(f"  {'held' if held else 'FAILED'}  rest.schemathesis: exit {rc} in {secs:.0f} s\n{tail}")
    return Case("rest.schemathesis", "rest", held, d)


# ------------------------------------------------------------------------------ faults
CLIENT_SEQ0 = 10 ** 9


def _client_proc(endpoint: str, rate: float = 60.0) -> subprocess.Popen:
    code = ("import sys,time; from granrom.core import wire; from granrom.server.reliability import Listener; "
            f"L=Listener(wire.Keys(), {endpoint!r}); i={CLIENT_SEQ0}\n"
            "while True:\n"
            f"    L.put('in/control', wire.encode_control(i, {{'outlet_velocity': 0.1}})); i+=1; time.sleep({1.0 / rate})\n")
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
    code = ("import json,time,zenoh; c=zenoh.Config(); c.insert_json5('mode', json.dumps('router')); "
            f"c.insert_json5('listen/endpoints', json.dumps([{endpoint!r}])); "
            "c.insert_json5('scouting/multicast/enabled', 'false'); s=zenoh.open(c)\n"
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
        L = Listener(wire.Keys(), rep)
        d["outputs_before"] = L.wait_velocity(15)
        L.close()
        router.send_signal(signal.SIGKILL)
        router.wait(10)
        time.sleep(2.0)
        d["service_alive_without_router"] = svc.live()
        router = _router_proc(rep)
        t0 = time.monotonic()
        L = Listener(wire.Keys(), rep)
        ok = L.wait_velocity(60)
        d["outputs_after_restart"] = ok
        d["resumed_after_s"] = round(time.monotonic() - t0, 2) if ok else None
        seq = 9191
        L.put("in/control", wire.encode_control(seq, {"outlet_velocity": 0.1}))
        d["control_after_restart_echoed"] = L.wait_seq(seq, 15)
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
    kind = "granrom.server.reliability:slow_write_run"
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


# ------------------------------------------------------------------------------ load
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


# ------------------------------------------------------------------------------ all of it
def run_all(quick: bool = False, seconds: float | None = None, particles: int | None = None,
            only: set[str] | None = None, service_settings: dict | None = None, log=print) -> dict:
    """Every case (``service_settings``: extra Settings of the service in the load case); returns ``{"cases": [...], "missed_deadlines": {...}, "held": n, "total": n}``."""
    from granrom.core.rom.modelfile import load_model
    from granrom.server.modelinfo import allowed_ranges
    from granrom.server.testing import make_test_model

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
                    L = Listener(wire.Keys(), svc.endpoint)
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
