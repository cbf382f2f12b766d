"""Training: split by run, the penalty sweep against sklearn, export of the best alpha, `granrom train`."""
import json

import numpy as np
import pytest
from sklearn.linear_model import Ridge
from sklearn.metrics import r2_score

from granrom.core.cli import main
from granrom.core.rom.features import stack_inputs
from granrom.core.rom.modelfile import load_model
from granrom.core.rom.predictor import Predictor
from granrom.core.rom.metrics import velocity_error
from granrom.core.rom.train import (default_v0, make_pipeline, ridge_sweep, split_by_run, train_model,
                                    velocity_errors)


def test_split_by_run_has_no_shared_run():
    run = np.repeat(np.arange(25), 7)
    tr, te = split_by_run(run, test_size=0.2, seed=3)
    assert set(run[tr]).isdisjoint(run[te])
    assert len(tr) + len(te) == run.size and len(np.unique(run[te])) == 5
    tr2, te2 = split_by_run(run, test_size=0.2, seed=3)
    np.testing.assert_array_equal(te, te2)  # seeded
    with pytest.raises(ValueError, match="at least 2 runs"):
        split_by_run(np.zeros(5, int))


@pytest.mark.parametrize("n", [200, 40])  # primal (n >= p) and dual (n < p) solves
def test_sweep_equals_sklearn_ridge(n):
    rng = np.random.default_rng(n)
    p, t = 60, 5
    X = ((rng.random((n, p)) < 0.5) * rng.random((n, 1))).astype(np.float32)
    X[:, 7] = 0.0  # a never-occupied feature
    Y = (X @ rng.normal(size=(p, t)) + 0.1 * rng.normal(size=(n, t))).astype(np.float32)
    Y[:, 1] = 2.0  # a constant target
    Xt = ((rng.random((30, p)) < 0.5) * rng.random((30, 1))).astype(np.float32)
    Yt = (Xt @ rng.normal(size=(p, t))).astype(np.float32)
    sw = ridge_sweep(X, Y, Xt, Yt, [1e-2, 1.0, 1e2])
    assert sw.solver == ("primal" if n >= p else "dual")
    for i, a in enumerate(sw.alphas):
        r = Ridge(alpha=a).fit(X.astype(np.float64), Y.astype(np.float64))
        assert sw.train_r2[i] == pytest.approx(r2_score(Y, r.predict(X), multioutput="variance_weighted"), abs=1e-6)
        assert sw.test_r2[i] == pytest.approx(r2_score(Yt, r.predict(Xt), multioutput="variance_weighted"), abs=1e-5)
        assert sw.test_r2_uniform[i] == pytest.approx(r2_score(Yt, r.predict(Xt)), abs=1e-5)
    with pytest.raises(ValueError, match="alphas"):
        ridge_sweep(X, Y, Xt, Yt, [0.0])


def test_velocity_errors_match_metrics_module():
    rng = np.random.default_rng(0)
    nv = 12
    U = rng.normal(size=(4, 3 * nv))
    Up = U + 0.1 * rng.normal(size=U.shape)
    occ = rng.random((4, nv)) < 0.6
    occ[3] = False
    e = velocity_errors(U, Up, occ, v0=0.5)
    for i in range(3):
        assert e[i] == pytest.approx(velocity_error(U[i].reshape(nv, 3), Up[i].reshape(nv, 3), 0.5, mask=occ[i]))
    assert np.isnan(e[3])


def test_default_v0_uses_controls_in_m_per_s():
    v0, how = default_v0(["depth", "blade_velocity"], ["m", "m/s"], np.array([0.0, -0.2]), np.array([0.2, 1.4]))
    assert v0 == pytest.approx(1.4) and "blade_velocity" in how
    with pytest.raises(ValueError, match="v0"):
        default_v0(["depth"], ["m"], np.array([0.0]), np.array([0.2]))


def test_train_exports_best_alpha_and_matches_sklearn(synthetic_blade_samples):
    s = synthetic_blade_samples
    alphas = [1e-3, 1e-1, 10.0, 1e3]
    res = train_model(s, "blade", alphas=alphas, seed=0, progress=False)
    m = res.model
    vs = res.velocity_sweep
    # split by run: no run on both sides, recorded in the provenance
    assert set(res.train_runs).isdisjoint(res.test_runs)
    np.testing.assert_array_equal(m.provenance["test_runs"], res.test_runs)
    # exported alpha is the one with the best test R^2, per head
    assert m.velocity.alpha == alphas[int(np.argmax(vs.test_r2))]
    assert m.force.alpha == alphas[int(np.argmax(res.force_sweep.test_r2))]
    assert m.velocity.scores["test_r2"] == pytest.approx(vs.test_r2.max(), abs=1e-3)
    # the exported coefficients are the fitted sklearn pipeline's
    ridge = res.velocity_pipeline.named_steps["ridge"]
    assert ridge.alpha == m.velocity.alpha
    if m.velocity.coef is not None:
        np.testing.assert_array_equal(m.velocity.coef, ridge.coef_.astype(np.float32))
    # scores recomputed from the pipeline
    tr = np.isin(s.run, res.train_runs)
    te = ~tr
    X = stack_inputs(s.P, s.J)
    Y = s.U.reshape(len(s.P), -1)
    assert m.velocity.scores["test_r2"] == pytest.approx(
        r2_score(Y[te], res.velocity_pipeline.predict(X[te]), multioutput="variance_weighted"), abs=1e-6)
    assert np.isfinite(vs.metrics["test_velocity_error"]).all()
    # envelope from the training runs only
    np.testing.assert_allclose(m.envelope.control_min, s.J[tr].min(axis=0))
    np.testing.assert_allclose(m.envelope.control_max, s.J[tr].max(axis=0))
    assert m.add_constant and m.force_names == ["fx", "fy", "fz"]
    assert m.force.scores["test_r2_per_component"].shape == (3,)
    # synthetic data is learnable: a sanity floor, not a target
    assert m.velocity.scores["test_r2"] > 0.7 and m.force.scores["test_r2"] > 0.8


def test_lowrank_within_tolerance(synthetic_pile_samples):
    res = train_model(synthetic_pile_samples, "pile", alphas=[1e-3, 1e-1, 1.0], progress=False, form="both")
    v = res.model.velocity
    assert res.lowrank is not None and v.rank is not None
    assert v.rank < min(v.coef.shape)
    assert v.scores["lowrank_test_r2"] >= v.scores["test_r2"] - 0.005
    # rank - 1 (if tried) misses the tolerance: the smallest passing rank was kept
    prev = res.lowrank["tried"].get(v.rank - 1)
    if prev is not None:
        assert prev < v.scores["test_r2"] - 0.005


def test_pipeline_and_bad_samples(synthetic_pile_samples):
    pipe = make_pipeline(1, 1.0)
    assert [n for n, _ in pipe.steps] == ["features", "ridge"]
    s = synthetic_pile_samples
    from dataclasses import replace

    bad = replace(s, J=s.J[:, :0])
    with pytest.raises(ValueError, match="J must be"):
        train_model(bad, "pile", progress=False)
    with pytest.raises(ValueError, match="form"):
        train_model(s, "pile", progress=False, form="tiny")

@pytest.mark.slow
def test_train_command_writes_model_and_report(synthetic_blade_samples, tmp_path, capsys):
    dataset = pytest.importorskip("granrom.core.samples")
    s = synthetic_blade_samples
    ss = dataset.SampleSet(grid=s.grid, control_names=s.control_names, control_units=s.control_units,
                           force_names=s.force_names, force_units=s.force_units, P=s.P, U=s.U, T=s.T, J=s.J,
                           F=s.F, run=s.run, t=s.t, attrs={"scale": 0.5, "seed": 7,
                                                           "scene_spec": json.dumps({"scene": "blade"})})
    data = dataset.write_samples(tmp_path / "samples.h5", ss)
    out = tmp_path / "models" / "blade-test.h5"
    rc = main(["train", "blade", "--data", str(data), "--out", str(out), "--alphas", "0.01,1,100",
               "--report", str(tmp_path / "report"), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "test R^2" in text and "force" in text
    m = load_model(out, expect_scene="blade")
    assert m.provenance["scale"] == 0.5 and m.provenance["dataset_seed"] == "7"
    assert m.provenance["dataset_hash"] == dataset.dataset_hash(data)
    assert m.velocity.alpha in (0.01, 1.0, 100.0)
    md = (tmp_path / "report" / "report.md").read_text()
    assert "exported" in md and "Force model" in md
    png = (tmp_path / "report" / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    out1 = Predictor(m).predict(s.P[0] > 0, s.J[0])
    assert np.isfinite(out1.velocity).all() and out1.force.shape == (3,)
    # --prior: the same data from the model just written, recorded in the provenance
    out2 = tmp_path / "models" / "blade-prior.h5"
    assert main(["train", "blade", "--data", str(data), "--out", str(out2), "--alphas", "1e9", "--prior", str(out),
                 "--no-progress", "--lowrank-tol", "-1", "--report", str(tmp_path / "report2")]) == 0
    md2 = (tmp_path / "report2" / "report.md").read_text()
    assert "fit the residual of the prior model" in md2 and "test R^2 (residual)" in md2
    m2 = load_model(out2, expect_scene="blade")
    assert m2.provenance["prior_model"] == str(out)
    assert "test R^2 (residual)" not in md  # no prior: plain headers
    np.testing.assert_allclose(m2.velocity.coef, m.velocity.coef, rtol=1e-3, atol=1e-5)
    assert main(["train", "pile", "--data", str(data), "--out", str(tmp_path / "x.h5"), "--prior", str(out)]) == 2
    assert "blade" in capsys.readouterr().err


def test_train_command_bad_data(tmp_path, capsys):
    rc = main(["train", "pile", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "m.h5")])
    assert rc == 2 and "no dataset" in capsys.readouterr().err


def test_max_rank_caps_the_lowrank_form(synthetic_pile_samples):
    res = train_model(synthetic_pile_samples, "pile", alphas=[1e-3, 1e-1], progress=False, form="both", max_rank=2)
    v = res.model.velocity
    assert v.rank == 2 and not res.lowrank["within_tol"]
    assert any("capped" in n for n in res.notes)
    assert v.scores["lowrank_test_r2"] < v.scores["test_r2"] - 0.005


def test_prior_is_where_the_penalty_shrinks_to(synthetic_blade_samples):
    """``prior=``: ridge on the residual of a prior model. At a huge penalty the fit is the prior
    (without one it is the training mean); the file's coefficients are the sum the pipeline
    predicts; and a model of the same data as its own prior is refitted to the same optimum."""
    s = synthetic_blade_samples
    X = stack_inputs(s.P, s.J)
    base = train_model(s, "blade", alphas=[1e-2, 1.0], seed=0, progress=False, lowrank_tol=None)
    m0 = base.model
    huge = train_model(s, "blade", alphas=[1e9], seed=0, progress=False, lowrank_tol=None, prior=m0)
    m = huge.model
    np.testing.assert_allclose(m.velocity.coef, m0.velocity.coef, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(m.force.coef, m0.force.coef, rtol=1e-4, atol=1e-4)
    # the residual of m0 on its own training runs has zero mean: the intercepts stay
    np.testing.assert_allclose(m.velocity.intercept, m0.velocity.intercept, atol=1e-5)
    plain = train_model(s, "blade", alphas=[1e9], seed=0, progress=False, lowrank_tol=None).model
    assert np.abs(plain.velocity.coef).max() < 1e-3 * np.abs(m0.velocity.coef).max()
    # what the pipeline predicts is what the file stores (features @ coef.T + intercept)
    feats = huge.velocity_pipeline.named_steps["features"]
    np.testing.assert_allclose(huge.velocity_pipeline.predict(X[:20]),
                               feats.transform(X[:20]) @ m.velocity.coef.T.astype(np.float64) + m.velocity.intercept,
                               rtol=1e-4, atol=1e-5)
    # scores are of the sum: the same as the prior's own on the same split
    assert m.velocity.scores["test_r2"] == pytest.approx(m0.velocity.scores["test_r2"], abs=1e-4)
    # at a finite penalty: sklearn's Ridge on the residual, plus the prior
    alpha = 1.0
    fit = train_model(s, "blade", alphas=[alpha], seed=0, progress=False, lowrank_tol=None, prior=m0).model
    tr = np.isin(s.run, fit.provenance["train_runs"])
    Xf = feats.transform(X[tr]).astype(np.float64)
    Y = s.U.reshape(len(s.P), -1)[tr]
    ref = Ridge(alpha=alpha).fit(Xf, Y - (Xf @ m0.velocity.coef.T.astype(np.float64) + m0.velocity.intercept))
    np.testing.assert_allclose(fit.velocity.coef, ref.coef_ + m0.velocity.coef, rtol=1e-3, atol=1e-4)
    assert fit.provenance["train_runs"].tolist() == m0.provenance["train_runs"].tolist()


def test_prior_that_does_not_fit_is_refused(synthetic_blade_samples):
    s = synthetic_blade_samples
    m0 = train_model(s, "blade", alphas=[1.0], seed=0, progress=False, lowrank_tol=None).model
    with pytest.raises(ValueError, match="prior model does not match.*constant"):
        train_model(s, "blade", alphas=[1.0], seed=0, progress=False, add_constant=False, prior=m0)
    nof = train_model(s, "blade", alphas=[1.0], seed=0, progress=False, lowrank_tol=None, train_force=False).model
    with pytest.raises(ValueError, match="no force head"):
        train_model(s, "blade", alphas=[1.0], seed=0, progress=False, prior=nof)
