"""Training of the ridge predictor (paper section 4.4): split by run, penalty sweep, export.

Pipeline: ``Pipeline([("features", OccupancyControlFeatures), ("ridge", sklearn Ridge)])`` on the
inputs ``[P, J]`` (n, nv + nj); targets ``U`` flattened to (n, 3 nv) (order ``3 * voxel + c``)
for the velocity head and ``F`` (n, nf) for the force head (a separate pipeline, own penalty).

Steps of :func:`train_model`:

1. 80/20 split by run (sklearn ``GroupShuffleSplit``, seeded): no run is in both sets.
2. Penalty sweep (:func:`ridge_sweep`): the exact ridge solutions for every alpha from one
   eigendecomposition of the centred Gram matrix (``X^T X`` when n >= p, else ``X X^T``),
   accumulated over row chunks in float64. Train R^2 comes in closed form; test predictions
   per alpha are ``A diag(1/(s + alpha)) Z`` with ``A``, ``Z`` computed once. Feature columns
   that are constant in training (never-occupied voxels) and constant target columns are
   dropped from the solve; their coefficients are exactly zero, as in sklearn.
3. The best alpha (highest test R^2) is refitted with the sklearn Pipeline on the training
   runs, and its scores are recomputed from the pipeline's own predictions.
4. Optional truncated SVD of the velocity coefficients: the smallest rank whose test R^2 is
   within ``lowrank_tol`` (0.005) of the full model's.

R^2 is ``sklearn.metrics.r2_score(..., multioutput="variance_weighted")``, i.e. one pooled
``1 - SS_res / SS_tot`` over all outputs; the per-output mean ("uniform_average", which gives
never-occupied voxels with a trivially predicted zero velocity full weight) is reported too.

E_v (paper eq. 12, unweighted, w = 1): per test sample, over its occupied voxels V_B
(``P > occupancy_threshold``), ``sqrt(sum |u - u'|^2 / (N_B v0^2))`` (the discretisation of
:func:`granrom.core.rom.metrics.velocity_error`); the reported value is the mean over test
samples with a non-empty V_B. ``v0`` defaults to the largest |control| in the training envelope
over the controls in m/s (the outlet velocity for the pile, the blade velocity for the blade).

Memory: inputs and features are float32; the solve holds the (m, m) Gram matrix, its
eigenvectors and the (m, t) projected targets in float64, m = min(n_train, p). For the standard
pile dataset (n = 50 000 samples, nv = 3000, nj = 1, p = 3000, t = 9000): U 1.8 GB, features
0.6 GB, solve ~0.5 GB, sklearn refit ~3 GB (float32, copies of X and y) -> ~6 GB peak.
"""
from __future__ import annotations

import hashlib
import json
import platform
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from granrom.core.grid import GridSpec
from granrom.core.rom.features import OccupancyControlFeatures, occupancy, stack_inputs
from granrom.core.rom.modelfile import Envelope, LinearHead, RomModel, save_model

__all__ = ["DEFAULT_ALPHAS", "SweepResult", "TrainResult", "ArraySamples", "split_by_run", "default_v0",
           "velocity_errors", "ridge_sweep", "make_pipeline", "train_model", "dataset_hash",
           "truncate_coefficients", "make_synthetic_samples", "train_synthetic_model", "scene_grid"]

DEFAULT_ALPHAS = tuple(float(a) for a in np.logspace(-3, 3, 13))
"""1e-3 .. 1e3 at half decades."""

_CHUNK = 4096


# ------------------------------------------------------------------------------------- helpers
def split_by_run(run: np.ndarray, test_size: float = 0.2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Indices (train, test) of an 80/20 split by run (``GroupShuffleSplit``); no run in both.

    ``test_size`` is the fraction of runs in the test set. Needs at least 2 runs.
    """
    from sklearn.model_selection import GroupShuffleSplit

    run = np.asarray(run).reshape(-1)
    n_runs = np.unique(run).size
    if n_runs < 2:
        raise ValueError(f"a split by run needs at least 2 runs, the dataset has {n_runs}")
    if not 0.0 < test_size < 1.0:
        raise ValueError(f"test_size must be in (0, 1), got {test_size}")
    gss = GroupShuffleSplit(n_splits=1, test_size=test_size, random_state=seed)
    tr, te = next(gss.split(np.zeros(run.size), groups=run))
    return np.sort(tr), np.sort(te)


def default_v0(control_names: Sequence[str], control_units: Sequence[str], cmin: np.ndarray,
               cmax: np.ndarray) -> tuple[float, str]:
    """The characteristic speed v0 of E_v and a sentence saying where it came from.

    v0 = max |control| over the training envelope of the controls whose unit is m/s.
    """
    best, name = 0.0, None
    for n, u, lo, hi in zip(control_names, control_units, cmin, cmax):
        if u.strip() == "m/s":
            m = max(abs(float(lo)), abs(float(hi)))
            if m > best:
                best, name = m, n
    if name is None or best <= 0:
        raise ValueError("cannot choose v0: no control in m/s with a non-zero range; pass v0 explicitly")
    return best, f"max |{name}| in the training envelope"


def velocity_errors(U_true: np.ndarray, U_pred: np.ndarray, occ: np.ndarray, v0: float) -> np.ndarray:
    """Per-sample E_v (unweighted, V_B = occupied voxels): (n, 3 nv), (n, 3 nv), (n, nv) -> (n,).

    NaN for a sample without occupied voxels.
    """
    n = U_true.shape[0]
    d2 = ((np.asarray(U_true, np.float64) - U_pred).reshape(n, -1, 3) ** 2).sum(axis=2)
    nb = occ.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.sqrt((d2 * occ).sum(axis=1) / (nb * v0 * v0))
    e[nb == 0] = np.nan
    return e


def _r2(rss: np.ndarray, tss: np.ndarray) -> tuple[float, float]:
    """(variance-weighted, uniform-average) R^2 from per-output RSS and TSS (sklearn conventions)."""
    rss = np.asarray(rss, np.float64)
    tss = np.asarray(tss, np.float64)
    st = tss.sum()
    # as sklearn: outputs without variance get weight 0 in the variance-weighted score
    vw = 1.0 - rss[tss > 0].sum() / st if st > 0 else (1.0 if rss.sum() == 0 else 0.0)
    per = np.where(tss > 0, 1.0 - rss / np.where(tss > 0, tss, 1.0), np.where(rss == 0, 1.0, 0.0))
    return float(vw), float(per.mean())


def _chunks(n: int, size: int = _CHUNK):
    for a in range(0, n, size):
        yield slice(a, min(n, a + size))


def _tqdm(it, progress: bool, **kw):
    if not progress:
        return it
    from tqdm.auto import tqdm

    return tqdm(it, **kw)


# ------------------------------------------------------------------------------------ the sweep
@dataclass
class SweepResult:
    """Scores of a penalty sweep.

    Attributes:
        alphas: (k,) penalties.
        train_r2, test_r2: (k,) variance-weighted R^2.
        train_r2_uniform, test_r2_uniform: (k,) uniform-average R^2.
        test_rss: (k, t) residual sum of squares per output on the test set.
        test_tss: (t,) total sum of squares (about the test mean) per output.
        test_ss: (t,) sum of squares of the test targets (for relative errors).
        metrics: name -> (k,) extra test metrics (e.g. ``test_velocity_error``).
        solver: ``"primal"`` (X^T X) or ``"dual"`` (X X^T).
        seconds: wall time.
    """

    alphas: np.ndarray
    train_r2: np.ndarray
    test_r2: np.ndarray
    train_r2_uniform: np.ndarray
    test_r2_uniform: np.ndarray
    test_rss: np.ndarray
    test_tss: np.ndarray
    test_ss: np.ndarray
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    solver: str = "primal"
    seconds: float = 0.0

    @property
    def best_index(self) -> int:
        return int(np.nanargmax(self.test_r2))

    @property
    def best_alpha(self) -> float:
        return float(self.alphas[self.best_index])

    def relative_error(self) -> np.ndarray:
        """(k, t) relative RMS test error per output: sqrt(RSS / sum y^2)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(self.test_rss / np.where(self.test_ss > 0, self.test_ss, np.nan))

    def to_arrays(self) -> dict[str, np.ndarray]:
        d = dict(alphas=self.alphas, train_r2=self.train_r2, test_r2=self.test_r2,
                 train_r2_uniform=self.train_r2_uniform, test_r2_uniform=self.test_r2_uniform)
        d.update(self.metrics)
        return d


def ridge_sweep(X_train: np.ndarray, Y_train: np.ndarray, X_test: np.ndarray, Y_test: np.ndarray,
                alphas: Sequence[float] = DEFAULT_ALPHAS,
                metric: Callable[[slice, np.ndarray], np.ndarray] | None = None, metric_name: str = "metric",
                progress: bool = False, desc: str = "ridge sweep") -> SweepResult:
    """Exact ridge regression (with intercept, as sklearn ``Ridge``) for every alpha at once.

    Args:
        X_train: (n, p) features; Y_train: (n, t) targets; X_test: (m, p); Y_test: (m, t).
        alphas: penalties (> 0).
        metric: optional ``metric(rows, Y_pred_rows) -> (len(rows),)`` per-test-sample values for
            test rows ``rows`` (a slice); their NaN-mean per alpha goes to ``metrics[metric_name]``.
        progress: tqdm bars.

    Returns a :class:`SweepResult`.
    """
    import scipy.linalg

    t0 = time.perf_counter()
    alphas = np.asarray(alphas, dtype=np.float64).reshape(-1)
    if alphas.size == 0 or np.any(~np.isfinite(alphas)) or np.any(alphas <= 0):
        raise ValueError(f"alphas must be finite and > 0, got {alphas.tolist()}")
    n, p = X_train.shape
    if Y_train.shape[0] != n or X_test.shape[1] != p or Y_test.shape[0] != X_test.shape[0] \
            or Y_test.shape[1] != Y_train.shape[1]:
        raise ValueError(f"inconsistent shapes X_train {X_train.shape}, Y_train {Y_train.shape}, "
                         f"X_test {X_test.shape}, Y_test {Y_test.shape}")
    if n < 2:
        raise ValueError("ridge_sweep needs at least 2 training samples")
    t = Y_train.shape[1]
    keep = np.flatnonzero(np.ptp(X_train, axis=0) > 0)          # varying features
    act = np.flatnonzero(np.ptp(Y_train, axis=0) > 0)           # varying targets
    xm = X_train.mean(axis=0, dtype=np.float64)
    ym = Y_train.mean(axis=0, dtype=np.float64)
    xmk, yma = xm[keep], ym[act]
    m_test = X_test.shape[0]
    primal = n >= keep.size
    if keep.size == 0 or act.size == 0:
        s = np.zeros(0)
        Z = np.zeros((0, act.size))
        A = np.zeros((m_test, 0), np.float32)
        yss = np.zeros(act.size)
        primal = True
    elif primal:
        G = np.zeros((keep.size, keep.size))
        C = np.zeros((keep.size, act.size))
        yss = np.zeros(act.size)
        for rows in _tqdm(list(_chunks(n)), progress, desc=f"{desc}: Gram", leave=False):
            xc = X_train[rows][:, keep].astype(np.float64) - xmk
            yc = Y_train[rows][:, act].astype(np.float64) - yma
            G += xc.T @ xc
            C += xc.T @ yc
            yss += np.einsum("ij,ij->j", yc, yc)
        s, V = scipy.linalg.eigh(G, overwrite_a=True, check_finite=False)
        del G
        Z = V.T @ C
        del C
        A = np.empty((m_test, keep.size), np.float32)
        for rows in _chunks(m_test):
            A[rows] = (X_test[rows][:, keep].astype(np.float64) - xmk) @ V
        del V
    else:
        Xc = X_train[:, keep].astype(np.float64) - xmk
        Yc = Y_train[:, act].astype(np.float64) - yma
        yss = np.einsum("ij,ij->j", Yc, Yc)
        K = Xc @ Xc.T
        s, Q = scipy.linalg.eigh(K, overwrite_a=True, check_finite=False)
        del K
        Z = Q.T @ Yc
        del Yc
        A = np.empty((m_test, n), np.float32)
        for rows in _chunks(m_test):
            A[rows] = ((X_test[rows][:, keep].astype(np.float64) - xmk) @ Xc.T) @ Q
        del Xc, Q
    s = np.clip(s, 0.0, None)
    Z2 = Z * Z

    Yte64_mean = Y_test.mean(axis=0, dtype=np.float64)
    test_tss = np.zeros(t)
    test_ss = np.zeros(t)
    for rows in _chunks(m_test):
        yt = Y_test[rows].astype(np.float64)
        test_tss += ((yt - Yte64_mean) ** 2).sum(axis=0)
        test_ss += (yt * yt).sum(axis=0)
    train_tss = np.zeros(t)
    train_tss[act] = yss

    k = alphas.size
    out = dict(train_r2=np.empty(k), test_r2=np.empty(k), train_r2_uniform=np.empty(k),
               test_r2_uniform=np.empty(k))
    test_rss = np.zeros((k, t))
    metric_vals = np.full(k, np.nan)
    for ia in _tqdm(range(k), progress, desc=desc, total=k):
        a = alphas[ia]
        d = 1.0 / (s + a)
        rss = np.zeros(t)
        if primal:
            rss[act] = yss - (2.0 * d - d * d * s) @ Z2
        else:
            rss[act] = ((a * d) ** 2) @ Z2
        rss = np.clip(rss, 0.0, None)
        out["train_r2"][ia], out["train_r2_uniform"][ia] = _r2(rss, train_tss)
        W = (d[:, None] * Z).astype(np.float32)
        vals = []
        for rows in _chunks(m_test):
            pred = np.broadcast_to(ym, (rows.stop - rows.start, t)).copy()
            pred[:, act] += A[rows] @ W
            test_rss[ia] += ((Y_test[rows].astype(np.float64) - pred) ** 2).sum(axis=0)
            if metric is not None:
                vals.append(metric(rows, pred))
        out["test_r2"][ia], out["test_r2_uniform"][ia] = _r2(test_rss[ia], test_tss)
        if metric is not None and vals:
            v = np.concatenate(vals)
            metric_vals[ia] = float(np.nanmean(v)) if np.any(np.isfinite(v)) else np.nan
    metrics = {metric_name: metric_vals} if metric is not None else {}
    return SweepResult(alphas=alphas, test_rss=test_rss, test_tss=test_tss, test_ss=test_ss, metrics=metrics,
                       solver="primal" if primal else "dual", seconds=time.perf_counter() - t0, **out)


# --------------------------------------------------------------------------------- the pipeline
def make_pipeline(n_controls: int, alpha: float, add_constant: bool = False, occupancy_threshold: float = 0.0,
                  dtype=np.float32):
    """``Pipeline([("features", OccupancyControlFeatures), ("ridge", Ridge(alpha))])``."""
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import Pipeline

    return Pipeline([("features", OccupancyControlFeatures(n_controls=n_controls,
                                                           occupancy_threshold=occupancy_threshold,
                                                           add_constant=add_constant, dtype=dtype)),
                     ("ridge", Ridge(alpha=alpha))])


def _predict_chunked(pipe, X: np.ndarray) -> np.ndarray:
    first = pipe.predict(X[:1])
    out = np.empty((X.shape[0],) + first.shape[1:], dtype=np.float64)
    for rows in _chunks(X.shape[0]):
        out[rows] = pipe.predict(X[rows])
    return out


def truncate_coefficients(coef: np.ndarray, intercept: np.ndarray, x_mean: np.ndarray, X_test: np.ndarray,
                          Y_test: np.ndarray, target_r2: float, tol: float = 0.005, seed: int = 0,
                          rank_bound: int | None = None, max_rank: int | None = None) -> dict[str, Any] | None:
    """Smallest-rank truncated SVD of ``coef`` (t, p) whose test R^2 >= ``target_r2 - tol``.

    The leading singular triplets come from sklearn's ``randomized_svd`` (k = 64, doubled while
    no rank up to k passes), which is much faster than a full LAPACK SVD of a 9000 x 3000 matrix
    (minutes on two cores).
    Ranks are tried on a geometric ladder, then bisected between the last failing and the first
    passing rung.

    Args:
        coef: (t, p) float32 full coefficients; intercept: (t,) full intercept.
        x_mean: (p,) training feature mean (the truncated intercept keeps the mean prediction).
        X_test: (m, p) test features; Y_test: (m, t) test targets.
        rank_bound: known upper bound of rank(coef) (a ridge fit on n samples has rank < n).
        max_rank: cap on the rank (e.g. to keep a compact file small); when the tolerance is not
            reached within the cap, the capped rank is returned with ``within_tol=False``.

    Returns a dict with ``left`` (t, r) = U_r S_r, ``right`` (r, p) = V_r^T (float32),
    ``intercept`` (t,), ``rank``, ``test_r2``, ``tried`` {rank: test R^2}, or None when no rank
    below the break-even rank t p / (t + p) reaches the target.
    """
    from sklearn.utils.extmath import randomized_svd

    t, p = coef.shape
    rows = np.flatnonzero(np.any(coef != 0, axis=1))
    cols = np.flatnonzero(np.any(coef != 0, axis=0))
    if rows.size == 0 or cols.size == 0:
        return None
    Bs = np.asarray(coef[np.ix_(rows, cols)], dtype=np.float32)
    y_mean = intercept + coef.astype(np.float64) @ x_mean
    r_max = min(rows.size, cols.size, int(t * p / (t + p)), rank_bound or t)
    capped = max_rank is not None and max_rank < r_max
    if capped:
        r_max = max(1, int(max_rank))
    if r_max < 1:
        return None
    yt = Y_test.astype(np.float64)
    tss = ((yt - yt.mean(axis=0)) ** 2).sum(axis=0)
    Xc = (X_test[:, cols].astype(np.float64) - x_mean[cols]).astype(np.float32)
    tried: dict[int, float] = {}
    goal = target_r2 - tol
    k = min(64, r_max)
    while True:
        U, S, Vt = randomized_svd(Bs, n_components=k, n_oversamples=max(10, k // 4), n_iter=4,
                                  random_state=seed)
        M = Xc @ Vt.T.astype(np.float32)                      # (m, k)
        US = (U * S).astype(np.float32)                        # (t', k)
        tried.clear()

        def score(r: int) -> float:
            if r not in tried:
                pred = np.broadcast_to(y_mean, yt.shape).copy()
                pred[:, rows] += M[:, :r] @ US[:, :r].T
                tried[r] = _r2(((yt - pred) ** 2).sum(axis=0), tss)[0]
            return tried[r]

        cands = sorted({int(round(x)) for x in np.geomspace(1, k, num=max(2, int(2 * np.log2(max(k, 2))) + 1))}
                       | {k})
        lo, hi = 0, None
        for r in cands:
            if score(r) >= goal:
                hi = r
                break
            lo = r
        if hi is not None or k >= r_max:
            break
        k = min(2 * k, r_max)
    within = hi is not None
    if hi is None:
        if not capped:
            return None
        hi = lo = r_max
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if score(mid) >= goal:
            hi = mid
        else:
            lo = mid
    r = hi
    left = np.zeros((t, r), np.float32)
    left[rows] = US[:, :r]
    right = np.zeros((r, p), np.float32)
    right[:, cols] = Vt[:r]
    lr_intercept = y_mean - left.astype(np.float64) @ (right.astype(np.float64) @ x_mean)
    return dict(left=left, right=right, intercept=lr_intercept, rank=r, test_r2=score(r), within_tol=within,
                tried={int(a): float(b) for a, b in sorted(tried.items())})


# --------------------------------------------------------------------------------- the samples
@dataclass
class ArraySamples:
    """In-memory samples with the fields of ``granrom.core.dataset.SampleSet`` (see contracts).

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


def dataset_hash(samples) -> str:
    """sha256 over the arrays (P, U, J, F, run, t) and the grid: identifies the training data."""
    h = hashlib.sha256()
    h.update(samples.grid.to_json().encode())
    for name in ("P", "U", "J", "F", "run", "t"):
        a = getattr(samples, name, None)
        if a is None:
            continue
        a = np.ascontiguousarray(a)
        h.update(f"{name}{a.dtype.str}{a.shape}".encode())
        if a.size:
            h.update(memoryview(a.reshape(-1)).cast("B"))
    return h.hexdigest()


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
                progress: bool = True,
                extra_provenance: dict | None = None) -> TrainResult:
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
        extra_provenance: merged into the model's provenance.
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
                                     add_constant=add_constant).fit(X_all[tr])
    Xf_tr = feats.transform(X_all[tr])
    Xf_te = feats.transform(X_all[te])
    Y_all = np.asarray(samples.U, dtype=np.float32).reshape(n, 3 * nv)
    Y_tr, Y_te = Y_all[tr], Y_all[te]
    occ_te = occupancy(np.asarray(samples.P)[te], occupancy_threshold)
    occ_tr_counts = occupancy(np.asarray(samples.P)[tr], occupancy_threshold).sum(axis=1)
    timings["features_s"] = time.perf_counter() - t1

    def ev_metric(rows: slice, pred: np.ndarray) -> np.ndarray:
        return velocity_errors(Y_te[rows], pred, occ_te[rows], v0)

    vs = ridge_sweep(Xf_tr, Y_tr, Xf_te, Y_te, alphas, metric=ev_metric, metric_name="test_velocity_error",
                     progress=progress, desc="velocity sweep")
    timings["velocity_sweep_s"] = vs.seconds

    t1 = time.perf_counter()
    alpha_v = vs.best_alpha
    vpipe = make_pipeline(nj, alpha_v, add_constant, occupancy_threshold).fit(X_all[tr], Y_tr)
    ridge = vpipe.named_steps["ridge"]
    coef = np.asarray(ridge.coef_, dtype=np.float32).reshape(3 * nv, feats.n_features_out_)
    intercept = np.asarray(ridge.intercept_, dtype=np.float64).reshape(3 * nv)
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
    if abs(v_scores["test_r2"] - vs.test_r2[vs.best_index]) > 1e-3:
        notes.append(f"sklearn refit test R^2 {v_scores['test_r2']:.5f} differs from the sweep's "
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
        fs = ridge_sweep(Xf_tr, F_tr, Xf_te, F_te, alphas, progress=progress, desc="force sweep")
        timings["force_sweep_s"] = fs.seconds
        alpha_f = fs.best_alpha
        fpipe = make_pipeline(nj, alpha_f, add_constant, occupancy_threshold).fit(X_all[tr], F_tr)
        fr = fpipe.named_steps["ridge"]
        fcoef = np.asarray(fr.coef_, dtype=np.float32).reshape(F_tr.shape[1], feats.n_features_out_)
        fint = np.asarray(fr.intercept_, dtype=np.float64).reshape(F_tr.shape[1])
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
                     force_units=list(samples.force_units) if has_force else [], provenance=prov)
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


# --------------------------------------------------------------------------- synthetic (tests/demos)
_SCENES = {
    # scene: (control names, units, ranges, force names, units)
    "pile": (["outlet_velocity"], ["m/s"], [(0.0, 0.5)], [], []),
    "blade": (["blade_velocity"], ["m/s"], [(0.0, 1.5)], ["fx", "fy", "fz"], ["N", "N", "N"]),
}


def scene_grid(scene: str, size: str = "small") -> GridSpec:
    """A grid for synthetic models: ``size="full"`` is the paper's (pile 40x3x25, blade 8x5x8),
    ``"small"`` a coarse one over the same box (pile 8x1x5, blade 4x2x4)."""
    if size not in ("small", "full"):
        raise ValueError(f"size must be 'small' or 'full', got {size!r}")
    if scene == "pile":
        shape = (40, 3, 25) if size == "full" else (8, 1, 5)
        return GridSpec(origin=(-12.0, -0.95, 0.0), extent=(24.0, 1.9, 15.0), shape=shape)
    if scene == "blade":
        shape = (8, 5, 8) if size == "full" else (4, 2, 4)
        return GridSpec(origin=(0.0, -1.25, -0.2), extent=(1.0, 2.5, 1.0), shape=shape, frame="body:blade")
    raise ValueError(f"synthetic data knows scenes {sorted(_SCENES)}, got {scene!r}")


def make_synthetic_samples(scene: str = "pile", grid: GridSpec | None = None, n_runs: int = 10,
                           samples_per_run: int = 12, seed: int = 0, noise: float = 0.01,
                           true_rank: int = 4) -> ArraySamples:
    """A small SampleSet-like dataset with a known structure, FOR TESTS AND DEMOS ONLY.

    Each run has a random surface profile that sinks over time (pile: faster with a larger
    outlet velocity); voxels under the surface are occupied (density 1500 kg/m^3). Velocities
    (m/s) are ``H * (D x + 0.3 B_true x)`` with x = vec[H J'^T], a random voxel-local ``D``, a
    random rank-``true_rank`` ``B_true`` and Gaussian noise of std ``noise`` (times the largest
    control), so the ridge model fits them well; forces (blade) are linear in the same features with a
    constant (the blade's weight). Controls are constant per run, uniform in the scene's range.
    """
    if scene not in _SCENES:
        raise ValueError(f"synthetic data knows scenes {sorted(_SCENES)}, got {scene!r}")
    if n_runs < 2 or samples_per_run < 1:
        raise ValueError("need n_runs >= 2 and samples_per_run >= 1")
    names, units, ranges, fnames, funits = _SCENES[scene]
    grid = grid or scene_grid(scene)
    rng = np.random.default_rng(seed)
    nv, nj = grid.n_voxels, len(names)
    c = grid.centres(np.zeros(3) if grid.body else None)
    lo = np.asarray(grid.world_origin(np.zeros(3) if grid.body else None))
    ext = np.asarray(grid.extent)
    xr = (c[:, 0] - lo[0]) / ext[0]
    zr = (c[:, 2] - lo[2]) / ext[2]
    const = 1.0 if fnames else 0.0  # the truth uses the constant entry only where the model has it
    nc = nj + 1
    p = nv * nc
    g = rng.normal(size=(nv, 3, nc)) * 0.5 / np.asarray([b for _, b in ranges] + [1.0])
    Bl = rng.normal(size=(3 * nv, true_rank)) / np.sqrt(true_rank)
    Br = rng.normal(size=(true_rank, p)) / np.sqrt(p / 4)
    Bf = rng.normal(size=(len(fnames), p)) * 50.0
    n = n_runs * samples_per_run
    P = np.zeros((n, nv), np.float32)
    U = np.zeros((n, nv, 3), np.float32)
    J = np.zeros((n, nj), np.float32)
    F = np.zeros((n, len(fnames)), np.float32)
    run = np.repeat(np.arange(n_runs, dtype=np.int32), samples_per_run)
    tt = np.tile(np.arange(samples_per_run, dtype=np.float32), n_runs)
    for r in range(n_runs):
        j = np.array([rng.uniform(a, b) for a, b in ranges])
        h0 = rng.uniform(0.5, 0.9)
        amp, ph = rng.uniform(0.0, 0.25), rng.uniform(0, 2 * np.pi)
        for s in range(samples_per_run):
            i = r * samples_per_run + s
            h = h0 + amp * np.cos(2 * np.pi * xr + ph) - 0.4 * s / samples_per_run * (0.3 + j[0] / ranges[0][1])
            H = zr < h
            P[i] = np.where(H, 1500.0 + rng.normal(0, 50.0, nv), 0.0)
            xm = H[:, None] * np.append(j, const)[None, :]                  # (nv, nc)
            x = xm.reshape(-1)
            u = (np.einsum("ick,ik->ic", g, xm) + 0.3 * (Bl @ (Br @ x)).reshape(nv, 3)) * H[:, None]
            U[i] = u + noise * ranges[0][1] * rng.normal(size=(nv, 3)) * H[:, None]
            J[i] = j
            if fnames:
                F[i] = Bf @ x + np.array([0.0, 0.0, -2000.0])[: len(fnames)] + rng.normal(0, 5.0, len(fnames))
    T = np.where(P > 0, 1e-4, 0.0).astype(np.float32)
    attrs = {"synthetic": True, "seed": seed, "scene": scene, "scale": 1.0,
             "scene_spec": json.dumps({"scene": scene, "synthetic": True})}
    return ArraySamples(grid=grid, control_names=list(names), control_units=list(units),
                        force_names=list(fnames), force_units=list(funits), P=P, U=U, T=T, J=J, F=F,
                        run=run, t=tt, attrs=attrs)


def train_synthetic_model(path: str | Path, scene: str = "pile", grid: GridSpec | None = None, seed: int = 0,
                          n_runs: int = 10, samples_per_run: int = 12, alphas: Sequence[float] = (1e-2, 1e-1, 1.0, 10.0),
                          form: str = "both", progress: bool = False) -> Path:
    """Train and save a small valid model file on synthetic data, FOR TESTS AND DEMOS ONLY.

    ``scene`` is "pile" (control outlet_velocity) or "blade" (blade_velocity; with a force
    head fx, fy, fz and the constant entry). Takes well under a second on the default small
    grids (:func:`scene_grid`). The provenance says ``synthetic``.
    """
    samples = make_synthetic_samples(scene, grid=grid, n_runs=n_runs, samples_per_run=samples_per_run, seed=seed)
    res = train_model(samples, scene, alphas=alphas, seed=seed, form=form, progress=progress,
                      extra_provenance={"synthetic": "true: granrom.core.rom.train.train_synthetic_model"})
    return save_model(path, res.model)
