"""The ridge penalty sweep, the training pipeline and the truncated SVD of the coefficients.

:func:`ridge_sweep` gives the exact ridge solutions for every alpha from one eigendecomposition
of the centred Gram matrix (``X^T X`` when n >= p, else ``X X^T``), accumulated over row chunks
in float64; :func:`make_pipeline` is the sklearn pipeline refitted at the chosen alpha;
:func:`truncate_coefficients` the low-rank form. See :mod:`granrom.core.rom.train`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from granrom.core.rom.features import OccupancyControlFeatures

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
                  dtype=np.float32, fill_density: float = 0.0):
    """``Pipeline([("features", OccupancyControlFeatures), ("ridge", Ridge(alpha))])``."""
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import Pipeline

    return Pipeline([("features", OccupancyControlFeatures(n_controls=n_controls,
                                                           occupancy_threshold=occupancy_threshold,
                                                           add_constant=add_constant,
                                                           fill_density=fill_density, dtype=dtype)),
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
