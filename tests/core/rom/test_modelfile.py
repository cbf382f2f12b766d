"""Model file: round trip, root attributes, and refusal of each kind of corruption."""
import shutil

import h5py
import numpy as np
import pytest

from granrom.core.grid import GridSpec
from granrom.core.rom.modelfile import SCHEMA_VERSION, ModelFileError, load_model, read_model_attrs, save_model


def _copy(src, tmp_path, name="m.h5"):
    dst = tmp_path / name
    shutil.copy(src, dst)
    return dst


def test_round_trip(blade_model_file, tmp_path):
    m = load_model(blade_model_file)
    out = save_model(tmp_path / "again.h5", m)
    m2 = load_model(out, expect_scene="blade", expect_grid=m.grid)
    assert m2.scene == "blade" and m2.grid == m.grid
    assert m2.control_names == m.control_names and m2.control_units == m.control_units
    assert m2.force_names == ["fx", "fy", "fz"] and m2.add_constant
    np.testing.assert_array_equal(m2.velocity.coef, m.velocity.coef)
    assert m2.velocity.coef.dtype == np.float32
    np.testing.assert_array_equal(m2.velocity.intercept, m.velocity.intercept)
    np.testing.assert_array_equal(m2.force.coef, m.force.coef)
    np.testing.assert_array_equal(m2.envelope.control_max, m.envelope.control_max)
    assert m2.velocity.alpha == m.velocity.alpha
    assert m2.provenance["dataset_hash"] == m.provenance["dataset_hash"]
    assert set(m2.velocity.sweep) >= {"alphas", "train_r2", "test_r2", "test_velocity_error"}
    # no temporary files left beside the target
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.h5"]


def test_root_attributes_for_tooling(blade_model_file, pile_model_file):
    a = read_model_attrs(blade_model_file)
    for k in ("schema_version", "scene", "alpha", "train_r2", "test_r2", "test_velocity_error", "control_names",
              "test_force_r2"):
        assert k in a
    assert a["schema_version"] == SCHEMA_VERSION and a["scene"] == "blade"
    assert a["control_names"] == ["blade_velocity"]
    p = read_model_attrs(pile_model_file)
    assert "test_force_r2" not in p and p["has_force"] in (False, 0)
    m = load_model(pile_model_file)
    assert m.force is None and m.provenance["n_runs"] == 10 and "sklearn_version" in m.provenance


def test_expect_scene_and_grid(pile_model_file):
    with pytest.raises(ModelFileError, match="scene 'pile', expected 'blade'"):
        load_model(pile_model_file, expect_scene="blade")
    other = GridSpec(origin=(0, 0, 0), extent=(1, 1, 1), shape=(2, 2, 2))
    with pytest.raises(ModelFileError, match="does not match the expected grid"):
        load_model(pile_model_file, expect_grid=other)


def _edit(path, fn):
    with h5py.File(path, "r+") as f:
        fn(f)


def _replace(f, name, data):
    del f[name]
    f.create_dataset(name, data=data)


@pytest.mark.parametrize("case, match", [
    ("missing_dataset", "missing dataset '/velocity/intercept'"),
    ("missing_group", "missing group '/envelope'"),
    ("wrong_shape", r"velocity/coef has shape"),
    ("nan_coef", "velocity/coef contains 1 non-finite"),
    ("wrong_dtype", "velocity/coef has dtype float64"),
    ("schema", "unsupported schema_version 99"),
    ("missing_attr", "missing root attribute 'v0'"),
    ("envelope", "envelope/control_min has shape"),
    ("control_units", "control_names but"),
    ("not_model", "not a granrom model file"),
    ("force_missing", "'/force' is missing"),
])
def test_loader_refuses_corruption(blade_model_file, tmp_path, case, match):
    p = _copy(blade_model_file, tmp_path)
    edits = {
        "missing_dataset": lambda f: f.__delitem__("velocity/intercept"),
        "missing_group": lambda f: f.__delitem__("envelope"),
        "wrong_shape": lambda f: _replace(f, "velocity/coef", f["velocity/coef"][:, :-1]),
        "nan_coef": lambda f: f["velocity/coef"].__setitem__((0, 0), np.nan),
        "wrong_dtype": lambda f: _replace(f, "velocity/coef", f["velocity/coef"][()].astype(np.float64)),
        "schema": lambda f: f.attrs.__setitem__("schema_version", 99),
        "missing_attr": lambda f: f.attrs.__delitem__("v0"),
        "envelope": lambda f: _replace(f, "envelope/control_min", np.zeros(3)),
        "control_units": lambda f: f.attrs.__setitem__("control_units", np.asarray(["m/s", "m"], dtype=h5py.string_dtype())),
        "not_model": lambda f: f.attrs.__setitem__("format", "something-else"),
        "force_missing": lambda f: f.__delitem__("force"),
    }
    _edit(p, edits[case])
    with pytest.raises(ModelFileError, match=match):
        load_model(p)


def test_loader_refuses_truncated_and_missing(blade_model_file, tmp_path):
    data = blade_model_file.read_bytes()
    for frac in (0.5, 0.9):
        p = tmp_path / f"cut{frac}.h5"
        p.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(ModelFileError, match="truncated or corrupt"):
            load_model(p)
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "nope.h5")
    assert issubclass(ModelFileError, ValueError)


def test_save_refuses_invalid_model(blade_model_file, tmp_path):
    m = load_model(blade_model_file)
    m.velocity.coef[0, 0] = np.inf
    with pytest.raises(ModelFileError, match="non-finite"):
        save_model(tmp_path / "bad.h5", m)
    assert not list(tmp_path.iterdir())


def _external_link(f, tmp):
    other = tmp / "secret.h5"
    with h5py.File(other, "w") as g:
        g["data"] = np.arange(3.0)
    f["provenance/leak"] = h5py.ExternalLink(str(other), "/data")


def _external_storage(f, tmp):
    raw = tmp / "raw.bin"
    raw.write_bytes(np.zeros(3, dtype="<f8").tobytes())
    f.create_dataset("provenance/raw", shape=(3,), dtype="<f8", external=[(str(raw), 0, 24)])


def _virtual(f, tmp):
    other = tmp / "src.h5"
    with h5py.File(other, "w") as g:
        g["x"] = np.arange(4.0)
    lay = h5py.VirtualLayout(shape=(4,), dtype="f8")
    lay[:] = h5py.VirtualSource(str(other), "x", shape=(4,))
    f["provenance"].create_virtual_dataset("virt", lay)


@pytest.mark.parametrize("case, match", [
    ("external_link", "external link"),
    ("soft_link", "soft link"),
    ("external_storage", "external files"),
    ("virtual", "virtual dataset"),
    ("huge_attr", "larger than 65536 bytes"),
    ("huge_vlen_attr", "larger than 65536 bytes"),
    ("many_attrs", "attributes \\(at most 64\\)"),
    ("many_objects", "more than 64 groups"),
])
def test_loader_refuses_what_a_model_must_not_carry(blade_model_file, tmp_path, case, match):
    """Issue 16, items 6 and 7: bounded metadata; no links or data outside the file (its sha256
    must pin everything the server reads)."""
    p = _copy(blade_model_file, tmp_path)

    def many_objects(f):
        for i in range(70):
            f.create_group(f"provenance_extra_{i}")

    def many_attrs(f):
        for i in range(100):
            f["provenance"].attrs[f"k{i}"] = i

    edits = {
        "external_link": lambda f: _external_link(f, tmp_path),
        "soft_link": lambda f: f.__setitem__("alias", h5py.SoftLink("/velocity/coef")),
        "external_storage": lambda f: _external_storage(f, tmp_path),
        "virtual": lambda f: _virtual(f, tmp_path),
        "huge_attr": lambda f: f.create_group("extra").attrs.__setitem__("blob", np.zeros(20_000, dtype=np.float64)),
        "huge_vlen_attr": lambda f: f["provenance"].attrs.__setitem__("note", "x" * 200_000),
        "many_attrs": many_attrs,
        "many_objects": many_objects,
    }
    with h5py.File(p, "r+", libver="latest") as f:  # dense attribute storage for the big one
        edits[case](f)
    with pytest.raises(ModelFileError, match=match):
        load_model(p)
