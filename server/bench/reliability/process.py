"""The service under test: a ``granrom serve`` subprocess (:class:`ServiceProcess`), the case
record (:class:`Case`) and what is measured of a process (RSS, CPU time)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from granrom.server.testing import die_with_parent, free_port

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
