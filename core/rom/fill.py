"""Fill fractions of the voxels, the input of the fill features (:mod:`granrom.core.rom.features`).

numpy only: the runtime predictor and the service use it without scikit-learn.
"""
from __future__ import annotations

import numpy as np

__all__ = ["fill_fraction"]


def fill_fraction(P: np.ndarray, fill_density: float, threshold: float = 0.0) -> np.ndarray:
    """Fill fraction phi = H(P) min(P / fill_density, 1); ``P`` (..., nv) kg/m^3 -> float64 in [0, 1]."""
    if not (np.isfinite(fill_density) and fill_density > 0):
        raise ValueError(f"fill_density must be finite and > 0 kg/m^3, got {fill_density!r}")
    P = np.asarray(P, dtype=np.float64)
    return np.where(P > threshold, np.minimum(P / fill_density, 1.0), 0.0)
