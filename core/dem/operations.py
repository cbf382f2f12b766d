"""HOOMD-style operations and triggers acting on a :class:`~granrom.core.dem.simulation.Simulation`.

An operation has ``trigger(sim) -> bool`` and ``act(sim)``; after each DEM step the simulation
calls ``act`` on every operation whose trigger fires, in the order they were added. Operations
may add/remove particles, set body velocities or write output.
"""
from __future__ import annotations

import math
from typing import Any, Callable


class Trigger:
    """Base trigger: ``trigger(sim) -> bool``."""

    def __call__(self, sim: Any) -> bool:  # pragma: no cover - interface
        raise NotImplementedError


class Periodic(Trigger):
    """Fires when ``sim.step_count % every_steps == phase``."""

    def __init__(self, every_steps: int, phase: int = 0) -> None:
        if int(every_steps) < 1:
            raise ValueError(f"every_steps must be >= 1, got {every_steps}")
        self.every_steps = int(every_steps)
        self.phase = int(phase) % self.every_steps

    def __call__(self, sim: Any) -> bool:
        return sim.step_count % self.every_steps == self.phase


class EveryTime(Trigger):
    """Fires at the first step at or after each multiple of ``seconds`` of simulated time
    (starting at ``start``); missed multiples are not replayed."""

    def __init__(self, seconds: float, start: float = 0.0) -> None:
        if not seconds > 0:
            raise ValueError(f"seconds must be > 0, got {seconds}")
        self.seconds = float(seconds)
        self.next = float(start)

    def __call__(self, sim: Any) -> bool:
        eps = 1e-9 * max(self.seconds, sim.dt)
        if sim.t + eps >= self.next:
            self.next = (math.floor((sim.t + eps) / self.seconds) + 1) * self.seconds
            return True
        return False


class Always(Trigger):
    """Fires after every step."""

    def __call__(self, sim: Any) -> bool:
        return True


def as_trigger(trigger: Trigger | int | Callable[[Any], bool]) -> Callable[[Any], bool]:
    """An int means ``Periodic(int)``; any callable ``(sim) -> bool`` is accepted."""
    if isinstance(trigger, bool):
        raise ValueError("trigger must be a Trigger, an int period or a callable")
    if isinstance(trigger, int):
        return Periodic(trigger)
    if callable(trigger):
        return trigger
    raise ValueError(f"not a trigger: {trigger!r}")


class Operation:
    """Base operation: set ``trigger`` and override ``act``."""

    def __init__(self, trigger: Trigger | int | Callable[[Any], bool] = 1) -> None:
        self.trigger = as_trigger(trigger)

    def act(self, sim: Any) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class Callback(Operation):
    """Calls ``fn(sim)`` whenever the trigger fires."""

    def __init__(self, fn: Callable[[Any], None], trigger: Trigger | int | Callable[[Any], bool] = 1) -> None:
        super().__init__(trigger)
        self.fn = fn

    def act(self, sim: Any) -> None:
        self.fn(sim)
