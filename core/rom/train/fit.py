"""Training (paper section 4.4): the samples' checks, :func:`train_model` and its provenance.

See :mod:`granrom.core.rom.train` for the steps; the sweep and the pipeline are in
:mod:`granrom.core.rom.train.sweep`.
"""
from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any, Sequence

import numpy as np

from granrom.core.grid import GridSpec
from granrom.core.rom.features import OccupancyControlFeatures, occupancy, stack_inputs
from granrom.core.rom.modelfile import Envelope, LinearHead, RomModel
from granrom.core.rom.train.sweep import (DEFAULT_ALPHAS, SweepResult, _predict_chunked, default_v0,
                                          make_pipeline, ridge_sweep, split_by_run, truncate_coefficients,
                                          velocity_errors)
from granrom.core.samples.hashing import dataset_hash

# --------------------------------------------------------------------------------- the samples
@dataclass
class ArraySamples:
    """In-memory samples with the fields of ``granrom.core.samples.SampleSet`` (see contracts).

    P (n, nv) kg/m^3, U (n, nv, 3) m/s, T (n, nv) m^2/s^2, J (n, nj), F (n, nf), run (n,), t (n,) s.
    """

    grid: GridSpec
    control_names: list[str]
    control_units: list[str]
    force_names: list[str]
    force_units: list[str]
    P: np.ndarray
    U: np.ndarray
    T: np.ndarray
    J: np.ndarray
    F: np.ndarray
    run: np.ndarray
    t: np.ndarray
    attrs: dict = field(default_factory=dict)


def _check_samples(s) -> None:
    n, nv = np.shape(s.P)
    if s.grid.n_voxels != nv:
        raise ValueError(f"P has {nv} voxels but the grid has {s.grid.n_voxels}")
    if np.shape(s.U) not in ((n, nv, 3), (n, 3 * nv)):
        raise ValueError(f"U must be (n, nv, 3) = {(n, nv, 3)}, got {np.shape(s.U)}")
    if np.ndim(s.J) != 2 or np.shape(s.J)[0] != n or np.shape(s.J)[1] != len(s.control_names):
        raise ValueError(f"J must be (n, nj) = {(n, len(s.control_names))}, got {np.shape(s.J)}")
    if len(s.control_units) != len(s.control_names):
        raise ValueError("control_names and control_units differ in length")
    if np.shape(s.run) != (n,):
        raise ValueError(f"run must be (n,) = ({n},), got {np.shape(s.run)}")
    F = getattr(s, "F", None)
    if F is not None and np.size(F) and (np.shape(F)[0] != n or np.shape(F)[1] != len(s.force_names)):
        raise ValueError(f"F must be (n, nf) = {(n, len(s.force_names))}, got {np.shape(F)}")
    for name in ("P", "U", "J"):
        if not np.all(np.isfinite(getattr(s, name))):
            raise ValueError(f"samples field {name} has non-finite values")


# ----------------------------------------------------------------------------------- training
@dataclass
class TrainResult:
    """What :func:`train_model` produced: the model, sweeps, fitted pipelines and notes."""

    model: RomModel
    velocity_sweep: SweepResult
    force_sweep: SweepResult | None
    velocity_pipeline: Any
    force_pipeline: Any
    train_runs: np.ndarray
    test_runs: np.ndarray
    lowrank: dict[str, Any] | None
    timings: dict[str, float]
    notes: list[str]


def train_model(samples, scene: str, *, alphas: Sequence[float] = DEFAULT_ALPHAS, test_size: float = 0.2,
                seed: int = 0, add_constant: bool | None = None, occupancy_threshold: float = 0.0,
                v0: float | None = None, lowrank_tol: float | None = 0.005, form: str = "auto",
                max_full_bytes: int = 20 * 2**20, max_rank: int | None = None, train_force: bool = True,
                progress: bool = True, fill_density: float = 0.0,
                extra_provenance: dict | None = None, prior: RomModel | None = None) -> TrainResult:
    """Train the velocity (and force) ridge models of a SampleSet-like dataset.

    Args:
        samples: a ``SampleSet`` (or :class:`ArraySamples`).
        scene: scene name stored in the model ("pile", "blade", ...).
        alphas: penalties to sweep; the best test R^2 is exported (each head its own).
        test_size: fraction of runs held out; seed: split seed.
        add_constant: append a constant to J; None = True when the dataset has forces.
        occupancy_threshold: density above which a voxel is occupied, kg/m^3.
        v0: characteristic speed of E_v, m/s; None = :func:`default_v0`.
        lowrank_tol: keep a truncated SVD of the velocity coefficients whose test R^2 is within
            this of the full model (None: no low-rank form).
        form: what the file stores for velocity: ``"full"``, ``"lowrank"``, ``"both"``, or
            ``"auto"`` (both when the full float32 matrix is at most ``max_full_bytes``, else
            low-rank only; full when there is no useful low-rank form).
        max_rank: cap on the low-rank rank (file size 4 r (3 nv + p) bytes); if the tolerance
            needs more, the capped form is kept and the R^2 loss is noted.
        train_force: train the force head when the dataset has forces.
        fill_density: rho_f of the fill features, kg/m^3 (0: the paper's occupancy features only;
            :mod:`granrom.core.rom.features`).
        extra_provenance: merged into the model's provenance.
        prior: a model on the same grid, controls and features (e.g. one widened from a narrower
            scene, :mod:`granrom.core.rom.train.widen`) that the fit starts from: each head is
            ridge regression of the residual ``Y - prior(X)``, so the penalty shrinks the
            coefficients toward the prior's instead of toward zero (:class:`PriorOffset`); the
            file stores the sum. Scores are of the sum. The prior needs full coefficients (a
            force head too if the force is trained).
    """
    if form not in ("auto", "full", "lowrank", "both"):
        raise ValueError(f"form must be auto, full, lowrank or both, got {form!r}")
    _check_samples(samples)
    timings: dict[str, float] = {}
    notes: list[str] = []
    t_all = time.perf_counter()
    grid: GridSpec = samples.grid
    nv = grid.n_voxels
    n = np.shape(samples.P)[0]
    nj = len(samples.control_names)
    F = getattr(samples, "F", None)
    has_force = train_force and F is not None and np.size(F) > 0 and len(samples.force_names) > 0
    if add_constant is None:
        add_constant = bool(has_force)
    run = np.asarray(samples.run).reshape(-1)
    tr, te = split_by_run(run, test_size=test_size, seed=seed)
    train_runs, test_runs = np.unique(run[tr]), np.unique(run[te])

    J = np.asarray(samples.J, dtype=np.float64)
    cmin, cmax = J[tr].min(axis=0), J[tr].max(axis=0)
    if v0 is None:
        v0, v0_how = default_v0(samples.control_names, samples.control_units, cmin, cmax)
    else:
        if not (np.isfinite(v0) and v0 > 0):
            raise ValueError(f"v0 must be finite and > 0 m/s, got {v0}")
        v0_how = "given"
    v0 = float(v0)

    t1 = time.perf_counter()
    X_all = stack_inputs(samples.P, samples.J, dtype=np.float32)
    feats = OccupancyControlFeatures(n_controls=nj, occupancy_threshold=occupancy_threshold,
                                     add_constant=add_constant, fill_density=fill_density).fit(X_all[tr])
    Xf_tr = feats.transform(X_all[tr])
    Xf_te = feats.transform(X_all[te])
    Y_all = np.asarray(samples.U, dtype=np.float32).reshape(n, 3 * nv)
    Y_tr, Y_te = Y_all[tr], Y_all[te]
    occ_te = occupancy(np.asarray(samples.P)[te], occupancy_threshold)
    occ_tr_counts = occupancy(np.asarray(samples.P)[tr], occupancy_threshold).sum(axis=1)
    timings["features_s"] = time.perf_counter() - t1
    if prior is not None:
        _check_prior(prior, grid, list(samples.control_names), bool(add_constant), occupancy_threshold,
                     fill_density, feats.n_features_out_, has_force)
        vprior = (np.asarray(prior.velocity.coef, np.float64), np.asarray(prior.velocity.intercept, np.float64))
        Yp_tr, Yp_te = _offset(Xf_tr, *vprior), _offset(Xf_te, *vprior)
    else:
        vprior = None
        Yp_tr = Yp_te = np.zeros((1, 1), dtype=np.float32)

    def ev_metric(rows: slice, pred: np.ndarray) -> np.ndarray:
        return velocity_errors(Y_te[rows], pred + Yp_te[rows] if vprior is not None else pred, occ_te[rows], v0)

    vs = ridge_sweep(Xf_tr, Y_tr - Yp_tr if vprior is not None else Y_tr, Xf_te,
                     Y_te - Yp_te if vprior is not None else Y_te, alphas, metric=ev_metric,
                     metric_name="test_velocity_error", progress=progress, desc="velocity sweep")
    timings["velocity_sweep_s"] = vs.seconds

    t1 = time.perf_counter()
    alpha_v = vs.best_alpha
    vpipe = make_pipeline(nj, alpha_v, add_constant, occupancy_threshold, fill_density=fill_density)
    if vprior is not None:
        vpipe = PriorOffset(vpipe, *vprior)
    vpipe.fit(X_all[tr], Y_tr)
    ridge = vpipe.named_steps["ridge"]
    coef = np.asarray(ridge.coef_, dtype=np.float64).reshape(3 * nv, feats.n_features_out_)
    intercept = np.asarray(ridge.intercept_, dtype=np.float64).reshape(3 * nv)
    if vprior is not None:
        coef, intercept = coef + vprior[0], intercept + vprior[1]
    coef = coef.astype(np.float32)
    timings["velocity_fit_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    from sklearn.metrics import r2_score

    pred_te = _predict_chunked(vpipe, X_all[te])
    pred_tr = _predict_chunked(vpipe, X_all[tr])
    v_scores = dict(
        train_r2=float(r2_score(Y_tr, pred_tr, multioutput="variance_weighted")),
        test_r2=float(r2_score(Y_te, pred_te, multioutput="variance_weighted")),
        train_r2_uniform=float(r2_score(Y_tr, pred_tr)), test_r2_uniform=float(r2_score(Y_te, pred_te)),
        test_velocity_error=float(np.nanmean(velocity_errors(Y_te, pred_te, occ_te, v0))),
    )
    del pred_tr
    timings["velocity_score_s"] = time.perf_counter() - t1
    refit_r2 = v_scores["test_r2"]
    if vprior is not None:
        refit_r2 = float(r2_score(Y_te - Yp_te, pred_te - Yp_te, multioutput="variance_weighted"))
        v_scores["test_r2_of_residual"] = refit_r2
        notes.append(f"prior model: the penalty sweeps' R^2 are of the residual y - prior(x) (velocity test "
                     f"R^2 of the residual {refit_r2:.4f}, of the sum {v_scores['test_r2']:.4f})")
    if abs(refit_r2 - vs.test_r2[vs.best_index]) > 1e-3:
        notes.append(f"sklearn refit test R^2 {refit_r2:.5f} differs from the sweep's "
                     f"{vs.test_r2[vs.best_index]:.5f} at alpha={alpha_v:g} (float32 fit)")

    lowrank = None
    if lowrank_tol is not None and form != "full":
        t1 = time.perf_counter()
        x_mean = Xf_tr.mean(axis=0, dtype=np.float64)
        lowrank = truncate_coefficients(coef, intercept, x_mean, Xf_te, Y_te, v_scores["test_r2"], lowrank_tol,
                                        seed=seed, rank_bound=max(1, tr.size - 1), max_rank=max_rank)
        if lowrank is not None and not lowrank["within_tol"]:
            notes.append(f"rank capped at {lowrank['rank']} (max_rank): low-rank test R^2 {lowrank['test_r2']:.4f} "
                         f"is more than {lowrank_tol} below the full model's {v_scores['test_r2']:.4f}")
        timings["lowrank_s"] = time.perf_counter() - t1
        if lowrank is not None:
            pred_lr = lowrank["intercept"] + (Xf_te.astype(np.float64) @ lowrank["right"].T.astype(np.float64)) \
                @ lowrank["left"].T.astype(np.float64)
            lowrank["test_velocity_error"] = float(np.nanmean(velocity_errors(Y_te, pred_lr, occ_te, v0)))
            del pred_lr
        else:
            notes.append("no truncated rank below break-even keeps test R^2 within "
                         f"{lowrank_tol} of the full model; the file stores full coefficients")
    full_bytes = coef.size * 4
    if lowrank is None:
        store_full = True
    elif form == "auto":
        store_full = full_bytes <= max_full_bytes
        if not store_full:
            notes.append(f"full velocity coefficients ({full_bytes / 2**20:.0f} MiB) exceed "
                         f"{max_full_bytes / 2**20:.0f} MiB: compact file with the rank-{lowrank['rank']} form only")
    else:
        store_full = form in ("full", "both")
    if form == "lowrank" and lowrank is None:
        raise ValueError("form='lowrank' but no low-rank form reaches the R^2 tolerance")
    if lowrank is not None:
        v_scores.update(lowrank_rank=float(lowrank["rank"]), lowrank_test_r2=lowrank["test_r2"],
                        lowrank_test_velocity_error=lowrank["test_velocity_error"])
    v_scores["sweep_test_r2_at_alpha"] = float(vs.test_r2[vs.best_index])
    vhead = LinearHead(intercept=intercept, coef=coef if store_full else None, alpha=alpha_v,
                       lowrank_left=None if lowrank is None else lowrank["left"],
                       lowrank_right=None if lowrank is None else lowrank["right"],
                       lowrank_intercept=None if lowrank is None else lowrank["intercept"],
                       scores=v_scores, sweep=vs.to_arrays())
    del Y_tr, Y_te

    fs, fpipe, fhead = None, None, None
    if has_force:
        Ff = np.asarray(F, dtype=np.float32)
        F_tr, F_te = Ff[tr], Ff[te]
        fprior = None
        if prior is not None:
            fprior = (np.asarray(prior.force.coef, np.float64), np.asarray(prior.force.intercept, np.float64))
        fs = ridge_sweep(Xf_tr, F_tr if fprior is None else F_tr - _offset(Xf_tr, *fprior), Xf_te,
                         F_te if fprior is None else F_te - _offset(Xf_te, *fprior), alphas, progress=progress,
                         desc="force sweep")
        timings["force_sweep_s"] = fs.seconds
        alpha_f = fs.best_alpha
        fpipe = make_pipeline(nj, alpha_f, add_constant, occupancy_threshold, fill_density=fill_density)
        if fprior is not None:
            fpipe = PriorOffset(fpipe, *fprior)
        fpipe.fit(X_all[tr], F_tr)
        fr = fpipe.named_steps["ridge"]
        fcoef = np.asarray(fr.coef_, dtype=np.float64).reshape(F_tr.shape[1], feats.n_features_out_)
        fint = np.asarray(fr.intercept_, dtype=np.float64).reshape(F_tr.shape[1])
        if fprior is not None:
            fcoef, fint = fcoef + fprior[0], fint + fprior[1]
        fcoef = fcoef.astype(np.float32)
        fp_tr = _predict_chunked(fpipe, X_all[tr]).reshape(F_tr.shape)
        fp_te = _predict_chunked(fpipe, X_all[te]).reshape(F_te.shape)
        f64 = F_te.astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.sqrt(((fp_te - f64) ** 2).sum(axis=0) / (f64 ** 2).sum(axis=0))
        f_scores = dict(
            train_r2=float(r2_score(F_tr, fp_tr, multioutput="variance_weighted")),
            test_r2=float(r2_score(F_te, fp_te, multioutput="variance_weighted")),
            test_r2_per_component=np.asarray(r2_score(F_te, fp_te, multioutput="raw_values"), np.float64),
            test_relative_error_per_component=np.nan_to_num(rel, nan=0.0),
        )
        fsw = fs.to_arrays()
        rel_k = fs.relative_error()
        for c, name in enumerate(samples.force_names):
            fsw[f"test_relative_error_{name}"] = np.nan_to_num(rel_k[:, c], nan=0.0)
        fhead = LinearHead(intercept=fint, coef=fcoef, alpha=alpha_f, scores=f_scores, sweep=fsw)

    attrs = dict(getattr(samples, "attrs", {}) or {})
    prov = _provenance(samples, attrs, scene, n, train_runs, test_runs, seed, test_size, tr.size, te.size)
    prov.update(v0_source=v0_how, wall_time_s=time.perf_counter() - t_all)
    if prior is not None:
        pp = dict(prior.provenance or {})
        prov.update(prior_model=str(getattr(prior, "path", "") or pp.get("name", "")),
                    prior_dataset_hash=str(pp.get("dataset_hash", "")),
                    prior_widened_from_scale=float(pp.get("widened_from_scale", np.nan)))
    if extra_provenance:
        prov.update(extra_provenance)
    env = Envelope(control_min=cmin, control_max=cmax,
                   occupancy_frequency=feats.occupancy_frequency_.astype(np.float32),
                   occupied_min=float(occ_tr_counts.min()), occupied_mean=float(occ_tr_counts.mean()),
                   occupied_max=float(occ_tr_counts.max()))
    model = RomModel(scene=scene, grid=grid, control_names=list(samples.control_names),
                     control_units=list(samples.control_units), add_constant=bool(add_constant),
                     occupancy_threshold=float(occupancy_threshold), v0=v0, velocity=vhead, envelope=env,
                     force=fhead, force_names=list(samples.force_names) if has_force else [],
                     force_units=list(samples.force_units) if has_force else [], provenance=prov,
                     fill_density=float(fill_density))
    timings["total_s"] = time.perf_counter() - t_all
    return TrainResult(model=model, velocity_sweep=vs, force_sweep=fs, velocity_pipeline=vpipe,
                       force_pipeline=fpipe, train_runs=train_runs, test_runs=test_runs, lowrank=lowrank,
                       timings=timings, notes=notes)


def _provenance(samples, attrs: dict, scene: str, n: int, train_runs, test_runs, seed: int, test_size: float,
                n_train: int, n_test: int) -> dict[str, Any]:
    import h5py
    import numba
    import scipy
    import sklearn

    from granrom.core import __version__

    spec = attrs.get("scene_spec", attrs.get("spec", ""))
    if not isinstance(spec, str):
        spec = json.dumps(spec, sort_keys=True, default=str)
    prov: dict[str, Any] = dict(
        scene_spec=spec, scale=float(attrs.get("scale", np.nan)) if attrs.get("scale") is not None else np.nan,
        dataset_seed=str(attrs.get("seed", "")), split_seed=int(seed), test_size=float(test_size),
        dataset_hash=dataset_hash(samples), n_runs=int(np.unique(samples.run).size), n_samples=int(n),
        n_train_samples=int(n_train), n_test_samples=int(n_test),
        train_runs=np.asarray(train_runs, dtype=np.int64), test_runs=np.asarray(test_runs, dtype=np.int64),
        granrom_version=__version__, numpy_version=np.__version__, sklearn_version=sklearn.__version__,
        scipy_version=scipy.__version__, h5py_version=h5py.__version__, numba_version=numba.__version__,
        python_version=platform.python_version(), created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        dataset_attrs=json.dumps({k: v for k, v in attrs.items() if k not in ("scene_spec", "spec")},
                                 sort_keys=True, default=str),
    )
    return prov


# ------------------------------------------------------------------------------------ the prior
def _offset(Xf: np.ndarray, coef: np.ndarray, intercept: np.ndarray) -> np.ndarray:
    """A linear head on features: ``Xf @ coef.T + intercept`` ((n, p) -> (n, t), float32)."""
    return (np.asarray(Xf, np.float64) @ coef.T + intercept).astype(np.float32)


class PriorOffset:
    """A features + ridge pipeline fitted to the residual of a fixed linear prior head.

    ``fit(X, Y)`` fits ``pipeline`` on ``Y - prior(X)``; ``predict(X)`` is ``pipeline.predict(X)
    + prior(X)``, with ``prior(X) = features(X) @ coef.T + intercept`` on the pipeline's own
    fitted features (``coef`` (t, p), ``intercept`` (t,)). ``fit`` returns self;
    ``named_steps`` are the inner pipeline's (its ridge holds the residual coefficients)."""

    def __init__(self, pipeline, coef: np.ndarray, intercept: np.ndarray) -> None:
        self.pipeline = pipeline
        self.coef = np.asarray(coef, np.float64)
        self.intercept = np.asarray(intercept, np.float64)

    @property
    def named_steps(self):
        return self.pipeline.named_steps

    def _prior(self, X: np.ndarray) -> np.ndarray:
        return _offset(self.pipeline.named_steps["features"].transform(X), self.coef, self.intercept)

    def fit(self, X: np.ndarray, Y: np.ndarray) -> "PriorOffset":
        feats = self.pipeline.named_steps["features"].fit(X)
        self.pipeline.fit(X, np.asarray(Y, np.float32) - _offset(feats.transform(X), self.coef, self.intercept))
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.pipeline.predict(X) + self._prior(X)


def _check_prior(prior: RomModel, grid: GridSpec, control_names: list[str], add_constant: bool,
                 occupancy_threshold: float, fill_density: float, n_features: int, has_force: bool) -> None:
    """Refuse a prior whose coefficients do not apply to this dataset's features."""
    problems = []
    if prior.grid != grid:  # the loader's rule for expect_grid: origin, extent, shape and frame
        problems.append(f"grid {prior.grid.to_dict()} (data: {grid.to_dict()})")
    if list(prior.control_names) != list(control_names):
        problems.append(f"controls {list(prior.control_names)} (data: {control_names})")
    if bool(prior.add_constant) != bool(add_constant):
        problems.append(f"constant {bool(prior.add_constant)} (this fit: {bool(add_constant)})")
    if float(prior.occupancy_threshold) != float(occupancy_threshold):
        problems.append(f"occupancy threshold {prior.occupancy_threshold} (this fit: {occupancy_threshold})")
    if float(prior.fill_density or 0.0) != float(fill_density):
        problems.append(f"fill density {prior.fill_density} (this fit: {fill_density})")
    if prior.velocity.coef is None:
        problems.append("no full velocity coefficients (a low-rank-only file)")
    elif prior.velocity.coef.shape[1] != n_features:
        problems.append(f"{prior.velocity.coef.shape[1]} features (this fit: {n_features})")
    if has_force and (prior.force is None or prior.force.coef is None):
        problems.append("no force head (train with --no-force, or give a prior with one)")
    if problems:
        raise ValueError("the prior model does not match this fit: " + "; ".join(problems))
