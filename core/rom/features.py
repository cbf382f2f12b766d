"""Regression features of the ridge predictor: x = vec[H(P) J^T] (paper eq. 19).

Input rows are the paper's predictor variable ``[P, J]``: the voxel mass density ``P`` (nv,)
in kg/m^3 followed by the control signal ``J`` (nj,) in the controls' own units. The
transformer maps each row to the occupancy-control outer product

    H_i = 1 if P_i > occupancy_threshold else 0        (Heaviside, i = 0..nv-1)
    J'  = [J_0, ..., J_{nj-1}]  (+ [1.0] if add_constant)
    x[i * nj' + k] = H_i * J'_k                          (C-order flatten of the (nv, nj') matrix)

The layout is voxel-major (feature ``i * nj' + k`` belongs to voxel ``i`` and control ``k``),
a fixed permutation of the column-stacking ``vec``; ridge regression is invariant under a
permutation of its features, and this order keeps one voxel's coefficients contiguous for the
runtime predictor (:mod:`granrom.core.rom.predictor`). The optional constant entry lets a
voxel's occupancy act without any control (e.g. the blade's weight in the force model).

**Fill features** (``fill_density`` rho_f > 0, beyond the paper's eq. 19): a second block of
nv * nj' features follows the first, the voxels' fill fractions times the same controls,

    phi_i = H_i * min(P_i / rho_f, 1)                   (in [0, 1]; 0 where unoccupied)
    x[(nv + i) * nj' + k] = phi_i * J'_k

so a voxel's contribution can depend on how full it is (a surface voxel a tenth full is not a
full one), not only on whether it holds material. The runtime treats the block as nv more
"voxels" whose weights are phi instead of 0/1.
"""
from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from granrom.core.rom.fill import fill_fraction

__all__ = ["OccupancyControlFeatures", "fill_fraction", "occupancy", "stack_inputs"]


def occupancy(P: np.ndarray, threshold: float = 0.0) -> np.ndarray:
    """Voxel occupancy H(P) = P > threshold; ``P`` (..., nv) kg/m^3 -> bool array of the same shape."""
    return np.asarray(P) > threshold


def stack_inputs(P: np.ndarray, J: np.ndarray, dtype=np.float32) -> np.ndarray:
    """The predictor variable ``[P, J]``: P (n, nv) kg/m^3 and J (n, nj) -> (n, nv + nj)."""
    P = np.asarray(P)
    J = np.asarray(J)
    if P.ndim != 2 or J.ndim != 2 or P.shape[0] != J.shape[0]:
        raise ValueError(f"P must be (n, nv) and J (n, nj) with the same n, got {P.shape} and {J.shape}")
    out = np.empty((P.shape[0], P.shape[1] + J.shape[1]), dtype=dtype)
    out[:, :P.shape[1]] = P
    out[:, P.shape[1]:] = J
    return out


class OccupancyControlFeatures(TransformerMixin, BaseEstimator):
    """scikit-learn transformer ``[P, J] (n, nv + nj) -> vec[H(P) J'^T] (n, nv * nj')``.

    Args:
        n_controls: nj, the number of trailing control columns in the input (>= 0).
        occupancy_threshold: a voxel is occupied when its density exceeds this, kg/m^3 (>= 0).
        add_constant: append a constant 1.0 to J (nj' = nj + 1).
        fill_density: rho_f, kg/m^3: > 0 appends the fill-feature block (module doc); 0 = the
            paper's features only.
        dtype: output dtype (float32 by default, to halve the memory of large datasets).

    Learned attributes: ``n_features_in_`` (nv + nj), ``n_voxels_`` (nv), ``n_controls_`` (nj),
    ``n_columns_per_voxel_`` (nj'), ``n_blocks_`` (1, or 2 with fill features),
    ``n_features_out_`` (n_blocks * nv * nj'), ``occupancy_frequency_`` (nv,) the fraction of
    fitted rows in which each voxel was occupied.
    """

    def __init__(self, n_controls: int = 1, occupancy_threshold: float = 0.0, add_constant: bool = False,
                 fill_density: float = 0.0, dtype=np.float32) -> None:
        self.n_controls = n_controls
        self.occupancy_threshold = occupancy_threshold
        self.add_constant = add_constant
        self.fill_density = fill_density
        self.dtype = dtype

    def _check_params(self) -> None:
        if not isinstance(self.n_controls, (int, np.integer)) or self.n_controls < 0:
            raise ValueError(f"n_controls must be a non-negative int, got {self.n_controls!r}")
        if not np.isfinite(self.occupancy_threshold) or self.occupancy_threshold < 0:
            raise ValueError(f"occupancy_threshold must be finite and >= 0 kg/m^3, got {self.occupancy_threshold!r}")
        if self.n_controls == 0 and not self.add_constant:
            raise ValueError("with n_controls=0 the features are all zero; set add_constant=True")
        if not np.isfinite(self.fill_density) or self.fill_density < 0:
            raise ValueError(f"fill_density must be finite and >= 0 kg/m^3 (0: no fill features), "
                             f"got {self.fill_density!r}")

    def fit(self, X, y=None) -> "OccupancyControlFeatures":
        """Learn the split of ``X`` (n, nv + nj) into densities and controls; returns self."""
        self._check_params()
        X = validate_data(self, X, dtype=[np.float32, np.float64], ensure_all_finite=True, reset=True)
        nv = X.shape[1] - int(self.n_controls)
        if nv < 1:
            raise ValueError(f"input has {X.shape[1]} columns, fewer than n_controls + 1 = {self.n_controls + 1}")
        self.n_voxels_ = nv
        self.n_controls_ = int(self.n_controls)
        self.n_columns_per_voxel_ = self.n_controls_ + (1 if self.add_constant else 0)
        self.n_blocks_ = 2 if self.fill_density > 0 else 1
        self.n_features_out_ = self.n_blocks_ * nv * self.n_columns_per_voxel_
        self.occupancy_frequency_ = occupancy(X[:, :nv], self.occupancy_threshold).mean(axis=0)
        return self

    def transform(self, X) -> np.ndarray:
        """``X`` (n, nv + nj) -> features (n, n_blocks * nv * nj') of ``dtype``."""
        check_is_fitted(self, "n_voxels_")
        X = validate_data(self, X, dtype=[np.float32, np.float64], ensure_all_finite=True, reset=False)
        nv, nj = self.n_voxels_, self.n_controls_
        H = occupancy(X[:, :nv], self.occupancy_threshold)
        Jp = np.empty((X.shape[0], self.n_columns_per_voxel_), dtype=self.dtype)
        Jp[:, :nj] = X[:, nv:]
        if self.add_constant:
            Jp[:, nj] = 1.0
        out = H[:, :, None] * Jp[:, None, :]  # (n, nv, nj') in dtype
        if self.n_blocks_ == 2:
            phi = fill_fraction(X[:, :nv], self.fill_density, self.occupancy_threshold).astype(self.dtype)
            out = np.concatenate([out, phi[:, :, None] * Jp[:, None, :]], axis=1)  # (n, 2 nv, nj')
        return out.reshape(X.shape[0], self.n_features_out_)

    def get_feature_names_out(self, input_features=None) -> np.ndarray:
        check_is_fitted(self, "n_voxels_")
        names = [f"J{k}" for k in range(self.n_controls_)] + (["const"] if self.add_constant else [])
        blocks = ["H", "F"][: self.n_blocks_]
        return np.asarray([f"{b}{i}*{c}" for b in blocks for i in range(self.n_voxels_) for c in names],
                          dtype=object)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = False
        return tags
