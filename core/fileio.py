"""Crash-safe file writes: a temporary sibling, fsync, then ``os.replace``.

A reader (or a process restarted after SIGKILL) sees either the old file or the whole new one,
never a partial file; temporaries are named ``.<name>.<pid>.<ns>.tmp`` (a leading ``.`` and a
trailing ``.tmp``) so folder scans can skip them and clean-ups can find them.

Every atomic write goes through :func:`atomic_path` (write the temporary, then it replaces the
target): :func:`atomic_write_bytes` / :func:`atomic_write_text` for small files, and the HDF5
writers (samples, model files, state files, campaign runs) with their own writer inside.
"""
from __future__ import annotations

import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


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
    """A unique temporary name in ``path``'s folder (so ``os.replace`` onto ``path`` is atomic);
    the file is not created."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.{time.monotonic_ns()}.tmp")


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


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Write ``path`` atomically and durably: yields a temporary sibling (not yet created) to
    write; when the block ends without an exception the temporary is fsynced, replaces ``path``
    and the folder is fsynced; on an exception it is removed and the exception propagates.

        with atomic_path(out) as tmp:
            with h5py.File(tmp, "w") as f: ...
    """
    path = Path(path)
    tmp = temp_sibling(path)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically and durably."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically and durably."""
    atomic_write_bytes(path, text.encode("utf-8"))
