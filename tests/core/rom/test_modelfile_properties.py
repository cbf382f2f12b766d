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


@SETTINGS
@given(data=st.data())
def test_damaged_file_loads_or_model_file_error(model_bytes, tmp_path, data):
    b = bytearray(model_bytes)
    for _ in range(data.draw(st.integers(1, 16))):
        i = data.draw(st.integers(0, len(b) - 1))
        b[i] = data.draw(st.integers(0, 255))
    b = b[: data.draw(st.integers(len(b) // 2, len(b)))]
    p = tmp_path / "damaged.h5"
    p.write_bytes(bytes(b))
    try:
        m = load_model(p)
    except ModelFileError:
        return
    assert np.isfinite(m.velocity.intercept).all()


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
