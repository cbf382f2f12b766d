"""The model registry: a directory of immutable, validated model files and an index.

Layout of ``model_dir``::

    index.json                 {"schema": 1, "models": {"<name>/<version>": {...}}, "active": "<name>/<version>" | null}
    files/<sha256>.h5          the model files, content-addressed (never modified after they are
                               stored; entries with the same content share one file)
    .upload-*.tmp              uploads in flight (removed on start)

File names come from the content, not from name and version, so no two (name, version) pairs
can collide on one file (``a--b``/``c`` and ``a``/``b--c`` once did), and a file is removed only
when no entry refers to it. Files that no entry refers to (a crash between storing a file and
writing the index) are removed at start: such an upload was never acknowledged. Registries
written before this layout (``files/<name>--<version>.h5``) keep working: each entry records
its file.

Every write is atomic (temporary file in the same directory, fsync, rename, fsync of the
directory), so a crash leaves either the old or the new state, never a partial one. An upload is
validated fully by :func:`granrom.core.rom.modelfile.load_model` (schema, shapes, finite values,
scene and grid) *before* it is renamed into ``files/``, first in a child process
(:func:`granrom.core.rom.modelprobe.probe_model_file`: a damaged file that crashes the HDF5
library is refused instead of ending the service). Versions are immutable: storing an
existing ``name/version`` again raises :class:`Conflict`.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import threading
import time
from pathlib import Path
from typing import BinaryIO

from granrom.core.fileio import atomic_write_bytes, mkstemp_shared
from granrom.core.fileio import fsync_dir as _fsync_dir
from granrom.core.grid import GridSpec

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
CHUNK = 1 << 20


class RegistryError(ValueError):
    """Bad request to the registry (invalid file or name): HTTP 422."""


class Conflict(RegistryError):
    """The name/version exists already, or the model is active: HTTP 409."""


class NotFound(KeyError):
    """No such model: HTTP 404."""

    def __str__(self) -> str:  # KeyError quotes its message otherwise
        return str(self.args[0]) if self.args else "not found"


class StorageError(RuntimeError):
    """The model directory cannot be written (read-only, full, ...): HTTP 507."""


class TooLarge(RegistryError):
    """The upload exceeds the size limit: HTTP 413."""


def check_name(kind: str, v: str) -> str:
    if not isinstance(v, str) or not NAME_RE.match(v) or ".." in v:
        raise RegistryError(f"invalid model {kind} {v!r}: use 1-64 characters of letters, digits, "
                            "'.', '_', '-', starting with a letter or digit, no '..'")
    return v


class Registry:
    """Models stored under ``root``; thread-safe.

    Args:
        root: the model directory (created if missing).
        scene: the service's scene; models for another scene are refused.
        grid: the scene's grid, or None to accept any grid (then the first activated model's grid
            is the reference of the running loop, which refuses a swap to another grid).
        max_bytes: upload size limit, bytes.
    """

    def __init__(self, root: str | os.PathLike, scene: str, grid: GridSpec | None = None,
                 max_bytes: int = 256 * 1024 * 1024) -> None:
        self.root = Path(root)
        self.files = self.root / "files"
        self.files.mkdir(parents=True, exist_ok=True)
        self.scene = scene
        self.grid = grid
        self.max_bytes = int(max_bytes)
        self._lock = threading.RLock()
        for stale in list(self.root.glob(".upload-*.tmp")) + list(self.files.glob(".*.tmp")):
            stale.unlink(missing_ok=True)
        self._index = self._read_index()
        self.orphans_removed = self._remove_orphans()

    # -- index ---------------------------------------------------------------------------
    @property
    def index_path(self) -> Path:
        return self.root / "index.json"

    def _read_index(self) -> dict:
        p = self.index_path
        if not p.exists():
            return {"schema": 1, "models": {}, "active": None}
        try:
            idx = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise RegistryError(f"{p}: unreadable registry index ({exc}); fix or remove it") from exc
        if not isinstance(idx, dict) or not isinstance(idx.get("models"), dict):
            raise RegistryError(f"{p}: not a registry index")
        # drop entries whose file vanished (never resurrect a partial one)
        idx["models"] = {k: v for k, v in idx["models"].items() if (self.files / v["file"]).is_file()}
        if idx.get("active") not in idx["models"]:
            idx["active"] = None
        return idx

    def _remove_orphans(self) -> list[str]:
        """Delete model files that no index entry refers to; returns their names."""
        used = {v["file"] for v in self._index["models"].values()}
        gone = []
        for p in self.files.glob("*.h5"):
            if p.name not in used:
                try:
                    p.unlink()
                    gone.append(p.name)
                except OSError:  # pragma: no cover - read-only directory: leave it
                    pass
        return gone

    def _write_index(self) -> None:
        atomic_write_bytes(self.index_path, json.dumps(self._index, indent=1, sort_keys=True).encode())

    # -- queries -------------------------------------------------------------------------
    @staticmethod
    def model_id(name: str, version: str) -> str:
        return f"{name}/{version}"

    def list(self) -> list[dict]:
        with self._lock:
            act = self._index.get("active")
            return [dict(v, id=k, active=(k == act)) for k, v in sorted(self._index["models"].items())]

    def get(self, name: str, version: str) -> dict:
        mid = self.model_id(check_name("name", name), check_name("version", version))
        with self._lock:
            e = self._index["models"].get(mid)
            if e is None:
                raise NotFound(f"no model {mid}")
            return dict(e, id=mid, active=(mid == self._index.get("active")))

    def path_of(self, name: str, version: str) -> Path:
        return self.files / self.get(name, version)["file"]

    @property
    def active(self) -> str | None:
        with self._lock:
            return self._index.get("active")

    def latest(self, name: str | None = None) -> dict | None:
        items = [e for e in self.list() if name is None or e["name"] == name]
        return max(items, key=lambda e: e["stored_at"]) if items else None

    # -- storing -------------------------------------------------------------------------
    def store_stream(self, stream: BinaryIO, name: str | None, version: str | None,
                     filename: str | None = None) -> dict:
        """Copy an upload to a temp file (size limit), validate it, and store it immutably.

        ``name`` defaults to the model's scene, ``version`` to the first 12 hex digits of its
        sha256. Raises TooLarge, RegistryError (invalid file/name, with the reason) or Conflict.
        """
        if name is not None:
            check_name("name", name)
        if version is not None:
            check_name("version", version)
        try:
            return self._store_stream(stream, name, version, filename)
        except OSError as exc:
            raise StorageError(f"cannot store the upload in {self.root}: {exc.strerror or exc}") from None

    def _store_stream(self, stream, name, version, filename) -> dict:
        fd, tmp = mkstemp_shared(self.root, prefix=".upload-")
        h = hashlib.sha256()
        size = 0
        try:
            with os.fdopen(fd, "wb") as fh:
                while True:
                    chunk = stream.read(CHUNK)
                    if not chunk:
                        break
                    size += len(chunk)
                    if size > self.max_bytes:
                        raise TooLarge(f"upload exceeds the limit of {self.max_bytes} bytes")
                    h.update(chunk)
                    fh.write(chunk)
                fh.flush()
                os.fsync(fh.fileno())
            if size == 0:
                raise RegistryError("empty upload")
            return self._store_file(Path(tmp), h.hexdigest(), size, name, version, filename)
        finally:
            if os.path.exists(tmp):
                try:
                    os.unlink(tmp)
                except OSError:  # e.g. the directory became immutable; removed at the next start
                    pass

    def store_path(self, path: str | os.PathLike, name: str | None = None, version: str | None = None) -> dict:
        """Store a model file from disk (copied); see :meth:`store_stream`."""
        with open(path, "rb") as fh:
            return self.store_stream(fh, name, version, filename=Path(path).name)

    def _store_file(self, tmp: Path, sha: str, size: int, name, version, filename) -> dict:
        from granrom.core.rom.modelfile import load_model

        from granrom.server.modelinfo import describe

        from granrom.core.rom.modelprobe import probe_model_file

        try:
            # an upload is untrusted: a damaged file can crash the HDF5 library itself, so it is
            # loaded by a child process first (its crash is a refusal here, not the service's end)
            probe_model_file(tmp, expect_scene=self.scene, expect_grid=self.grid)
            model = load_model(tmp, expect_scene=self.scene, expect_grid=self.grid)
        except ValueError as exc:  # ModelFileError is a ValueError
            msg = str(exc).replace(str(tmp), filename or "upload")
            raise RegistryError(f"invalid model file: {msg}") from None
        info = describe(model)
        name = name or check_name("name", model.scene)
        version = version or sha[:12]
        mid = self.model_id(name, version)
        with self._lock:
            if mid in self._index["models"]:
                old = self._index["models"][mid]
                raise Conflict(f"model {mid} exists already (sha256 {old['sha256'][:12]}...); versions "
                               "are immutable, upload under a new version")
            fname = f"{sha}.h5"
            dest = self.files / fname
            shared = dest.exists()  # the same content under another name/version: one file
            if not shared:
                os.replace(tmp, dest)
                _fsync_dir(self.files)
            entry = {"name": name, "version": version, "sha256": sha, "size": size, "file": fname,
                     "filename": filename, "stored_at": time.time(), **info}
            self._index["models"][mid] = entry
            try:
                self._write_index()
            except BaseException:
                del self._index["models"][mid]
                if not shared:
                    dest.unlink(missing_ok=True)
                raise
            return dict(entry, id=mid, active=False)

    # -- state ---------------------------------------------------------------------------
    def set_active(self, name: str, version: str) -> None:
        with self._lock:
            mid = self.model_id(name, version)
            if mid not in self._index["models"]:
                raise NotFound(f"no model {mid}")
            old = self._index.get("active")
            self._index["active"] = mid
            try:
                self._write_index()
            except OSError as exc:
                self._index["active"] = old
                raise StorageError(f"cannot write the registry index in {self.root}: {exc.strerror or exc}") from None

    def delete(self, name: str, version: str) -> None:
        with self._lock:
            e = self.get(name, version)
            if e["active"]:
                raise Conflict(f"model {e['id']} is active; activate another one before deleting it")
            del self._index["models"][e["id"]]
            self._write_index()
            if not any(v["file"] == e["file"] for v in self._index["models"].values()):
                (self.files / e["file"]).unlink(missing_ok=True)
                _fsync_dir(self.files)
