"""Resolved reference runs of an experiment, kept on disk for model comparisons.

The resolved half of ``pile-fill-paper`` takes about 55 min of its 65; the adaptive half is
what changes between models. After every resolved run the experiment saves what the comparison
needs (the sampled surfaces, the particle counts, the timing) under a key that fixes the
resolved run: the scene spec, the schedule settings, the seed and a hash of the engine and
scene code. ``granrom bench rom --reuse-resolved`` then takes the reference from there
instead of running it again, and the result says so (``settings["resolved_reference"]``): its
speed-up compares the adaptive run with a resolved run timed earlier, perhaps on a busier or
quieter machine. Table 1 rows run both halves in the same run.

Files: ``$GRANROM_CACHE_DIR/references/<name>-<key hash>.npz`` (default cache dir
``~/.cache/granrom``; ``$GRANROM_REFERENCE_DIR`` replaces the folder), arrays ``h`` (K, nx, ny) surface heights m, ``n`` (K,) particle counts,
and the key and timings as JSON.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from granrom.core.codehash import engine_code_hash
from granrom.core.fileio import atomic_path


def cache_dir() -> Path:
    """``$GRANROM_REFERENCE_DIR`` if set, else ``$GRANROM_CACHE_DIR/references`` (default
    ``~/.cache/granrom/references``)."""
    if os.environ.get("GRANROM_REFERENCE_DIR"):
        return Path(os.environ["GRANROM_REFERENCE_DIR"])
    from granrom.core.scene.statefile import cache_root

    return cache_root() / "references"


def reference_key(spec: Any, **settings: Any) -> dict:
    """The key of a resolved run: the scene spec (a dataclass), ``settings`` (plain values) and
    :func:`engine_code_hash`."""
    spec_d = dataclasses.asdict(spec) if dataclasses.is_dataclass(spec) else dict(spec)
    return json.loads(json.dumps({"spec": spec_d, "settings": settings, "engine_code": engine_code_hash()},
                                 sort_keys=True, default=str))


@dataclass
class Reference:
    """A resolved run's samples: ``h`` (K, nx, ny) m, ``n`` (K,) particles, ``t_res`` wall s,
    ``cpu_res`` CPU s, ``n_final`` particles at the end, ``created`` (ISO time), ``path``."""

    h: np.ndarray
    n: np.ndarray
    t_res: float
    cpu_res: float
    n_final: int
    created: str
    path: Path


def _path(name: str, key: dict, folder: Path | None) -> Path:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return Path(folder or cache_dir()) / f"{name}-{digest}.npz"


def save(name: str, key: dict, h: list[np.ndarray] | np.ndarray, n: list[int] | np.ndarray, t_res: float,
         cpu_res: float, n_final: int, folder: Path | None = None) -> Path:
    """Write a reference (see :class:`Reference`) and return its path
    (:func:`granrom.core.fileio.atomic_path`: a reader sees the old file or the whole new one)."""
    path = _path(name, key, folder)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"key": key, "t_res": float(t_res), "cpu_res": float(cpu_res), "n_final": int(n_final),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:  # a file object: savez adds no suffix
        np.savez_compressed(fh, h=np.asarray(h, dtype=np.float64), n=np.asarray(n, dtype=np.int64),
                            meta=np.array(json.dumps(meta)))
    return path


def load(name: str, key: dict, folder: Path | None = None) -> Reference | None:
    """The saved reference with exactly this key, or None (none saved, or unreadable)."""
    path = _path(name, key, folder)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            h, n = np.array(z["h"]), np.array(z["n"])
    except (OSError, ValueError, KeyError):
        return None
    if meta.get("key") != key:
        return None
    return Reference(h=h, n=n, t_res=float(meta["t_res"]), cpu_res=float(meta["cpu_res"]),
                     n_final=int(meta["n_final"]), created=str(meta["created"]), path=path)
