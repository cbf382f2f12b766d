"""Pydantic response models of the REST API, so that ``/status``, ``/models`` and the health
checks have a schema in OpenAPI (``/openapi.json``, ``/docs``).

Each model names the fields a client can rely on, with units; every model also allows extra
fields (``extra="allow"``): what the service adds later reaches clients unchanged, and a reply is
never cut down to the schema.
"""
from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


# -- health ---------------------------------------------------------------------------------
class Liveness(_Open):
    live: bool = Field(description="the loop thread runs (or was never started)")
    reason: str | None = Field(None, description="why not, when not live")


class Readiness(_Open):
    ready: bool = Field(description="model active, loop ticking, zenoh open")
    model_active: bool
    loop_ticking: bool
    zenoh_open: bool
    reason: str | None = Field(None, description="why no model is active, when none is")


# -- models ---------------------------------------------------------------------------------
class GridInfo(_Open):
    origin: list[float] = Field(description="lower corner (x, y, z), m (body frame for a co-moving grid)")
    extent: list[float] = Field(description="size (x, y, z), m")
    shape: list[int] = Field(description="voxels (nx, ny, nz)")
    frame: str = Field(description="'world' or 'body:<name>'")


class ModelEntry(_Open):
    """A stored model (``GET /models`` lists them; ``GET /models/{name}/{version}`` is one)."""

    id: str = Field(description="'<name>/<version>'")
    name: str
    version: str
    sha256: str = Field(description="sha256 of the file, hex")
    size: int = Field(description="file size, bytes")
    active: bool = Field(description="the model the loop runs")
    scene: str | None = None
    grid: GridInfo | None = None
    control_names: list[str] = []
    control_units: list[str] = []
    force_names: list[str] = []
    envelope: dict[str, list[float]] = Field({}, description="control -> [min, max] of the training data, SI units")
    scores: dict[str, Any] = Field({}, description="velocity (and force) head scores: train_r2, test_r2, ...")
    provenance: dict[str, Any] = {}
    filename: str | None = Field(None, description="the uploaded file's name")
    stored_at: float | None = Field(None, description="Unix time of the upload, s")


class Activation(_Open):
    id: str
    active_from_tick: int = Field(description="the first tick that runs the new model")


class Deleted(_Open):
    deleted: str = Field(description="'<name>/<version>'")


# -- status ---------------------------------------------------------------------------------
class Percentiles(_Open):
    p50: float
    p99: float
    max: float = Field(description="over the window")
    max_all: float = Field(description="since start")


class InputsStatus(_Open):
    received: dict[str, int] = Field(description="messages per kind: control, height_map, other")
    rejected: dict[str, int] = Field(description="rejected messages per kind (and 'internal', 'runtime')")
    clamped: int = Field(description="control values clamped to the allowed range")
    last_error: str | None = None
    control_seq: int = Field(description="sequence number of the last applied control message")
    controls: dict[str, float] = Field(description="the controls in force, SI units")


class WatchdogStatus(_Open):
    active: bool = Field(description="controls are stale")
    trips: int
    action: str = Field(description="'hold' or 'zero'")
    timeout_s: float


class ParticleCounts(_Open):
    resolved: int
    reduced: int


class ZenohStatus(_Open):
    open: bool
    mode: str = Field(description="'peer' or 'client'")
    key_prefix: str = Field(description="'<prefix>/<instance>'")


class Status(_Open):
    """``GET /status`` (also published on ``out/status`` and answered on ``q/status``)."""

    scene: str
    model: dict[str, Any] | None = Field(None, description="the active model: id, name, version, sha256")
    mode: str | None = Field(None, description="'predict', 'reduced' or 'adaptive'")
    tick: int
    sim_time: float = Field(description="simulated time, s")
    real_time_factor: float | None = Field(None, description="sim time / wall time (real-time mode)")
    rate_hz: float
    lockstep: bool
    paused: bool
    ticking: bool
    work_ms: Percentiles = Field(description="tick work time, ms")
    lateness_ms: Percentiles = Field(description="wake-up lateness, ms")
    missed_deadlines: int
    scheduling: str = Field(description="the loop thread's scheduling policy")
    runtime_errors: int
    internal_errors: int
    loop_restarts: int
    inputs: InputsStatus
    watchdog: WatchdogStatus
    extrapolating: bool = Field(description="controls outside the model's training envelope")
    particles: ParticleCounts
    swaps: list[dict[str, Any]] = Field(description="the last model swaps: tick, model")
    scene_state: dict[str, Any] | None = Field(None, description="the runtime's own numbers (exited mass, ...)")
    zenoh: ZenohStatus
    ready: bool
    memory: str = Field(description="'locked' after mlockall, else why not")


# -- scene ------------------------------------------------------------------------------------
class TickReply(_Open):
    tick: int
    sim_time: float | None = None


__all__ = ["Activation", "Deleted", "GridInfo", "InputsStatus", "Liveness", "ModelEntry", "ParticleCounts",
           "Percentiles", "Readiness", "Status", "TickReply", "WatchdogStatus", "ZenohStatus"]
