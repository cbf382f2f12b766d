"""Property tests (hypothesis) of the model-file loader: damaged files raise ModelFileError only."""
import shutil

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from granrom.core.rom.modelfile import ModelFileError, load_model


@pytest.fixture(scope="module")
def model_bytes(tmp_path_factory):
    from granrom.server.testing import make_test_model

    p = make_test_model(tmp_path_factory.mktemp("m") / "pile.h5")
    return p.read_bytes()


SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _load_in_child(path, timeout=60.0) -> int:
    """load_model(path) in a forked child: 0 loaded (finite), 2 ModelFileError, 3 another
    exception, 4 loaded with non-finite values, -signal when the child died (a crash of the HDF5
    library itself, which no Python code in the process could catch)."""
    import os
    import time

    pid = os.fork()
    if pid == 0:  # the child: no Python cleanup, just the verdict
        code = 3
        try:
            m = load_model(path)
            code = 0 if np.isfinite(m.velocity.intercept).all() else 4
        except ModelFileError:
            code = 2
        except BaseException:
            code = 3
        os._exit(code)
    deadline = time.monotonic() + timeout
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status)
        if time.monotonic() > deadline:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            return -9
        time.sleep(0.002)


CRASHED: list = []


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs os.fork")
@SETTINGS
@given(data=st.data())
def test_damaged_file_loads_or_model_file_error(model_bytes, tmp_path, data):
    """A damaged file loads (finite) or is refused with ModelFileError, never another exception.
    Each load runs in a forked child: if the HDF5 library itself crashes on a file (seen once
    with h5py 3.16 / HDF5 2.0: a segmentation fault that ended the whole test run), that file
    must be refused by the service's guarded load (probe_model_file) instead; the crash is
    reported as a warning, not hidden."""
    import warnings

    from granrom.core.rom.modelprobe import probe_model_file

    b = bytearray(model_bytes)
    for _ in range(data.draw(st.integers(1, 16))):
        i = data.draw(st.integers(0, len(b) - 1))
        b[i] = data.draw(st.integers(0, 255))
    b = b[: data.draw(st.integers(len(b) // 2, len(b)))]
    p = tmp_path / "damaged.h5"
    p.write_bytes(bytes(b))
    code = _load_in_child(p)
    if code < 0:
        CRASHED.append(bytes(b))
        warnings.warn(f"h5py {h5py.version.version} / HDF5 {h5py.version.hdf5_version} crashed (signal {-code}) "
                      "on a damaged model file; the guarded load refuses it", RuntimeWarning)
        with pytest.raises(ModelFileError, match="crashed|could not be checked|longer than"):
            probe_model_file(p)
        return
    assert code in (0, 2), f"load_model ended with {'non-finite values' if code == 4 else 'another exception'}"


def test_guarded_load_accepts_a_good_file_and_refuses_with_the_loaders_reason(model_bytes, tmp_path, monkeypatch):
    import subprocess

    from granrom.core.rom import modelprobe
    from granrom.core.rom.modelprobe import probe_model_file

    good = tmp_path / "good.h5"
    good.write_bytes(model_bytes)
    probe_model_file(good, expect_scene="pile")
    cut = tmp_path / "cut.h5"
    cut.write_bytes(model_bytes[: len(model_bytes) // 2])
    with pytest.raises(ModelFileError, match="truncated or corrupt"):
        probe_model_file(cut)
    with pytest.raises(ModelFileError, match="scene"):
        probe_model_file(good, expect_scene="blade")
    # a child killed by a signal (what a crash of the HDF5 library looks like) and a hang
    monkeypatch.setattr(modelprobe.subprocess, "run",
                        lambda *a, **k: subprocess.CompletedProcess(a, -11, "", ""))
    with pytest.raises(ModelFileError, match="crashed reading the file \\(signal 11\\)"):
        probe_model_file(good)

    def hang(*a, **k):
        raise subprocess.TimeoutExpired(a, k.get("timeout"))

    monkeypatch.setattr(modelprobe.subprocess, "run", hang)
    with pytest.raises(ModelFileError, match="longer than"):
        probe_model_file(good, timeout=1.0)


def _edit(src_bytes, tmp_path, fn):
    p = tmp_path / "edited.h5"
    p.write_bytes(src_bytes)
    with h5py.File(p, "r+") as f:
        fn(f)
    return p


def test_regression_huge_compressed_dataset_is_refused_before_reading(model_bytes, tmp_path):
    # a 4.8 GB dataset of zeros compresses to a few MB; the shape is checked before any read
    def bomb(f):
        del f["velocity/coef"]
        f.create_dataset("velocity/coef", shape=(120, 10_000_000), dtype="f4", chunks=(120, 100_000),
                         compression="gzip")
    p = _edit(model_bytes, tmp_path, bomb)
    with pytest.raises(ModelFileError, match="shape"):
        load_model(p)


def test_regression_huge_lowrank_rank_refused(model_bytes, tmp_path):
    def bomb(f):
        if "lowrank" in f["velocity"]:
            del f["velocity/lowrank"]
        g = f["velocity"].create_group("lowrank")
        g.create_dataset("left", shape=(120, 5_000_000), dtype="f4", chunks=(120, 100_000), compression="gzip")
        g.create_dataset("right", shape=(5_000_000, 8), dtype="f4", chunks=(100_000, 8), compression="gzip")
        g.create_dataset("intercept", data=np.zeros(120))
    p = _edit(model_bytes, tmp_path, bomb)
    with pytest.raises(ModelFileError, match="rank"):
        load_model(p)


@pytest.mark.parametrize("attr,value", [("schema_version", 2), ("alpha", np.nan), ("v0", -1.0),
                                        ("control_names", np.array(["a", "b"], dtype=h5py.string_dtype()))])
def test_regression_bad_root_attributes(model_bytes, tmp_path, attr, value):
    p = _edit(model_bytes, tmp_path, lambda f: f.attrs.__setitem__(attr, value))
    with pytest.raises(ModelFileError):
        load_model(p)


def test_regression_corrupt_datatype_is_model_file_error(model_bytes, tmp_path):
    # found by the reliability bench: 64 flipped bytes made h5py raise a bare ValueError
    # ("Insufficient precision in available types ...") instead of ModelFileError
    rng = np.random.default_rng(0)
    hits = 0
    for trial in range(20):
        b = bytearray(model_bytes)
        for i in rng.integers(len(b) // 4, len(b), 64):
            b[i] ^= 0xFF
        p = tmp_path / f"c{trial}.h5"
        p.write_bytes(bytes(b))
        try:
            load_model(p)
        except ModelFileError:
            hits += 1
    assert hits >= 1
