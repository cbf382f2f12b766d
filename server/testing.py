"""Reusable in-process test harness: the app + loop + zenoh in the test process.

Used by tests/server (and the clients' tests)::

    with ServiceHarness(tmp_path, lockstep=True) as h:
        h.client.get("/status")                 # fastapi TestClient (REST)
        h.zc.publish_control(1, {"outlet_velocity": 0.2})
        h.step(1)                               # lockstep step over REST
        frame = h.zc.wait_for("out/velocity", lambda f: f.control_seq >= 1)

zenoh runs in peer mode on a random free loopback port with multicast scouting off; the
harness's own zenoh session (:class:`ZenohTestClient`) connects to it.
"""
from __future__ import annotations

import collections
import json
import socket
import threading
import time
from pathlib import Path

from granrom.core import wire


def die_with_parent() -> None:
    """``preexec_fn`` for child services of tests and benchmarks: on Linux, the child gets
    SIGTERM when the thread that started it dies (``prctl(PR_SET_PDEATHSIG)``), so a test run
    killed with SIGKILL leaves no server behind holding its ports. Elsewhere a no-op. Start such
    children from a thread that lives as long as they should (the main thread)."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_test_model(path: str | Path, scene: str = "pile", seed: int = 0) -> Path:
    """A small valid model file (synthetic training data; for tests and demos)."""
    from granrom.core.rom.train import train_synthetic_model

    return Path(train_synthetic_model(path, scene=scene, seed=seed))


class ZenohTestClient:
    """A zenoh peer that talks to a service: publishes inputs, records outputs, sends queries.

    Outputs are recorded in bounded deques per key (callbacks only append; no work in them).
    """

    def __init__(self, keys: wire.Keys, endpoint: str, keep: int = 2000) -> None:
        import zenoh

        from granrom.server.zenoh_bridge import make_config

        self.keys = keys
        self._zenoh = zenoh
        self.session = zenoh.open(make_config("peer", listen=(), connect=(endpoint,)))
        self.received: dict[str, collections.deque] = collections.defaultdict(lambda: collections.deque(maxlen=keep))
        self._cv = threading.Condition()
        self._sub = self.session.declare_subscriber(keys.key("out/**"), self._on_sample)
        self._pubs: dict[str, object] = {}

    def _on_sample(self, s) -> None:
        k = str(s.key_expr)[len(self.keys.base) + 1:]
        with self._cv:
            self.received[k].append((time.perf_counter(), s.payload.to_bytes()))
            self._cv.notify_all()

    def publish(self, rel: str, payload: bytes) -> None:
        pub = self._pubs.get(rel)
        if pub is None:
            pub = self._pubs[rel] = self.session.declare_publisher(self.keys.key(rel))
        pub.put(payload)

    def publish_control(self, seq: int, controls: dict, t_sent: float | None = None) -> None:
        self.publish("in/control", wire.encode_control(seq, controls, t_sent))

    def wait_for(self, rel: str, pred=lambda x: True, timeout: float = 10.0, decode: bool = True):
        """The first received payload on ``rel`` (decoded) satisfying ``pred``; since the start."""
        deadline = time.monotonic() + timeout
        with self._cv:
            seen = 0
            while True:
                items = list(self.received[rel])
                for _, p in items[seen:] if seen <= len(items) else items:
                    x = self._decode(rel, p) if decode else p
                    if pred(x):
                        return x
                seen = len(items)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"nothing on {rel} matched within {timeout} s "
                                       f"({len(items)} received)")
                self._cv.wait(min(left, 0.1))

    @staticmethod
    def _decode(rel: str, p: bytes):
        if rel in ("out/status", "out/error"):
            return json.loads(p)
        return wire.decode_array(p)

    def errors(self) -> list[dict]:
        with self._cv:
            return [json.loads(p) for _, p in self.received["out/error"]]

    def clear(self) -> None:
        with self._cv:
            self.received.clear()

    def query(self, rel: str, payload: bytes | None = None, timeout: float = 10.0):
        """Send a query; returns a list of (ok: bool, payload bytes)."""
        replies = self.session.get(self.keys.key(rel), payload=payload, timeout=timeout)
        out = []
        for r in replies:
            if r.ok is not None:
                out.append((True, r.ok.payload.to_bytes()))
            else:
                out.append((False, r.err.payload.to_bytes()))
        return out

    def wait_alive(self, timeout: float = 10.0) -> bool:
        """True once the service's liveliness token is visible."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if list(self.session.liveliness().get(self.keys.alive, timeout=1.0)):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()
        self._sub.undeclare()
        self.session.close()


class ServiceHarness:
    """Runs ``create_app`` under a TestClient (lifespan: service + loop + zenoh) and a zenoh client.

    Args:
        root: a temporary directory (model registry and model files go here).
        lockstep: lockstep (True) or real-time (False) loop.
        model: a model file to start with; default: a fresh synthetic model for ``scene``.
        zenoh_client: also open a :class:`ZenohTestClient` (``.zc``).
        **overrides: further Settings fields.
    """

    def __init__(self, root: str | Path, *, lockstep: bool = True, scene: str = "pile",
                 model: str | Path | None | bool = True, zenoh_client: bool = True, **overrides) -> None:
        self.root = Path(root)
        self.scene = scene
        if model is True:
            model = make_test_model(self.root / f"{scene}-test.h5", scene=scene)
        elif model is False:
            model = None
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        opts = dict(scene=scene, model=model, model_dir=self.root / "registry", lockstep=lockstep,
                    zenoh_listen=[self.endpoint], check_scene_grid=False, status_hz=20.0)
        opts.update(overrides)
        self.overrides = opts
        self.want_zc = zenoh_client
        self.client = None
        self.zc: ZenohTestClient | None = None

    def __enter__(self) -> "ServiceHarness":
        from fastapi.testclient import TestClient

        from granrom.server.app import create_app
        from granrom.server.settings import Settings

        self.settings = Settings(**self.overrides)
        self.app = create_app(self.settings)
        self.service = self.app.state.service
        self._tc = TestClient(self.app)
        self.client = self._tc.__enter__()
        try:
            if self.want_zc and self.settings.zenoh:
                self.zc = ZenohTestClient(self.service.keys, self.endpoint)
                if not self.zc.wait_alive():
                    raise RuntimeError("the service's liveliness token did not appear")
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self.zc is not None:
            self.zc.close()
            self.zc = None
        self._tc.__exit__(None, None, None)

    # conveniences ---------------------------------------------------------------------------
    @property
    def loop(self):
        return self.service.loop

    def step(self, n: int = 1) -> dict:
        r = self.client.post("/scene/step", json={"n": n}, headers=self.auth())
        r.raise_for_status()
        return r.json()

    def auth(self) -> dict:
        t = self.settings.token_value()
        return {"Authorization": f"Bearer {t}"} if t else {}

    def wait_until(self, cond, timeout: float = 10.0, every: float = 0.01) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise TimeoutError("condition not met in time")
            time.sleep(every)

    def drain(self, settle: float = 0.05) -> None:
        """Lockstep: let inputs that are in flight reach the loop (polled every 2 ms)."""
        time.sleep(settle)
