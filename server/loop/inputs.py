"""Validation of inputs arriving over the network (runs in the loop thread, never blocks).

Each ``accept_*`` either updates the latest-value state or raises :class:`InputRejected` with
the reason; the loop reports rejections on ``out/error`` and counts them. The last good input
always stays in force.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from granrom.core import wire
from granrom.core.grid import GridSpec
from granrom.server.runtimes.heightmap import columns_from_map


class InputRejected(ValueError):
    """An input was refused; ``kind`` names the counter (e.g. ``"control"``)."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(reason)
        self.kind = kind
        self.reason = reason


@dataclass
class InputState:
    """Latest valid inputs and counters."""

    controls: dict[str, float] = field(default_factory=dict)
    control_seq: int = 0
    control_time: float | None = None         # wall clock (perf_counter) of the last good control
    surface: np.ndarray | None = None          # (nx, ny) m, last good sensor surface
    surface_time: float | None = None
    received: dict[str, int] = field(default_factory=lambda: {"control": 0, "height_map": 0, "other": 0})
    rejected: dict[str, int] = field(default_factory=lambda: {"control": 0, "height_map": 0, "other": 0})
    clamped: int = 0
    last_error: str | None = None

    def reset_controls(self, names) -> None:
        self.controls = {n: 0.0 for n in names}


def accept_control(state: InputState, payload: bytes, names, ranges: dict[str, tuple[float, float]],
                   policy: str, now: float) -> None:
    """Validate a control message and merge it into ``state`` (subset updates allowed).

    ``policy`` is ``"reject"`` (an out-of-range value rejects the whole message) or ``"clamp"``.
    Sequence numbers are echoed, not enforced (a restarted client may start again from 0).
    """
    try:
        msg = wire.decode_control(payload, names=set(names))
    except wire.WireError as exc:
        raise InputRejected("control", str(exc)) from None
    vals = dict(msg.controls)
    clamped = False
    for k, v in vals.items():
        lo, hi = ranges.get(k, (-math.inf, math.inf))
        if v < lo or v > hi:
            if policy == "clamp":
                vals[k] = min(max(v, lo), hi)
                clamped = True
            else:
                raise InputRejected("control", f"control {k!r} = {v} outside the allowed range [{lo}, {hi}]")
    state.controls.update(vals)
    state.control_seq = msg.seq
    state.control_time = now
    if clamped:
        state.clamped += 1


def accept_height_map(state: InputState, payload: bytes, grid: GridSpec, now: float,
                      grid_origin: np.ndarray | None = None) -> None:
    """Validate a height map (float32, 2D, finite, covering the grid) and keep its surface."""
    try:
        f = wire.decode_array(payload, dtype=np.float32, ndim=2)
        surf = columns_from_map(f.data, f.origin, f.spacing, grid, grid_origin)
    except ValueError as exc:  # WireError is a ValueError
        raise InputRejected("height_map", f"height map: {exc}") from None
    state.surface = surf
    state.surface_time = now
