"""Runtime predictor of the ridge model: U = b0 + B vec[H(P) J'^T] (paper eq. 19), no sklearn.

The features are binary in the occupancy, so only occupied voxels contribute. Writing the
coefficient columns of voxel i and control entry k as B_ik (t,), and O for the occupied set,

    y = b0 + sum_k J'_k S_k,     S_k = sum_{i in O} B_ik          (S: (nj', t))

S depends on the occupancy only. The predictor keeps S from its previous call and updates it
with the columns of the voxels whose occupancy flipped (+B_ik for newly occupied, -B_ik for
emptied voxels); in a time-stepping loop only a few voxels flip per step, so a prediction costs
|flipped| nj' t + nj' t multiply-adds instead of |O| nj' t. S is rebuilt from scratch when more
voxels flipped than are occupied, and every ``refresh_every`` incremental updates (float64
accumulation; the drift is far below float32 rounding).

With the truncated low-rank form B ~ L R (L (t, r), R (r, p)) the same is done in the r-space:
S_k = sum_{i in O} R_ik (r,), z = sum_k J'_k S_k, y = b0_r + L z (t r multiply-adds, which
dominate a steady-state low-rank prediction).

With fill features (model ``fill_density`` > 0, :mod:`granrom.core.rom.features`) the
coefficients have a second block of nv "voxels" whose weights are the fill fractions phi_i in
[0, 1] instead of 0/1: S_k = sum_{i in O} B_ik + sum_i phi_i B_(nv+i)k. The same update serves
both blocks with weights (the change of phi, +-1 for a flip); phi changes at most voxels between
calls, so such a prediction costs about a cold one.

Kernels are numba ``nogil`` functions (callable from the service loop thread without the GIL);
with ``NUMBA_DISABLE_JIT=1`` an equivalent numpy path is used. Outputs are float64.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numba
import numpy as np

from granrom.core.rom.kernels.predict import (accumulate_columns, accumulate_numpy, combine_full, combine_full_numpy,
                                              combine_lowrank, combine_lowrank_numpy)
from granrom.core.rom.fill import fill_fraction
from granrom.core.rom.modelfile import RomModel

__all__ = ["Prediction", "Predictor"]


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
    """One head's arrays laid out for the kernels, and its occupancy sums S (nc, w)."""

    def __init__(self, head, form: str, nc: int) -> None:
        self.form = form
        if form == "full":
            self.basis_t = np.ascontiguousarray(np.asarray(head.coef, dtype=np.float32).T)
            self.intercept = np.ascontiguousarray(head.intercept, dtype=np.float64)
            self.left = None
        else:
            self.basis_t = np.ascontiguousarray(np.asarray(head.lowrank_right, dtype=np.float32).T)
            self.left = np.ascontiguousarray(np.asarray(head.lowrank_left, dtype=np.float32).T)  # (r, t)
            self.intercept = np.ascontiguousarray(head.lowrank_intercept, dtype=np.float64)
        self.t = int(self.intercept.shape[0])
        self.S = np.zeros((nc, self.basis_t.shape[1]), dtype=np.float64)
        self.z = np.zeros(self.basis_t.shape[1], dtype=np.float64)

    def update(self, voxels: np.ndarray, signs: np.ndarray) -> None:
        (accumulate_numpy if numba.config.DISABLE_JIT else accumulate_columns)(self.basis_t, voxels, signs, self.S)

    def output(self, jp: np.ndarray) -> np.ndarray:
        out = np.empty(self.t, dtype=np.float64)
        jit_off = numba.config.DISABLE_JIT
        if self.left is None:
            (combine_full_numpy if jit_off else combine_full)(self.S, jp, self.intercept, out)
        else:
            (combine_lowrank_numpy if jit_off else combine_lowrank)(self.S, jp, self.left, self.intercept,
                                                                     self.z, out)
        return out


class Predictor:
    """Predicts the voxel velocity field (and force) of a loaded :class:`RomModel`.

    Args:
        model: from :func:`granrom.core.rom.modelfile.load_model`.
        form: ``"auto"`` (full coefficients when the file has them, else the low-rank form),
            ``"full"`` (the exported sklearn pipeline, to float32 rounding of the coefficients)
            or ``"lowrank"`` (the truncated SVD stored in the file).
        incremental: update the cached occupancy sums with the voxels that flipped since the
            previous call (exact; see the module docstring). False: rebuild them every call.
        refresh_every: rebuild from scratch after this many incremental updates.

    The force head always uses its full coefficients (nf is small). Calls are serialised by a
    lock, so one instance may be shared between threads (one per thread is faster).
    """

    def __init__(self, model: RomModel, form: str = "auto", incremental: bool = True,
                 refresh_every: int = 1000) -> None:
        if form not in ("auto", "full", "lowrank"):
            raise ValueError(f"form must be 'auto', 'full' or 'lowrank', got {form!r}")
        v = model.velocity
        if form == "auto":
            form = "full" if v.coef is not None else "lowrank"
        if form == "lowrank" and v.lowrank_left is None:
            raise ValueError("the model has no low-rank velocity coefficients (form='lowrank')")
        if form == "full" and v.coef is None:
            raise ValueError("the model file is compact (low-rank only); form='full' is not available")
        self.model = model
        self.form = form
        self.grid = model.grid
        self.n_voxels = model.n_voxels
        self.control_names = tuple(model.control_names)
        self.incremental = bool(incremental)
        self.refresh_every = int(refresh_every)
        self._nc = model.n_columns_per_voxel
        self._heads = [_Head(v, form, self._nc)]
        f = model.force
        self._has_force = f is not None
        if f is not None:
            self._heads.append(_Head(f, "full" if f.coef is not None else "lowrank", self._nc))
        self._cmin = np.asarray(model.envelope.control_min, dtype=np.float64)
        self._cmax = np.asarray(model.envelope.control_max, dtype=np.float64)
        self._unseen = np.asarray(model.envelope.occupancy_frequency) <= 0.0
        self._threshold = float(model.occupancy_threshold)
        self._fill_density = float(getattr(model, "fill_density", 0.0) or 0.0)
        self._lock = threading.Lock()
        self._last: np.ndarray | None = None
        self._updates = 0
        self.stats = {"cold": 0, "incremental": 0, "flipped": 0}
        self.extrapolation = {"predictions": 0, "extrapolating": 0, "outside_controls": 0, "unseen_voxels": 0}
        """Counts of :meth:`predict` calls: all, extrapolating, with a control outside the
        envelope, with an occupied voxel never occupied in training (reset by the caller)."""

    @property
    def has_force(self) -> bool:
        return self._has_force

    @property
    def needs_fill(self) -> bool:
        """True when the model has fill features: :meth:`predict` then needs ``fill``."""
        return self._fill_density > 0

    def fill_of(self, P: np.ndarray) -> np.ndarray | None:
        """The fill fractions (nv,) of a mass density ``P`` (nv,) kg/m^3, or None without fill features."""
        if not self.needs_fill:
            return None
        return fill_fraction(np.asarray(P).reshape(-1), self._fill_density, self._threshold)

    def reset(self) -> None:
        """Forget the cached occupancy (the next call rebuilds the sums)."""
        with self._lock:
            self._last = None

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

    def _weights(self, occ: np.ndarray, fill) -> np.ndarray:
        """Per-"voxel" weights of the sums: occupancy (nv,), then the fill fractions (nv,)."""
        if not self.needs_fill:
            return occ.astype(np.float64)
        if fill is None:
            raise ValueError("this model has fill features: predict needs fill (nv,) fractions in [0, 1] "
                             "(Predictor.fill_of(P) or predict_density(P, controls))")
        phi = np.asarray(fill, dtype=np.float64).reshape(-1)
        if phi.shape != (self.n_voxels,):
            raise ValueError(f"fill must have shape ({self.n_voxels},), got {np.shape(fill)}")
        if not np.all(np.isfinite(phi)):
            raise ValueError("fill fractions must be finite")
        return np.concatenate([occ.astype(np.float64), np.where(occ, np.clip(phi, 0.0, 1.0), 0.0)])

    def predict(self, occupancy: np.ndarray, controls, fill: np.ndarray | None = None) -> Prediction:
        """Predict from ``occupancy`` (nv,) bool and ``controls`` (nj,) (or a name -> value dict);
        ``fill`` (nv,) the fill fractions in [0, 1] (required by a model with fill features,
        ignored otherwise; clipped to [0, 1] and 0 where unoccupied).

        Raises ValueError for a wrong shape, non-finite controls or a missing fill.
        """
        occ = np.asarray(occupancy)
        if occ.shape != (self.n_voxels,):
            occ = occ.reshape(-1) if occ.size == self.n_voxels else occ
            if occ.shape != (self.n_voxels,):
                raise ValueError(f"occupancy must have shape ({self.n_voxels},), got {np.shape(occupancy)}")
        if occ.dtype != np.bool_:
            occ = occ != 0
        w = self._weights(occ, fill)
        c = self._controls(controls)
        jp = np.empty(self._nc, dtype=np.float64)
        jp[:c.shape[0]] = c
        if self._nc > c.shape[0]:
            jp[-1] = 1.0
        with self._lock:
            last = self._last
            changed = None
            if self.incremental and last is not None and self._updates < self.refresh_every:
                changed = np.flatnonzero(w != last)
                if changed.size >= np.count_nonzero(w):
                    changed = None
            if changed is None:  # rebuild from the occupied voxels
                voxels = np.flatnonzero(w).astype(np.int64)
                signs = w[voxels]
                for h in self._heads:
                    h.S[:] = 0.0
                self._updates = 0
                self.stats["cold"] += 1
            else:
                voxels = changed.astype(np.int64)
                signs = w[changed] - last[changed]  # +-1 for a flip, the change of phi for a fill
                self._updates += 1
                self.stats["incremental"] += 1
                self.stats["flipped"] += int(voxels.size)
            outs = []
            for h in self._heads:
                if voxels.size:
                    h.update(voxels, signs)
                outs.append(h.output(jp))
            self._last = w
        vel = outs[0].reshape(self.n_voxels, 3)
        force = outs[1] if self._has_force else None
        occupied = np.flatnonzero(occ)
        outside = tuple(n for n, x, lo, hi in zip(self.control_names, c, self._cmin, self._cmax)
                        if x < lo or x > hi)
        unseen = int(np.count_nonzero(self._unseen[occupied])) if occupied.size else 0
        ex = self.extrapolation
        ex["predictions"] += 1
        ex["extrapolating"] += int(bool(outside) or unseen > 0)
        ex["outside_controls"] += int(bool(outside))
        ex["unseen_voxels"] += int(unseen > 0)
        return Prediction(velocity=vel, force=force, extrapolating=bool(outside) or unseen > 0,
                          outside_controls=outside, unseen_voxels=unseen)

    def predict_density(self, P: np.ndarray, controls) -> Prediction:
        """As :meth:`predict`, from a mass density field ``P`` (nv,) kg/m^3 (occupied: P > threshold;
        the fill fractions, for a model with fill features, from P too)."""
        P = np.asarray(P).reshape(-1)
        return self.predict(P > self._threshold, controls, fill=self.fill_of(P))

    def warmup(self) -> None:
        """Compile the kernels and run both paths (call before a real-time loop starts)."""
        mid = np.where(np.isfinite(self._cmin + self._cmax), 0.5 * (self._cmin + self._cmax), 0.0)
        occ = np.zeros(self.n_voxels, dtype=bool)
        occ[: max(1, self.n_voxels // 2)] = True
        fill = np.full(self.n_voxels, 0.5) if self.needs_fill else None
        self.predict(occ, mid, fill=fill)
        occ[0] = False
        self.predict(occ, mid, fill=fill)
        self.reset()
        for k in self.extrapolation:
            self.extrapolation[k] = 0

    def flops_per_predict(self, n_voxels_summed: int) -> int:
        """Floating-point operations of one velocity prediction that sums ``n_voxels_summed``
        voxels' columns (all occupied voxels when cold, the flipped ones when incremental)."""
        t = 3 * self.n_voxels
        if self.form == "full":
            return int(2 * (n_voxels_summed + 1) * self._nc * t)
        r = self.rank or 0
        return int(2 * ((n_voxels_summed + 1) * self._nc * r + t * r))
