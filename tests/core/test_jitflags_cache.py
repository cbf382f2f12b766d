"""Numba's disk cache is keyed on every kernel source (granrom.core.jitflags.kernel_cache_dir).

numba keys a cached function on its own file only; the fused step inlines the contact law of
another module and kept running the old law after it changed. One cache folder per digest of all
kernel sources closes that: these tests check that the digest covers every file with a kernel,
moves with any of them, and that the folder is chosen and old ones pruned as documented.
"""
import os
import shutil
import time
from pathlib import Path

import numba
import pytest

from granrom.core import jitflags as J


def test_every_file_with_a_kernel_is_in_the_digest():
    root = J.package_root()
    covered = {q for g in J.KERNEL_SOURCES for q in root.glob(g)}
    with_kernels = {f for top in ("core", "server", "clients") for f in (root / top).rglob("*.py")
                    if "numba.njit" in f.read_text(encoding="utf-8")}
    assert with_kernels, "no kernel found: the package layout changed"
    assert with_kernels <= covered, sorted(str(f.relative_to(root)) for f in with_kernels - covered)


def _copy_kernels(root: Path, dst: Path) -> None:
    for g in J.KERNEL_SOURCES:
        for f in root.glob(g):
            t = dst / f.relative_to(root)
            t.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, t)


def test_the_digest_moves_with_any_kernel_source_and_only_with_them(tmp_path):
    root = J.package_root()
    _copy_kernels(root, tmp_path)
    d0 = J.kernel_source_digest(tmp_path)
    assert d0 == J.kernel_source_digest(root)
    (tmp_path / "core" / "notes.py").write_text("x = 1\n")       # not a kernel source
    assert J.kernel_source_digest(tmp_path) == d0
    law = tmp_path / "core" / "dem" / "kernels" / "contacts.py"   # a helper the fused step inlines
    law.write_text(law.read_text() + "\n# changed\n")
    assert J.kernel_source_digest(tmp_path) != d0


def test_the_cache_folder_is_per_digest_and_old_ones_are_pruned(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    old = tmp_path / "granrom-kernels-0000000000000000"
    recent = tmp_path / "granrom-kernels-1111111111111111"
    other = tmp_path / "someone-elses"
    for d in (old, recent, other):
        d.mkdir()
    t_old = time.time() - J.STALE_CACHE_AGE - 60
    os.utime(old, (t_old, t_old))
    os.utime(other, (t_old, t_old))
    d = J.kernel_cache_dir()
    assert d == tmp_path / ("granrom-kernels-" + J.kernel_source_digest() + ("-fastmath" if J._FASTMATH else ""))
    assert d.is_dir() and recent.is_dir() and other.is_dir() and not old.exists()


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT", "0") == "1", reason="no cache without the JIT")
def test_numba_writes_the_kernels_into_that_folder():
    assert Path(numba.config.CACHE_DIR).name.startswith("granrom-kernels-" + J.kernel_source_digest())
