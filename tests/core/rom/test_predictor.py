"""Runtime predictor: equals the sklearn pipeline, extrapolation flags, empty occupancy."""
import numpy as np
import pytest

from granrom.core.rom.features import stack_inputs
from granrom.core.rom.modelfile import load_model, save_model
from granrom.core.rom.predictor import Predictor
from granrom.core.rom.train import train_model


def _rel(a, b):
    return np.abs(np.asarray(a) - b).max() / max(np.abs(b).max(), 1e-30)


@pytest.fixture(scope="module")
def trained(synthetic_blade_samples, tmp_path_factory):
    res = train_model(synthetic_blade_samples, "blade", alphas=[1e-2, 1.0], progress=False, form="both")
    path = save_model(tmp_path_factory.mktemp("pred") / "blade.h5", res.model)
    return res, load_model(path)


def test_full_form_equals_sklearn_pipeline(trained, synthetic_blade_samples):
    res, model = trained
    s = synthetic_blade_samples
    pred = Predictor(model, form="full")
    X = stack_inputs(s.P, s.J)
    sk_v = res.velocity_pipeline.predict(X)
    sk_f = res.force_pipeline.predict(X)
    for i in range(0, len(X), 7):
        out = pred.predict(s.P[i] > 0, s.J[i])
        assert out.velocity.shape == (model.n_voxels, 3)
        assert _rel(out.velocity.reshape(-1), sk_v[i]) < 1e-5
        assert _rel(out.force, sk_f[i]) < 1e-5
    # dict controls and density input give the same
    out2 = pred.predict_density(s.P[0], {"blade_velocity": float(s.J[0, 0])})
    np.testing.assert_allclose(out2.velocity.reshape(-1), sk_v[0], rtol=1e-5, atol=1e-5 * np.abs(sk_v[0]).max())


def test_lowrank_form_close_to_full(trained, synthetic_blade_samples):
    _, model = trained
    s = synthetic_blade_samples
    full, lr = Predictor(model), Predictor(model, form="lowrank")
    assert full.form == "full" and lr.form == "lowrank" and lr.rank == model.velocity.rank
    # the low-rank kernel equals its own matrix form
    L, R, b = model.velocity.lowrank_left, model.velocity.lowrank_right, model.velocity.lowrank_intercept
    occ, j = s.P[5] > 0, s.J[5]
    x = (occ[:, None] * np.append(j, 1.0)[None, :]).reshape(-1)
    ref = b + L.astype(np.float64) @ (R.astype(np.float64) @ x)
    assert _rel(lr.predict(occ, j).velocity.reshape(-1), ref) < 1e-5
    assert np.isfinite(full.predict(occ, j).velocity).all()


def test_empty_occupancy_gives_intercept(trained):
    _, model = trained
    occ = np.zeros(model.n_voxels, bool)
    out = Predictor(model, form="full").predict(occ, [0.7])
    np.testing.assert_allclose(out.velocity.reshape(-1), model.velocity.intercept, rtol=1e-12)
    np.testing.assert_allclose(out.force, model.force.intercept, rtol=1e-12)
    out_lr = Predictor(model, form="lowrank").predict(occ, [0.7])
    np.testing.assert_allclose(out_lr.velocity.reshape(-1), model.velocity.lowrank_intercept, rtol=1e-12)


def test_extrapolation_flag(trained):
    _, model = trained
    p = Predictor(model)
    lo, hi = model.envelope.control_min[0], model.envelope.control_max[0]
    seen = np.asarray(model.envelope.occupancy_frequency) > 0
    occ = seen.copy()
    inside = p.predict(occ, [0.5 * (lo + hi)])
    assert not inside.extrapolating and inside.outside_controls == () and inside.unseen_voxels == 0
    above = p.predict(occ, [hi + 0.1])
    assert above.extrapolating and above.outside_controls == ("blade_velocity",)
    if not seen.all():  # a voxel never occupied in training
        occ2 = occ.copy()
        occ2[np.flatnonzero(~seen)[0]] = True
        o = p.predict(occ2, [0.5 * (lo + hi)])
        assert o.extrapolating and o.unseen_voxels == 1 and o.outside_controls == ()


def test_bad_inputs(trained):
    _, model = trained
    p = Predictor(model)
    occ = np.zeros(model.n_voxels, bool)
    for bad in ([np.nan], [np.inf]):
        with pytest.raises(ValueError, match="finite"):
            p.predict(occ, bad)
    with pytest.raises(ValueError, match="expected 1 controls"):
        p.predict(occ, [0.1, 0.2])
    with pytest.raises(ValueError, match="occupancy must have shape"):
        p.predict(np.zeros(model.n_voxels + 1, bool), [0.1])
    with pytest.raises(ValueError, match="missing"):
        p.predict(occ, {"speed": 1.0})
    with pytest.raises(ValueError, match="form"):
        Predictor(model, form="fast")


def test_compact_file_has_no_full_form(synthetic_pile_samples, tmp_path):
    res = train_model(synthetic_pile_samples, "pile", alphas=[1e-2, 1.0], progress=False, form="lowrank")
    m = load_model(save_model(tmp_path / "compact.h5", res.model))
    assert m.velocity.coef is None and m.velocity.rank is not None
    p = Predictor(m)
    assert p.form == "lowrank" and not p.has_force
    with pytest.raises(ValueError, match="compact"):
        Predictor(m, form="full")
    p.warmup()


def test_predictor_does_not_import_sklearn():
    import subprocess
    import sys

    code = ("import sys, granrom.core.rom, granrom.core.rom.predictor; "
            "print(any(m == 'sklearn' or m.startswith('sklearn.') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("form", ["full", "lowrank"])
def test_incremental_updates_equal_cold_predictions(trained, form):
    _, model = trained
    rng = np.random.default_rng(5)
    inc = Predictor(model, form=form, refresh_every=50)
    cold = Predictor(model, form=form, incremental=False)
    occ = rng.random(model.n_voxels) < 0.5
    for step in range(120):
        flip = rng.choice(model.n_voxels, size=int(rng.integers(0, 4)), replace=False)
        occ[flip] = ~occ[flip]
        j = [rng.uniform(0.0, 1.5)]
        a, b = inc.predict(occ, j), cold.predict(occ, j)
        assert _rel(a.velocity, b.velocity) < 1e-9 and _rel(a.force, b.force) < 1e-9
    assert inc.stats["incremental"] > 100 and inc.stats["cold"] >= 2  # refreshed every 50
    assert cold.stats["incremental"] == 0
    # the caller's array may be changed in place between calls
    occ[:] = False
    np.testing.assert_allclose(inc.predict(occ, [0.3]).velocity, cold.predict(occ, [0.3]).velocity, rtol=1e-12)


def test_numpy_fallback_equals_kernels():
    from granrom.core.rom.kernels import predict as pm

    rng = np.random.default_rng(0)
    nv, nc, w = 9, 2, 7
    basis = rng.normal(size=(nv * nc, w)).astype(np.float32)
    vox = np.array([0, 4, 8], np.int64)
    sg = np.array([1.0, -1.0, 1.0])
    S1, S2 = np.zeros((nc, w)), np.zeros((nc, w))
    pm.accumulate_columns(basis, vox, sg, S1)
    pm.accumulate_numpy(basis, vox, sg, S2)
    np.testing.assert_allclose(S1, S2, rtol=1e-12)
    jp, b = np.array([0.5, 1.0]), rng.normal(size=w)
    o1, o2 = np.empty(w), np.empty(w)
    pm.combine_full(S1, jp, b, o1)
    pm.combine_full_numpy(S1, jp, b, o2)
    np.testing.assert_allclose(o1, o2, rtol=1e-12)
    L = rng.normal(size=(w, 5)).astype(np.float32)  # L^T (r, t)
    b5 = rng.normal(size=5)
    o1, o2 = np.empty(5), np.empty(5)
    pm.combine_lowrank(S1, jp, L, b5, np.empty(w), o1)
    pm.combine_lowrank_numpy(S1, jp, L, b5, np.empty(w), o2)
    np.testing.assert_allclose(o1, o2, rtol=1e-10)
