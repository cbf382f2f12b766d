"""Runtime predictor of the ridge model: U = b0 + B vec[H(P) J'^T] (paper eq. 19), no sklearn.

The features are binary in the occupancy, so only occupied voxels contribute: for the occupied
voxel set O,

    y = b0 + sum_{i in O} sum_k J'_k B[:, i nj' + k]

which reads |O| * nj' columns of B (stored transposed, so each is a contiguous row) instead
of the whole matrix. With the truncated low-rank form B ~ L R (L (t, r), R (r, p)) the cost
drops to |O| nj' r + t r multiply-adds:

    z = sum_{i in O} sum_k J'_k R[:, i nj' + k]     (r,)
    y = b0_r + L z                                   (t,)

Kernels are numba ``nogil`` functions (callable from the service loop thread without the GIL);
with ``NUMBA_DISABLE_JIT=1`` an equivalent numpy path is used. Outputs are float64.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from granrom.core.jitflags import JIT
from granrom.core.rom.modelfile import RomModel

__all__ = ["Prediction", "Predictor"]


# ------------------------------------------------------------------------------------- kernels
@numba.njit(**JIT)
def gather_full(coef_t: np.ndarray, intercept: np.ndarray, voxels: np.ndarray, jp: np.ndarray,
                out: np.ndarray) -> None:
    """out (t,) = intercept (t,) + sum over voxels (m,) and k of jp[k] * coef_t[v * nc + k, :].

    coef_t: (p, t) float32, the transposed coefficient matrix; jp: (nc,) float64.
    """
    nc = jp.shape[0]
    t = out.shape[0]
    for j in range(t):
        out[j] = intercept[j]
    for a in range(voxels.shape[0]):
        base = voxels[a] * nc
        for k in range(nc):
            w = jp[k]
            if w == 0.0:
                continue
            row = coef_t[base + k]
            for j in range(t):
                out[j] += w * row[j]


@numba.njit(**JIT)
def gather_lowrank(right_t: np.ndarray, left: np.ndarray, intercept: np.ndarray, voxels: np.ndarray,
                   jp: np.ndarray, z: np.ndarray, out: np.ndarray) -> None:
    """out (t,) = intercept + left (t, r) @ z, z (r,) = sum_{v, k} jp[k] * right_t[v * nc + k, :].

    right_t: (p, r) float32; left: (t, r) float32; z: (r,) float64 scratch.
    """
    nc = jp.shape[0]
    r = z.shape[0]
    for q in range(r):
        z[q] = 0.0
    for a in range(voxels.shape[0]):
        base = voxels[a] * nc
        for k in range(nc):
            w = jp[k]
            if w == 0.0:
                continue
            row = right_t[base + k]
            for q in range(r):
                z[q] += w * row[q]
    for j in range(out.shape[0]):
        s = intercept[j]
        lj = left[j]
        for q in range(r):
            s += lj[q] * z[q]
        out[j] = s


def _gather_full_numpy(coef_t, intercept, voxels, jp, out):
    nc = jp.shape[0]
    rows = (voxels[:, None] * nc + np.arange(nc)[None, :]).reshape(-1)
    w = np.tile(jp, voxels.shape[0])
    out[:] = intercept + w @ coef_t[rows].astype(np.float64) if rows.size else intercept


def _gather_lowrank_numpy(right_t, left, intercept, voxels, jp, z, out):
    nc = jp.shape[0]
    rows = (voxels[:, None] * nc + np.arange(nc)[None, :]).reshape(-1)
    w = np.tile(jp, voxels.shape[0])
    z[:] = w @ right_t[rows].astype(np.float64) if rows.size else 0.0
    out[:] = intercept + left.astype(np.float64) @ z


# ---------------------------------------------------------------------------------- orchestration
@dataclass(frozen=True)
class Prediction:
    """One prediction.

    Attributes:
        velocity: (nv, 3) float64 voxel velocity field, m/s, world frame.
        force: (nf,) float64 reaction force components in the model's force units, or None.
        extrapolating: True when a control is outside the training envelope or a voxel that was
            never occupied in training is occupied now.
        outside_controls: names of the controls outside [control_min, control_max].
        unseen_voxels: number of occupied voxels that were never occupied in training.
    """

    velocity: np.ndarray
    force: np.ndarray | None
    extrapolating: bool
    outside_controls: tuple[str, ...] = ()
    unseen_voxels: int = 0


class _Head:
    """Arrays of one head laid out for the kernels."""

    def __init__(self, head, form: str) -> None:
        self.form = form
        if form == "full":
            self.coef_t = np.ascontiguousarray(np.asarray(head.coef, dtype=np.float32).T)
            self.intercept = np.ascontiguousarray(head.intercept, dtype=np.float64)
        else:
            self.right_t = np.ascontiguousarray(np.asarray(head.lowrank_right, dtype=np.float32).T)
            self.left = np.ascontiguousarray(head.lowrank_left, dtype=np.float32)
            self.intercept = np.ascontiguousarray(head.lowrank_intercept, dtype=np.float64)
        self.t = int(self.intercept.shape[0])

    def __call__(self, voxels: np.ndarray, jp: np.ndarray) -> np.ndarray:
        out = np.empty(self.t, dtype=np.float64)
        jit_off = numba.config.DISABLE_JIT
        if self.form == "full":
            (_gather_full_numpy if jit_off else gather_full)(self.coef_t, self.intercept, voxels, jp, out)
        else:
            z = np.empty(self.left.shape[1], dtype=np.float64)
            (_gather_lowrank_numpy if jit_off else gather_lowrank)(self.right_t, self.left, self.intercept,
                                                                   voxels, jp, z, out)
        return out


class Predictor:
    """Predicts the voxel velocity field (and force) of a loaded :class:`RomModel`.

    Args:
        model: from :func:`granrom.core.rom.modelfile.load_model`.
        form: ``"auto"`` (the low-rank form when the file has one, else full), ``"full"`` (exactly
            the exported sklearn pipeline, to float32 rounding) or ``"lowrank"``.

    The force head always uses its full coefficients (nf is small). Instances are immutable after
    construction and safe to call from several threads.
    """

    def __init__(self, model: RomModel, form: str = "auto") -> None:
        if form not in ("auto", "full", "lowrank"):
            raise ValueError(f"form must be 'auto', 'full' or 'lowrank', got {form!r}")
        v = model.velocity
        if form == "auto":
            form = "lowrank" if v.lowrank_left is not None else "full"
        if form == "lowrank" and v.lowrank_left is None:
            raise ValueError("the model has no low-rank velocity coefficients (form='lowrank')")
        if form == "full" and v.coef is None:
            raise ValueError("the model file is compact (low-rank only); form='full' is not available")
        self.model = model
        self.form = form
        self.grid = model.grid
        self.n_voxels = model.n_voxels
        self.control_names = tuple(model.control_names)
        self._nc = model.n_columns_per_voxel
        self._velocity = _Head(v, form)
        f = model.force
        self._force = None
        if f is not None:
            self._force = _Head(f, "full" if f.coef is not None else "lowrank")
        self._cmin = np.asarray(model.envelope.control_min, dtype=np.float64)
        self._cmax = np.asarray(model.envelope.control_max, dtype=np.float64)
        self._unseen = np.asarray(model.envelope.occupancy_frequency) <= 0.0
        self._threshold = float(model.occupancy_threshold)

    @property
    def has_force(self) -> bool:
        return self._force is not None

    @property
    def rank(self) -> int | None:
        """Rank of the velocity coefficients used (None for the full form)."""
        return self.model.velocity.rank if self.form == "lowrank" else None

    def _controls(self, controls) -> np.ndarray:
        if isinstance(controls, dict):
            missing = [n for n in self.control_names if n not in controls]
            if missing:
                raise ValueError(f"controls missing {missing}; the model needs {list(self.control_names)}")
            controls = [controls[n] for n in self.control_names]
        c = np.asarray(controls, dtype=np.float64).reshape(-1)
        if c.shape[0] != len(self.control_names):
            raise ValueError(f"expected {len(self.control_names)} controls {list(self.control_names)}, "
                             f"got {c.shape[0]}")
        if not np.all(np.isfinite(c)):
            raise ValueError(f"controls must be finite, got {c.tolist()}")
        return c

    def predict(self, occupancy: np.ndarray, controls) -> Prediction:
        """Predict from ``occupancy`` (nv,) bool and ``controls`` (nj,) (or a name -> value dict).

        Raises ValueError for a wrong shape or non-finite controls.
        """
        occ = np.asarray(occupancy)
        if occ.shape != (self.n_voxels,):
            occ = occ.reshape(-1) if occ.size == self.n_voxels else occ
            if occ.shape != (self.n_voxels,):
                raise ValueError(f"occupancy must have shape ({self.n_voxels},), got {np.shape(occupancy)}")
        if occ.dtype != np.bool_:
            occ = occ != 0
        c = self._controls(controls)
        voxels = np.flatnonzero(occ).astype(np.int64)
        jp = np.empty(self._nc, dtype=np.float64)
        jp[:c.shape[0]] = c
        if self._nc > c.shape[0]:
            jp[-1] = 1.0
        vel = self._velocity(voxels, jp).reshape(self.n_voxels, 3)
        force = self._force(voxels, jp) if self._force is not None else None
        outside = tuple(n for n, x, lo, hi in zip(self.control_names, c, self._cmin, self._cmax)
                        if x < lo or x > hi)
        unseen = int(np.count_nonzero(self._unseen[voxels])) if voxels.size else 0
        return Prediction(velocity=vel, force=force, extrapolating=bool(outside) or unseen > 0,
                          outside_controls=outside, unseen_voxels=unseen)

    def predict_density(self, P: np.ndarray, controls) -> Prediction:
        """As :meth:`predict`, from a mass density field ``P`` (nv,) kg/m^3 (occupied: P > threshold)."""
        return self.predict(np.asarray(P).reshape(-1) > self._threshold, controls)

    def warmup(self) -> None:
        """Compile the kernels (call before a real-time loop starts)."""
        mid = np.where(np.isfinite(self._cmin + self._cmax), 0.5 * (self._cmin + self._cmax), 0.0)
        occ = np.zeros(self.n_voxels, dtype=bool)
        occ[: max(1, self.n_voxels // 2)] = True
        self.predict(occ, mid)

    def flops_per_predict(self, n_occupied: int) -> int:
        """Multiply-adds x 2 for one prediction with ``n_occupied`` voxels (for benchmarks)."""
        t = 3 * self.n_voxels
        if self.form == "full":
            return int(2 * n_occupied * self._nc * t)
        r = self.rank or 0
        return int(2 * (n_occupied * self._nc * r + t * r))
