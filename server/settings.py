"""Service settings (pydantic-settings): environment variables with the ``GRANROM_`` prefix,
an optional JSON or TOML file, and explicit overrides (command line), in increasing priority.

Examples::

    GRANROM_SCENE=blade GRANROM_PORT=8010 granrom serve
    GRANROM_ZENOH_MODE=client GRANROM_ZENOH_CONNECT='["tcp/10.0.0.2:7447"]' granrom serve
    GRANROM_ZENOH_MODE=client GRANROM_ZENOH_CONNECT=tcp/10.0.0.2:7447,tcp/10.0.0.3:7447 granrom serve
    granrom serve --config service.toml

Endpoint lists (``zenoh_listen``, ``zenoh_connect``) take a JSON list or comma-separated
endpoints, in the environment as in a file, the same as the clients' ``GRANROM_ZENOH_CONNECT``
(:func:`granrom.core.connection.parse_endpoints`); :meth:`Settings.connection` is the session's
:class:`~granrom.core.connection.ConnectionConfig`.
"""
from __future__ import annotations

import ipaddress
import json
import os
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from granrom.core.connection import DEFAULT_ENDPOINT, ConnectionConfig, parse_endpoints

Endpoints = Annotated[list[str], NoDecode]
"""A list of zenoh endpoints; from the environment as a JSON list or comma-separated."""


def default_model_dir() -> Path:
    """``$XDG_DATA_HOME/granrom/models`` (or ``~/.local/share/granrom/models``)."""
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return Path(base) / "granrom" / "models"


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback IP addresses."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    """Everything ``granrom serve`` can be told; every field has a working default."""

    model_config = SettingsConfigDict(env_prefix="GRANROM_", extra="forbid")

    # scene and model
    scene: Literal["pile", "blade"] = "pile"
    model: Path | None = Field(None, description="model file to register and activate at start")
    model_dir: Path = Field(default_factory=default_model_dir, description="the model registry directory")
    check_scene_grid: bool = Field(False, description="also refuse uploads whose grid differs from the "
                                   "scene's scale-1 grid (off by default: scenes may be scaled; a model "
                                   "on another grid than the running one is refused at activation, 409)")
    mode: Literal["predict", "reduced", "adaptive"] = Field(
        "predict", description="runtime: 'predict' = predictor on the (sensed or default) surface; "
        "'reduced'/'adaptive' = reduced DEM of the model's scene (granrom.server.runtimes.scene); "
        "`granrom serve` defaults to 'reduced' unless the mode is set in the environment or the config file")
    bulk_density: float = Field(1500.0, gt=0, description="kg/m^3 of occupied voxels in predict mode")
    default_fill: float = Field(0.5, ge=0, le=1, description="default surface height as a fraction "
                                "of the grid height when no sensor map is fresh (predict mode)")
    reduced_particles: int | None = Field(None, ge=1, description="pile particles of the reduced/adaptive "
                                          "runtime's packed initial state (None: initial_fill)")
    initial_fill: float = Field(0.5, gt=0, le=1, description="pile: packed initial state holding this "
                                "fraction of the hopper volume at solid fraction 0.6 (reduced/adaptive)")
    diameter_scale: float = Field(1.0, ge=0, description="factor on the scene's particle diameters in "
                                  "reduced/adaptive mode; 0 = shrink just enough that reduced_particles "
                                  "fit the pile's hopper (load tests at 1e5 particles)")
    initial_state: Path | None = Field(None, description="start the reduced/adaptive runtime from this "
                                       "state file (granrom.core.scene.statefile format) instead of packing")
    scene_scale: float | None = Field(None, gt=0, description="scene scale: the shipped model trained at this "
                                      "scale is picked, and a model trained at another scale is refused; for "
                                      "a model with no scene spec, the scale of its scene (None: the scale "
                                      "whose grid matches the model's, else 1)")
    scene_spec: Path | None = Field(None, description="scene spec file (JSON/TOML) overriding the model's")
    blade_depth: float | None = Field(None, description="blade: initial cutting depth below the bed "
                                      "surface, m (None: the spec's push_depth)")
    seed: int = Field(0, description="random seed of the packed initial state")
    predict_every: int = Field(1, ge=1, description="evaluate the predictor every N ticks")

    # REST
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    token: SecretStr | None = Field(None, description="bearer token for state-changing REST calls")
    max_upload_bytes: int = Field(256 * 1024 * 1024, gt=0)

    # loop
    rate_hz: float = Field(60.0, gt=0, le=10_000)
    status_hz: float = Field(5.0, gt=0, le=100)
    stats_window: int = Field(600, ge=10, description="ticks in the timing-percentile window")
    lockstep: bool = False
    loop_threads: int = Field(0, ge=0, description="numba threads for the loop thread's kernels (0: all "
                              "cores). 1 keeps a tick from waiting on a second core that REST, zenoh or "
                              "another process holds")
    loop_priority: int = Field(
        10, ge=0, le=99, description="SCHED_FIFO priority of the loop thread and its numba workers (0: normal "
        "scheduling). Needs root or CAP_SYS_NICE; refused, the loop runs with normal scheduling, logs a "
        "warning and /status says so (server/realtime.py). Under 200 REST req/s at 1e5 particles it cut "
        "missed deadlines from 101 to 22 in 90 s")
    lock_memory: bool = Field(False, description="mlockall the service process at start, so a tick never "
                              "waits on page reclaim (needs CAP_IPC_LOCK or a large ulimit -l)")
    gil_switch_interval_ms: float = Field(
        0.1, gt=0, le=100, description="Python's thread switch interval for the whole service process "
        "(sys.setswitchinterval, ms). The loop thread needs the GIL between its nogil kernels; with "
        "Python's 5 ms default a busy REST thread can hold it that long at every hand-over")
    watchdog_s: float = Field(0.5, gt=0, description="controls older than this are stale (real-time mode)")
    watchdog_action: Literal["hold", "zero"] = "hold"
    out_of_range: Literal["reject", "clamp"] = "reject"
    control_limits: dict[str, tuple[float, float]] = Field(
        default_factory=dict, description="allowed [lo, hi] per control; default: the model's "
        "training envelope widened by control_margin times its span on each side")
    control_margin: float = Field(2.0, ge=0)
    height_map_fresh_s: float = Field(1.0, gt=0, description="a sensor map replaces the default "
                                      "surface for this long after it arrives")

    # zenoh
    instance: str = "default"
    key_prefix: str = "granrom"
    zenoh: bool = Field(True, description="open a zenoh session (off: REST only)")
    zenoh_mode: Literal["peer", "client"] = "peer"
    zenoh_listen: Endpoints = Field(default_factory=lambda: [DEFAULT_ENDPOINT],
                                    description="peer listen endpoints (JSON list or comma-separated)")
    zenoh_connect: Endpoints = Field(default_factory=list, description="endpoints to connect to (client mode: the "
                                     "router's); JSON list or comma-separated")
    zenoh_multicast: bool = False
    zenoh_config: Path | None = Field(None, description="zenoh JSON5 config file to start the session from "
                                      "(authentication, access control, TLS: docs/security.md); mode and "
                                      "endpoints above are applied on top")

    @field_validator("zenoh_listen", "zenoh_connect", mode="before")
    @classmethod
    def _endpoints(cls, v):
        return parse_endpoints(v)

    @field_validator("control_limits")
    @classmethod
    def _limits(cls, v):
        for k, (lo, hi) in v.items():
            if not lo <= hi:
                raise ValueError(f"control_limits[{k!r}]: lo {lo} > hi {hi}")
        return v

    @model_validator(mode="after")
    def _safe_binding(self):
        if not is_loopback(self.host) and not self.token:
            raise ValueError(f"refusing to bind REST to non-loopback host {self.host!r} without a "
                             "token: set GRANROM_TOKEN (or --token)")
        if self.zenoh_mode == "client" and not self.zenoh_connect:
            raise ValueError("zenoh client mode needs zenoh_connect endpoints (e.g. tcp/127.0.0.1:7447)")
        return self

    @classmethod
    def load(cls, path: str | Path | None = None, **overrides) -> "Settings":
        """Settings from env, then ``path`` (JSON or TOML; keys as the field names), then overrides
        (None values are ignored)."""
        data: dict = {}
        if path is not None:
            p = Path(path)
            text = p.read_text()
            data = tomllib.loads(text) if p.suffix == ".toml" else json.loads(text)
            if not isinstance(data, dict):
                raise ValueError(f"settings file {p} must hold a table/object")
        data.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**data)

    def connection(self) -> ConnectionConfig:
        """The service's zenoh session settings (mode, endpoints, multicast, instance, prefix)."""
        return ConnectionConfig(mode=self.zenoh_mode, listen=list(self.zenoh_listen) if self.zenoh_mode == "peer" else [],
                                connect=list(self.zenoh_connect), instance=self.instance, prefix=self.key_prefix,
                                multicast=self.zenoh_multicast,
                                config_file=str(self.zenoh_config) if self.zenoh_config else None)

    def token_value(self) -> str | None:
        return self.token.get_secret_value() if self.token else None
