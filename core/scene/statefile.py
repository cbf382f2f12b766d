"""State files: a scene's particles and clock saved to a file, and the cache of initial states.

State files are the engine's HDF5 state files (:func:`granrom.core.dem.snapshot.save_state`)
with a JSON ``extra`` attribute (scene spec, seed, how it was made, bed surface height).
They carry the contact history for exact restarts (:mod:`granrom.core.dem.restart`), but a
scene built from one (``build_scene(spec, state=...)``) is a new start: its springs begin at
zero and a settled state re-settles within a few steps.

Cached states live in ``$GRANROM_CACHE_DIR`` (default ``~/.cache/granrom/states``), named by a
hash of the spec, the recipe and the engine code, so tests and campaigns reuse them (:mod:`.blade_bed`, :mod:`.pile_state`).
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from granrom.core.dem.state import Particles
from granrom.core.fileio import atomic_path
from granrom.core.scene.spec import spec_to_dict


def cache_root() -> Path:
    """granrom's cache folder: ``$GRANROM_CACHE_DIR``, default ``~/.cache/granrom`` (not created)."""
    return Path(os.environ.get("GRANROM_CACHE_DIR", Path.home() / ".cache" / "granrom"))


def cache_dir() -> Path:
    """Directory of cached initial states, ``cache_root() / "states"`` (created on demand)."""
    d = cache_root() / "states"
    d.mkdir(parents=True, exist_ok=True)
    return d


def save_state(path: str | Path, sim, extra: dict[str, Any] | None = None) -> Path:
    """Write ``sim``'s state with the engine's :func:`granrom.core.dem.snapshot.save_state`
    (HDF5), plus ``extra`` as a JSON attribute, atomically (:func:`granrom.core.fileio.atomic_path`)."""
    from granrom.core.dem.snapshot import save_state as _save

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ex = extra or {}
    with atomic_path(path) as tmp:
        _save(sim, tmp, scene=str(ex.get("scene", "")), extra=json.dumps(ex, sort_keys=True, default=str))
    return path


def load_state(path: str | Path) -> tuple[Particles, float, dict[str, Any]]:
    """Read a state file (the engine's format): (particles, time s, extra dict)."""
    from granrom.core.dem.snapshot import load_state as _load

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"state file {path} does not exist")
    particles, _bodies, info = _load(path)
    raw = info.get("extra", "{}")
    extra = json.loads(raw.decode() if isinstance(raw, bytes) else str(raw) or "{}")
    return particles, float(info.get("t", 0.0)), extra


def cache_key(spec, recipe: dict[str, Any]) -> str:
    """16 hex digits naming a cached state: a hash of the scene spec, the recipe and the engine
    and scene code (:func:`granrom.core.codehash.engine_code_hash`), so a state made by older code
    is never reused (a bed settled by another engine differs in its particle count)."""
    from granrom.core.codehash import engine_code_hash

    blob = json.dumps({"spec": spec_to_dict(spec), "recipe": recipe, "engine_code": engine_code_hash()},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


