"""A hash of the source code that decides a resolved run (engine and scenes).

Anything computed by the engine and kept on disk across runs (cached initial states,
:mod:`granrom.core.scene.statefile`; resolved reference runs, :mod:`granrom.core.experiments.reference`)
is keyed by this hash, so a change to the engine or to a scene never reuses what older code made.
The command-line, benchmark and validation modules are left out: they do not change a run.
"""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path

CODE_DIRS = ("dem", "scene")
"""Packages under ``granrom.core`` whose source decides a resolved run."""

SKIPPED = frozenset({"commands.py", "bench.py", "validate.py"})
"""File names in those packages that do not (CLI, benchmarks, validation cases)."""


@functools.lru_cache(maxsize=1)
def engine_code_hash() -> str:
    """sha256 (16 hex digits) of the ``*.py`` files under ``core/dem`` and ``core/scene`` except
    :data:`SKIPPED`, with their relative paths. Read once per process."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for d in CODE_DIRS:
        for f in sorted((root / d).rglob("*.py")):
            if f.name in SKIPPED:
                continue
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]
