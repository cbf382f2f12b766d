"""Training of the ridge predictor (paper section 4.4): split by run, penalty sweep, export.

:mod:`.sweep` (split, penalty sweep, pipeline, truncated SVD), :mod:`.fit` (:func:`train_model`,
provenance), :mod:`.synthetic` (synthetic data and models for tests and demos).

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
from granrom.core.rom.train.fit import ArraySamples, TrainResult, train_model
from granrom.core.rom.train.sweep import (DEFAULT_ALPHAS, SweepResult, default_v0, make_pipeline, ridge_sweep,
                                          split_by_run, truncate_coefficients, velocity_errors)
from granrom.core.rom.train.synthetic import make_synthetic_samples, scene_grid, train_synthetic_model

__all__ = ["DEFAULT_ALPHAS", "SweepResult", "TrainResult", "ArraySamples", "split_by_run", "default_v0",
           "velocity_errors", "ridge_sweep", "make_pipeline", "train_model", "truncate_coefficients",
           "make_synthetic_samples", "train_synthetic_model", "scene_grid"]
