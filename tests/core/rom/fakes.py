"""Test doubles for the reduced DEM: a predictor with a prescribed field."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FakePrediction:
    velocity: np.ndarray
    force: np.ndarray | None
    extrapolating: bool


class FieldPredictor:
    """Predicts ``u_i = sum_j J_j * fields[j][i]`` (a field per control) at occupied voxels
    (``occupied_only``) or everywhere; force = (sum of occupancy, J_0); extrapolating when
    |J| > envelope."""

    def __init__(self, grid, fields, control_names=("outlet_velocity",), occupied_only=False, envelope=1.0):
        self.grid = grid
        self.control_names = tuple(control_names)
        self.fields = [np.asarray(f, dtype=np.float64).reshape(grid.n_voxels, 3) for f in fields]
        self.occupied_only = occupied_only
        self.envelope = envelope
        self.calls = 0
        self.last_occupancy = None

    def predict(self, occupancy, controls):
        self.calls += 1
        occ = np.asarray(occupancy, dtype=bool)
        self.last_occupancy = occ.copy()
        J = np.asarray(controls, dtype=np.float64)
        u = sum(J[j] * self.fields[j] for j in range(len(J)))
        if self.occupied_only:
            u = u * occ[:, None]
        return FakePrediction(u.copy(), np.array([float(occ.sum()), float(J[0])]),
                              bool(np.any(np.abs(J) > self.envelope)))


def uniform(grid, vec):
    return np.tile(np.asarray(vec, dtype=np.float64), (grid.n_voxels, 1))
