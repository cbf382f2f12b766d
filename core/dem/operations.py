"""HOOMD-style operations and triggers acting on a :class:`~granrom.core.dem.simulation.Simulation`.

An operation has ``trigger(sim) -> bool`` and ``act(sim)``; after each DEM step the simulation
calls ``act`` on every operation whose trigger fires, in the order they were added. Operations
may add/remove particles, set body velocities or write output.
"""
from __future__ import annotations

import math
from typing import Any, Callable


class Trigger:
    """Base trigger: ``trigger(sim) -> bool``.

    ``steps_until(sim)``: a lower bound k >= 1 on the steps from now until the trigger can next
    fire (it does not fire after steps 1 .. k-1), so the simulation may run k-1 steps in one
    kernel call without asking it. The base class says 1 (ask after every step)."""

    def __call__(self, sim: Any) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def steps_until(self, sim: Any) -> int:
        return 1


class Periodic(Trigger):
    """Fires when ``sim.step_count % every_steps == phase``."""

    def __init__(self, every_steps: int, phase: int = 0) -> None:
        if int(every_steps) < 1:
            raise ValueError(f"every_steps must be >= 1, got {every_steps}")
        self.every_steps = int(every_steps)
        self.phase = int(phase) % self.every_steps

    def __call__(self, sim: Any) -> bool:
        return sim.step_count % self.every_steps == self.phase

    def steps_until(self, sim: Any) -> int:
        return (self.phase - int(sim.step_count) - 1) % self.every_steps + 1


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

    def steps_until(self, sim: Any) -> int:
        # one step short of the first step that can reach ``next`` (the clock sums dt: round-off)
        dt = float(sim.dt)
        if not dt > 0 or not math.isfinite(dt):
            return 1
        return max(1, int(math.ceil((self.next - sim.t) / dt)) - 1)


class Always(Trigger):
    """Fires after every step."""

    def __call__(self, sim: Any) -> bool:
        return True


def steps_until(operations, sim: Any) -> int:
    """The fewest steps from now until any of ``operations`` can act (>= 1; 1 for a trigger that
    is a plain callable, whose next firing is unknown)."""
    k = None
    for op in operations:
        f = getattr(getattr(op, "trigger", None), "steps_until", None)
        s = int(f(sim)) if f is not None else 1
        k = s if k is None else min(k, s)
        if k <= 1:
            return 1
    return k if k is not None else 1 << 30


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
