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


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def mkstemp_shared(dir: str | os.PathLike, prefix: str, suffix: str = ".tmp") -> tuple[int, str]:
    """``tempfile.mkstemp`` whose file gets the usual ``0666 & ~umask`` mode (mkstemp makes it
    0600, which the final file would keep after ``os.replace``). Returns ``(fd, path)``."""
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=dir)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    except OSError:  # e.g. a filesystem without modes: keep mkstemp's
        pass
    return fd, tmp


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically and durably."""
    path = Path(path)
    fd, tmp = mkstemp_shared(path.parent, prefix=f".{path.name}.")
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
