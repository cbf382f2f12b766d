"""Fixed-window timing statistics for the loop (work time, wake lateness)."""
from __future__ import annotations

import threading

import numpy as np


class Window:
    """The last ``n`` samples of a quantity (seconds), with p50/p99/max in milliseconds.

    ``add`` is O(1) and allocation-free (called from the loop thread); ``summary`` copies
    under a lock (called from REST/status threads).
    """

    def __init__(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"window size must be >= 1, got {n}")
        self._buf = np.zeros(n, dtype=np.float64)
        self._i = 0
        self._count = 0
        self._max_all = 0.0
        self._lock = threading.Lock()

    def add(self, x: float) -> None:
        with self._lock:
            self._buf[self._i] = x
            self._i = (self._i + 1) % self._buf.size
            self._count += 1
            if x > self._max_all:
                self._max_all = x

    def values(self) -> np.ndarray:
        with self._lock:
            n = min(self._count, self._buf.size)
            return self._buf[:n].copy()

    def summary(self) -> dict[str, float]:
        """``{"p50", "p99", "max", "max_all"}`` in ms over the window (zeros when empty)."""
        v = self.values()
        if v.size == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0, "max_all": 0.0}
        p50, p99 = np.percentile(v, [50, 99])
        return {"p50": 1e3 * float(p50), "p99": 1e3 * float(p99), "max": 1e3 * float(v.max()),
                "max_all": 1e3 * self._max_all}

    def reset(self) -> None:
        with self._lock:
            self._i = self._count = 0
            self._max_all = 0.0
