"""Reusable in-process test harness: the app + loop + zenoh in the test process.

Used by tests/server (and the clients' tests)::

    with ServiceHarness(tmp_path, lockstep=True) as h:
        h.client.get("/status")                 # fastapi TestClient (REST)
        h.zc.send_control({"outlet_velocity": 0.2}, seq=1)
        h.step(1)                               # lockstep step over REST
        out = h.zc.wait_for("velocity", lambda o: o.control_seq >= 1, history=True)

zenoh runs in peer mode on a random free loopback port with multicast scouting off; the
harness's zenoh session is the clients' :class:`granrom.clients.session.GranromClient`
(``.zc``), connected to it. Test tooling: this module (and ``granrom.server.bench``) may use
the clients package; the service itself never does.
"""
from __future__ import annotations

import socket
import time
from pathlib import Path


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


def connect_client(instance_keys, endpoint: str, **kwargs):
    """An open :class:`~granrom.clients.session.GranromClient` to the service instance
    ``instance_keys`` (``wire.Keys``) at ``endpoint``, in peer mode; ``kwargs`` go to the client
    (e.g. ``keys`` (the outputs to follow), ``keep``; default ``realtime=False``: controls at the
    default priority)."""
    from granrom.clients.session import GranromClient
    from granrom.core.connection import ConnectionConfig

    kwargs.setdefault("realtime", False)
    conn = ConnectionConfig(mode="peer", connect=[endpoint], instance=instance_keys.instance,
                            prefix=instance_keys.prefix)
    return GranromClient(conn, **kwargs).open()


class ServiceHarness:
    """Runs ``create_app`` under a TestClient (lifespan: service + loop + zenoh) and a zenoh client.

    Args:
        root: a temporary directory (model registry and model files go here).
        lockstep: lockstep (True) or real-time (False) loop.
        model: a model file to start with; default: a fresh synthetic model for ``scene``.
        zenoh_client: also open a :class:`~granrom.clients.session.GranromClient` (``.zc``; controls at
            the default priority, the lane of step queries, and a history of every output).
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
        self.zc = None
        self._http = None
        self.url: str | None = None

    def __enter__(self) -> "ServiceHarness":
        from fastapi.testclient import TestClient

        from granrom.server.api.app import create_app
        from granrom.server.settings import Settings

        self.settings = Settings(**self.overrides)
        self.app = create_app(self.settings)
        self.service = self.app.state.service
        self._tc = TestClient(self.app)
        self.client = self._tc.__enter__()
        try:
            if self.want_zc and self.settings.zenoh:
                self.zc = connect_client(self.service.keys, self.endpoint)
                self.zc.wait_alive()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._http is not None:
            server, thread = self._http
            server.should_exit = True
            thread.join(10)
            self._http = None
        if self.zc is not None:
            self.zc.close()
            self.zc = None
        self._tc.__exit__(None, None, None)

    def serve_http(self, timeout: float = 10.0) -> str:
        """Also serve the app over real HTTP on a free loopback port (uvicorn in a thread, the
        lifespan already run by the TestClient), for clients that are not Python: a browser
        opening ``/view``. Returns the base URL (also ``.url``); stopped on exit."""
        import threading

        import uvicorn

        if self.url is not None:
            return self.url
        port = free_port()
        server = uvicorn.Server(uvicorn.Config(self.app, host="127.0.0.1", port=port, lifespan="off",
                                               log_level="warning"))
        thread = threading.Thread(target=server.run, name="harness-http", daemon=True)
        thread.start()
        self._http = (server, thread)
        deadline = time.monotonic() + timeout
        while not server.started:
            if time.monotonic() > deadline or not thread.is_alive():
                raise TimeoutError("the harness's HTTP server did not start")
            time.sleep(0.02)
        self.url = f"http://127.0.0.1:{port}"
        return self.url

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
