"""Fixtures: real ``granrom serve`` subprocesses on loopback (free ports) with small synthetic models."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from granrom.server.testing import die_with_parent, free_port, make_test_model

GRANROM = str(Path(sys.executable).parent / "granrom")
TOKEN = "test-token-h7"


class Served:
    """A ``granrom serve`` subprocess (REST on a free port, zenoh peer listening on another).

    ``launcher`` replaces the ``granrom serve`` command (e.g. a ``python -c`` that patches the
    app first). ``mode`` is the runtime: the clients are
    tested against the sensor-driven ``predict`` runtime (the surface they send comes back
    exactly, the model's controls are the only ones); the scene runtimes (``reduced``,
    ``adaptive``, the command's default) are tested in tests/server.
    """

    def __init__(self, root: Path, model: Path, *, scene: str = "pile", lockstep: bool = True,
                 token: str | None = TOKEN, rate: float | None = None, launcher: list[str] | None = None,
                 env: dict | None = None, mode: str = "predict") -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.zport = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.endpoint = f"tcp/127.0.0.1:{self.zport}"
        self.token = token
        self.lockstep = lockstep
        args = ["serve", "--scene", scene, "--model", str(model), "--model-dir", str(self.root / "registry"),
                "--port", str(self.port), "--zenoh-listen", self.endpoint, "--log-level", "warning",
                "--mode", mode]
        if lockstep:
            args.append("--lockstep")
        if token:
            args += ["--token", token]
        if rate:
            args += ["--rate", str(rate)]
        e = dict(os.environ, GRANROM_CHECK_SCENE_GRID="false", GRANROM_STATUS_HZ="20",
                 XDG_DATA_HOME=str(self.root / "xdg"), **(env or {}))
        e.pop("GRANROM_TOKEN", None)
        e.pop("GRANROM_URL", None)
        self.log = open(self.root / "serve.log", "w")
        self.proc = subprocess.Popen((launcher or [GRANROM]) + args, stdout=self.log, stderr=subprocess.STDOUT,
                                     env=e, cwd=self.root, preexec_fn=die_with_parent)
        try:
            self._wait_ready(90.0)
        except BaseException:
            self.stop()
            raise

    def _wait_ready(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"granrom serve exited with {self.proc.returncode}: {self.log_text()}")
            try:
                r = httpx.get(self.url + "/health/ready", timeout=1.0)
                if r.status_code == 200 and r.json().get("ready"):
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise TimeoutError(f"granrom serve not ready in {timeout} s: {self.log_text()}")

    def log_text(self) -> str:
        self.log.flush()
        return (self.root / "serve.log").read_text()[-3000:]

    def auth(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def reset(self) -> None:
        httpx.post(self.url + "/scene/reset", headers=self.auth(), timeout=10).raise_for_status()

    def conn(self, **kw):
        from granrom.clients.config import ConnectionConfig

        return ConnectionConfig(connect=[self.endpoint], **kw)

    def cli_conn(self) -> list[str]:
        return ["--connect", self.endpoint]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.log.close()


def run_cli(*args: str, env: dict | None = None, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run ``granrom ARGS`` and return the completed process (text output)."""
    e = dict(os.environ, **(env or {}))
    for k in ("GRANROM_TOKEN", "GRANROM_URL"):
        if env is None or k not in env:
            e.pop(k, None)
    return subprocess.run([GRANROM, *args], capture_output=True, text=True, env=e, timeout=timeout)


@pytest.fixture(scope="session")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("client-models")
    return {"pile": make_test_model(d / "pile-a.h5", "pile", seed=0),
            "pile2": make_test_model(d / "pile-b.h5", "pile", seed=1),
            "blade": make_test_model(d / "blade.h5", "blade", seed=0)}


@pytest.fixture(scope="session")
def pile_lockstep(tmp_path_factory, models):
    s = Served(tmp_path_factory.mktemp("serve-lockstep"), models["pile"], lockstep=True)
    yield s
    s.stop()


@pytest.fixture(scope="session")
def pile_realtime(tmp_path_factory, models):
    s = Served(tmp_path_factory.mktemp("serve-realtime"), models["pile"], lockstep=False)
    yield s
    s.stop()


@pytest.fixture(scope="session")
def blade_lockstep(tmp_path_factory, models):
    s = Served(tmp_path_factory.mktemp("serve-blade"), models["blade"], scene="blade", lockstep=True)
    yield s
    s.stop()
