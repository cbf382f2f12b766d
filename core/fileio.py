"""Crash-safe file writes: a temporary sibling, fsync, then ``os.replace``.

A reader (or a process restarted after SIGKILL) sees either the old file or the whole new one,
never a partial file; temporaries start with ``.`` and end in ``.tmp`` + the file's suffix so
folder scans can skip them.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path


def fsync_dir(directory: str | os.PathLike) -> None:
    """fsync a directory so a rename in it is durable (no-op where unsupported)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover - platform without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def temp_sibling(path: str | os.PathLike) -> Path:
    """A unique temporary name in ``path``'s folder (so ``os.replace`` onto ``path`` is atomic)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.{os.getpid()}.{time.monotonic_ns()}.tmp{path.suffix}")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically and durably."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically and durably."""
    atomic_write_bytes(path, text.encode("utf-8"))
