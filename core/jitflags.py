"""The one place where numba JIT options are set (as in PySDM's backend flags).

Every kernel in granrom is decorated with ``@numba.njit(**JIT)`` or, for loops that use
``numba.prange``, ``@numba.njit(**JIT_PARALLEL)``. Kernels are compiled ``nogil`` so the
service loop thread never holds the GIL while numerical work runs, and ``cache=True`` so
compiled code is kept on disk between processes (CI and tests start fast).

Setting ``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (``prange`` becomes
``range``); the test-suite is written so that it can run that way (slowly).

Environment knobs:

- ``GRANROM_FASTMATH=1`` enables fastmath everywhere (off by default).
- ``NUMBA_CACHE_DIR``: where the compiled kernels are kept, in a folder per digest of the kernel
  sources (:func:`kernel_cache_dir`; default: ``__pycache__`` of the package root).

The hot contact kernels (:data:`JIT_HOT`, :data:`JIT_PARALLEL_HOT`) allow one fastmath flag,
``contract``: LLVM may fuse ``a * b + c`` into one FMA instruction (rounded once instead of
twice). It changes results at round-off level only, keeps IEEE semantics for NaN/inf (the
engine's non-finite-state check relies on them), no reassociation and no approximate functions;
measured 7-8 % faster pair kernel. Runs stay reproducible on a given machine; across CPUs with
and without FMA they agree to round-off.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import time
from pathlib import Path

# GNU OpenMP (numba's "omp" threading layer) busy-waits for up to ~10^5 spins after every parallel
# region by default; on a machine shared with other processes that turns each of the few short
# regions per DEM step into a wait for a descheduled spinner (measured 0.43 -> 5.1 M particle-
# steps/s on 2 threads, 5000 spheres, load ~4). Sleeping waiters cost a few microseconds per region
# instead. libgomp reads it when it initialises, i.e. at the first parallel kernel; every kernel
# module imports this file first, so the default holds for all of granrom. Set it yourself to
# override.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# --- numba's disk cache, keyed on every kernel source --------------------------------------
#: the kernel sources, relative to the package root (every file with an ``@numba.njit``; a test
#: checks that none lies outside them)
KERNEL_SOURCES = ("core/jitflags.py", "core/**/kernels.py", "core/**/kernels/*.py", "server/**/kernels.py")
#: cache folders of other kernel sources untouched for this long are removed (s)
STALE_CACHE_AGE = 7 * 86400.0


def package_root() -> Path:
    """The folder that holds ``core/``, ``server/`` and ``clients/`` (the clone, or the installed
    ``granrom`` package)."""
    return Path(__file__).resolve().parents[1]


def kernel_source_digest(root: Path | None = None) -> str:
    """16 hex digits of SHA-256 over the kernel sources (:data:`KERNEL_SOURCES`: names and bytes)."""
    root = package_root() if root is None else Path(root)
    h = hashlib.sha256()
    for f in sorted({q for g in KERNEL_SOURCES for q in root.glob(g)}):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
        return os.access(d, os.W_OK)
    except OSError:
        return False


def kernel_cache_dir() -> Path | None:
    """Numba's cache folder for this build of the kernels: ``granrom-kernels-<digest>`` inside
    ``$NUMBA_CACHE_DIR`` if set, else inside ``__pycache__`` of the package root (a user cache
    folder, ``$XDG_CACHE_HOME/granrom`` or ``~/.cache/granrom``, when that is not writable).

    Numba keys a cached function on its own source file only: a kernel that calls or inlines one
    of another module (the fused step inlines the contact law of ``contacts.py``) kept its old
    machine code after that module changed, and ran it (session 16: a fixed contact law that the
    cached fused step did not have). One folder per digest of all kernel sources makes any change
    to any of them compile afresh. Folders of other digests untouched for
    :data:`STALE_CACHE_AGE` are removed. None (numba's own default) when no folder is writable."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        bases = [Path(env)]
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        bases = [package_root() / "__pycache__", (Path(xdg) if xdg else Path.home() / ".cache") / "granrom"]
    name = "granrom-kernels-" + kernel_source_digest() + ("-fastmath" if _FASTMATH else "")
    for base in bases:
        if _writable(base / name):
            now = time.time()
            for old in base.glob("granrom-kernels-*"):
                try:
                    if old.name != name and now - old.stat().st_mtime > STALE_CACHE_AGE:
                        shutil.rmtree(old, ignore_errors=True)
                except OSError:
                    pass
            os.utime(base / name)
            return base / name
    return None


def _use_kernel_cache_dir() -> None:
    import numba

    d = kernel_cache_dir()
    if d is not None:
        numba.config.CACHE_DIR = str(d)


_FASTMATH = os.environ.get("GRANROM_FASTMATH", "0") == "1"

JIT: dict = dict(nogil=True, cache=True, fastmath=_FASTMATH, error_model="numpy")
"""Options for serial kernels."""

JIT_PARALLEL: dict = dict(JIT, parallel=True)
"""Options for kernels that contain a ``numba.prange`` loop."""

JIT_HOT: dict = dict(JIT, fastmath=True if _FASTMATH else {"contract"})
"""Options for the hot contact-law kernels: FMA contraction allowed (see the module docstring)."""

JIT_PARALLEL_HOT: dict = dict(JIT_HOT, parallel=True)
""":data:`JIT_HOT` for kernels with a ``numba.prange`` loop."""


def set_num_threads(n: int | None) -> int:
    """Set numba's thread count for parallel kernels (None = all cores); returns it."""
    import numba

    if n is None:
        n = numba.config.NUMBA_NUM_THREADS
    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


if os.environ.get("NUMBA_DISABLE_JIT", "0") != "1":
    # before any kernel module applies @njit(cache=True): the cache locator is chosen then
    _use_kernel_cache_dir()
