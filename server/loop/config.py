"""The loop's knobs: :class:`LoopConfig` (a subset of the service's Settings)."""
from __future__ import annotations


class LoopConfig:
    """The loop's knobs (a subset of Settings, so the loop can be built without pydantic)."""

    def __init__(self, *, rate_hz: float = 60.0, status_hz: float = 5.0, stats_window: int = 600,
                 lockstep: bool = False, watchdog_s: float = 0.5, watchdog_action: str = "hold",
                 out_of_range: str = "reject", height_map_fresh_s: float = 1.0,
                 ranges: dict[str, tuple[float, float]] | None = None, scene: str = "pile",
                 threads: int = 0, priority: int = 0) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        if watchdog_action not in ("hold", "zero"):
            raise ValueError(f"watchdog_action must be 'hold' or 'zero', got {watchdog_action!r}")
        if out_of_range not in ("reject", "clamp"):
            raise ValueError(f"out_of_range must be 'reject' or 'clamp', got {out_of_range!r}")
        self.rate_hz = float(rate_hz)
        self.status_hz = float(status_hz)
        self.stats_window = int(stats_window)
        self.lockstep = bool(lockstep)
        self.watchdog_s = float(watchdog_s)
        self.watchdog_action = watchdog_action
        self.out_of_range = out_of_range
        self.height_map_fresh_s = float(height_map_fresh_s)
        self.ranges = dict(ranges or {})
        self.scene = scene
        if threads < 0:
            raise ValueError(f"threads must be >= 0, got {threads}")
        self.threads = int(threads)
        if not 0 <= priority <= 99:
            raise ValueError(f"priority must be 0-99 (0: normal scheduling), got {priority}")
        self.priority = int(priority)

    @classmethod
    def from_settings(cls, s) -> "LoopConfig":
        return cls(rate_hz=s.rate_hz, status_hz=s.status_hz, stats_window=s.stats_window,
                   lockstep=s.lockstep, watchdog_s=s.watchdog_s, watchdog_action=s.watchdog_action,
                   out_of_range=s.out_of_range, height_map_fresh_s=s.height_map_fresh_s,
                   ranges=dict(s.control_limits), scene=s.scene, threads=getattr(s, "loop_threads", 0),
                   priority=getattr(s, "loop_priority", 0))
