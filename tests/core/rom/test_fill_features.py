"""Fill features (issue 15's "richer occupancy features"): the feature block, the schema-2 model
file, the runtime predictor against the sklearn pipeline, and the reduced DEM and sensor paths."""
import h5py
import numpy as np
import pytest

from granrom.core.rom.features import OccupancyControlFeatures, fill_fraction, stack_inputs
from granrom.core.rom.modelfile import (FILL_SCHEMA_VERSION, SCHEMA_VERSION, ModelFileError, load_model,
                                        read_model_attrs, save_model)
from granrom.core.rom.predictor import Predictor
from granrom.core.rom.train import train_model

RHO_F = 1500.0


def _rel(a, b):
    return np.abs(np.asarray(a) - b).max() / max(np.abs(b).max(), 1e-30)


@pytest.fixture(scope="module")
def fill_trained(synthetic_pile_samples, tmp_path_factory):
    res = train_model(synthetic_pile_samples, "pile", alphas=[1e-2, 1.0], progress=False, form="both",
                      fill_density=RHO_F)
    path = save_model(tmp_path_factory.mktemp("fill") / "pile-fill.h5", res.model)
    return res, path


def test_fill_fraction_and_feature_block():
    P = np.array([[0.0, 750.0, 1500.0, 3000.0], [10.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(fill_fraction(P, RHO_F), [[0.0, 0.5, 1.0, 1.0], [10 / RHO_F, 0, 0, 0]])
    np.testing.assert_allclose(fill_fraction(P, RHO_F, threshold=20.0)[1], 0.0)  # below the threshold: empty
    J = np.array([[0.2], [0.4]])
    X = stack_inputs(P, J, dtype=np.float64)
    f = OccupancyControlFeatures(n_controls=1, fill_density=RHO_F, add_constant=True, dtype=np.float64).fit(X)
    assert f.n_blocks_ == 2 and f.n_features_out_ == 2 * 4 * 2
    x = f.transform(X)
    # first block: H_i [j, 1]; second block: phi_i [j, 1] (voxel-major within each block)
    np.testing.assert_allclose(x[0, :8], [0, 0, 0.2, 1, 0.2, 1, 0.2, 1])
    np.testing.assert_allclose(x[0, 8:], [0, 0, 0.1, 0.5, 0.2, 1, 0.2, 1])
    names = f.get_feature_names_out()
    assert names[0] == "H0*J0" and names[8] == "F0*J0" and names[-1] == "F3*const"
    # without fill_density: the paper's features, unchanged
    f0 = OccupancyControlFeatures(n_controls=1, add_constant=True, dtype=np.float64).fit(X)
    np.testing.assert_array_equal(f0.transform(X), x[:, :8])
    with pytest.raises(ValueError, match="fill_density"):
        OccupancyControlFeatures(n_controls=1, fill_density=-1.0).fit(X)
    with pytest.raises(ValueError, match="fill_density"):
        fill_fraction(P, 0.0)


def test_fill_model_file_is_schema_2(fill_trained, pile_model_file):
    _, path = fill_trained
    a = read_model_attrs(path)
    assert a["schema_version"] == FILL_SCHEMA_VERSION and a["fill_density"] == RHO_F
    m = load_model(path)
    assert m.fill_density == RHO_F and m.n_blocks == 2
    assert m.velocity.coef.shape == (3 * m.n_voxels, 2 * m.n_voxels * m.n_columns_per_voxel)
    # a model without fill features stays schema 1, with no fill attribute
    b = read_model_attrs(pile_model_file)
    assert b["schema_version"] == SCHEMA_VERSION and "fill_density" not in b
    assert load_model(pile_model_file).n_blocks == 1


@pytest.mark.parametrize("edit, match", [
    (lambda f: f.attrs.__delitem__("fill_density"), "fill_density"),
    (lambda f: f.attrs.__setitem__("fill_density", -3.0), "fill_density"),
    (lambda f: f.attrs.__setitem__("schema_version", SCHEMA_VERSION), "fill_density is set"),
])
def test_inconsistent_fill_files_are_refused(fill_trained, tmp_path, edit, match):
    import shutil

    _, path = fill_trained
    bad = tmp_path / "bad.h5"
    shutil.copy(path, bad)
    with h5py.File(bad, "r+") as f:
        edit(f)
    with pytest.raises(ModelFileError, match=match):
        load_model(bad)


def test_fill_predictor_equals_sklearn_pipeline(fill_trained, synthetic_pile_samples):
    res, path = fill_trained
    s = synthetic_pile_samples
    model = load_model(path)
    X = stack_inputs(s.P, s.J)
    sk = res.velocity_pipeline.predict(X)
    full = Predictor(model, form="full")
    assert full.needs_fill
    for i in range(0, len(X), 5):
        out = full.predict(s.P[i] > 0, s.J[i], fill=fill_fraction(s.P[i], RHO_F))
        assert _rel(out.velocity.reshape(-1), sk[i]) < 1e-5
        assert _rel(full.predict_density(s.P[i], s.J[i]).velocity.reshape(-1), sk[i]) < 1e-5
    # the fill matters: the same occupancy at another fill gives another field
    occ = s.P[3] > 0
    a = full.predict(occ, s.J[3], fill=np.full(model.n_voxels, 0.2)).velocity
    b = full.predict(occ, s.J[3], fill=np.full(model.n_voxels, 0.9)).velocity
    assert np.abs(a - b).max() > 1e-3
    lr = Predictor(model, form="lowrank")
    out = lr.predict_density(s.P[7], s.J[7])
    assert _rel(out.velocity.reshape(-1), sk[7]) < 0.2  # the truncated form, within its R^2 tolerance
    with pytest.raises(ValueError, match="fill"):
        full.predict(occ, s.J[3])
    with pytest.raises(ValueError, match="fill"):
        full.predict(occ, s.J[3], fill=np.ones(model.n_voxels - 1))
    with pytest.raises(ValueError, match="finite"):
        full.predict(occ, s.J[3], fill=np.full(model.n_voxels, np.nan))


@pytest.mark.parametrize("form", ["full", "lowrank"])
def test_fill_incremental_equals_cold(fill_trained, form):
    _, path = fill_trained
    model = load_model(path)
    rng = np.random.default_rng(3)
    inc = Predictor(model, form=form, refresh_every=40)
    cold = Predictor(model, form=form, incremental=False)
    nv = model.n_voxels
    occ = rng.random(nv) < 0.5
    phi = rng.random(nv)
    for _ in range(100):
        flip = rng.choice(nv, size=int(rng.integers(0, 3)), replace=False)
        occ[flip] = ~occ[flip]
        few = rng.choice(nv, size=int(rng.integers(0, 4)), replace=False)
        phi[few] = rng.random(few.size)
        j = [rng.uniform(0.0, 0.6)]
        a, b = inc.predict(occ, j, fill=phi), cold.predict(occ, j, fill=phi)
        assert _rel(a.velocity, b.velocity) < 1e-9
    assert inc.stats["incremental"] > 50


def test_reduced_simulation_feeds_the_fill(fill_trained):
    """The reduced DEM gives a fill model the fill fractions of its coarse-grained density."""
    from granrom.core.dem.state import Particles
    from granrom.core.rom.reduced import ReducedSimulation

    _, path = fill_trained
    model = load_model(path)
    pred = Predictor(model)
    calls = []
    real = pred.predict

    def spy(occ, controls, fill=None):
        calls.append(None if fill is None else np.array(fill))
        return real(occ, controls, fill=fill)

    pred.predict = spy
    g = model.grid
    lo = np.asarray(g.origin) + 0.1 * np.asarray(g.extent)
    hi = np.asarray(g.origin) + np.asarray([0.9, 0.9, 0.5]) * np.asarray(g.extent)
    x = np.random.default_rng(0).uniform(lo, hi, (60, 3))
    p = Particles.from_arrays(x, np.full(60, 0.02), 2500.0)
    sim = ReducedSimulation(p, pred, g, predict_period=0.05)
    sim.step(0.1, {"outlet_velocity": 0.2})
    assert calls and all(c is not None for c in calls)
    np.testing.assert_allclose(calls[-1], pred.fill_of(sim._cg.mass_density))
    assert 0 < calls[-1].max() <= 1.0


def test_sensor_runtime_gives_the_height_fraction(fill_trained):
    """The service's sensor-driven runtime feeds a fill model each voxel's height fraction under
    the sensed surface."""
    from granrom.core.cg.fields import occupancy_from_height
    from granrom.server.runtimes.predict import PredictRuntime

    _, path = fill_trained
    model = load_model(path)
    pred = Predictor(model)
    rt = PredictRuntime(model, pred)
    g = model.grid
    nx, ny, nz = g.shape
    surf = np.full((nx, ny), g.origin[2] + 0.37 * g.extent[2])
    out = rt.step(1 / 60, {"outlet_velocity": 0.3}, surf)
    fill = occupancy_from_height(surf, g, origin=np.asarray(g.origin), mode="fraction")
    assert np.any((fill > 0) & (fill < 1))  # a voxel layer cut by the surface
    ref = Predictor(model).predict(out.occupancy, [0.3], fill=fill)
    np.testing.assert_allclose(out.velocity, ref.velocity.astype(np.float32), rtol=1e-6, atol=1e-7)


def test_auto_field_correction_follows_the_model():
    """``field_correction="auto"``: the closed-wall projection for an occupancy-feature model of
    the fully reduced pile, the field as predicted for a fill-feature model (measured, session 18)."""
    from granrom.core.rom.scene import default_field_correction, resolve_field_correction

    assert default_field_correction("pile", "reduced") == "divergence-free-walls"
    assert default_field_correction("pile", "reduced", fill_features=True) is None
    assert default_field_correction("pile", "adaptive") is None
    assert resolve_field_correction("auto", "pile", "reduced", True) is None
    assert resolve_field_correction("divergence-free", "pile", "reduced", True) == "divergence-free"


def test_a_fill_model_runs_without_sklearn():
    """The service's base install has no scikit-learn: a fill model (the shipped default pile-2)
    must predict and drive a reduced step with sklearn unimportable."""
    import subprocess
    import sys
    from pathlib import Path

    model = Path(__file__).resolve().parents[3] / "models" / "pile-2.h5"
    code = (
        "import sys; sys.modules['sklearn'] = None\n"
        "import numpy as np\n"
        "from granrom.core.rom.modelfile import load_model\n"
        "from granrom.core.rom.predictor import Predictor\n"
        "from granrom.core.rom.reduced import ReducedSimulation\n"
        "from granrom.core.dem.state import Particles\n"
        f"m = load_model({str(model)!r})\n"
        "p = Predictor(m); p.warmup(); assert p.needs_fill\n"
        "out = p.predict_density(np.full(m.n_voxels, 700.0), [0.2]); assert np.isfinite(out.velocity).all()\n"
        "g = m.grid; lo = np.asarray(g.origin) + 0.2 * np.asarray(g.extent)\n"
        "x = lo + np.random.default_rng(0).random((40, 3)) * 0.3 * np.asarray(g.extent)\n"
        "sim = ReducedSimulation(Particles.from_arrays(x, np.full(40, 0.05), 2500.0), p, g)\n"
        "sim.step(0.2, {'outlet_velocity': 0.2}); print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
