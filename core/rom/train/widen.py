"""Widen a blade model trained on a narrow blade to a wider blade (the cut is nearly uniform in y).

A blade model trained at a small scale has a co-moving grid of ``(nx, 1, nz)`` voxels: one
column across the blade. The full-width blade's grid has the same voxel size in x and z and
``ny`` columns across. The widened model applies the narrow model to each column j of the wide
grid on that column's own occupancy (a block-diagonal coefficient matrix, no coupling between
columns), with two weights per column from the geometry:

- velocity: ``w_j = min(1, b_j / b_s)``, where ``b_j`` is the fraction of column j's width that
  the blade covers and ``b_s`` the same for the narrow model's one column. Columns under the
  blade take the narrow model's field as it is; a column the blade covers only partly (the wide
  grid's outer columns) gets the field scaled by its covered fraction: the coarse-grained
  velocity there is the mass-weighted mean of pushed and still material.
- force: ``f_j = (blade width inside column j) / (narrow blade width)``, so the force of the
  full blade is the sum of the column forces (sum f_j = wide width / narrow width). The blade's
  weight is in the narrow model's force (the trained target is weight - contact force) and does
  not scale with the width: ``F = W + sum_j f_j (F_s(column j) - W)``, ``W = m_blade (-g)``.

Shapes: narrow velocity coefficients (3 nv_s, nv_s nj'), wide (3 nv, nv nj'), nv = ny nv_s; the
voxel order is C order of (nx, ny, nz) (docs/units.md), the velocity target ``3 voxel + c``,
the features ``voxel nj' + q``.

What it cannot know: flow across columns (the spill round the blade's ends), and voxels that
the narrow model never saw occupied (a heap taller than the narrow campaigns' heaps) keep zero
coefficients, as in the narrow model; the envelope records that, so those predictions are
flagged as extrapolating.
"""
from __future__ import annotations

import json
from dataclasses import replace
from datetime import datetime, timezone
from typing import Any

import numpy as np

from granrom.core.grid import GridSpec
from granrom.core.rom.modelfile import Envelope, LinearHead, RomModel
from granrom.core.scene.engine import G

__all__ = ["column_weights", "widen_blade_model"]


def _overlap(a0: float, a1: float, b0: float, b1: float) -> float:
    return max(0.0, min(a1, b1) - max(a0, b0))


def column_weights(grid: GridSpec, blade_width: float, narrow_grid: GridSpec,
                   narrow_blade_width: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-column (velocity, force) weights (ny,), ny = ``grid.shape[1]`` (see module doc).

    The blade is centred at y = 0 in the co-moving frame; widths in m."""
    ny = int(grid.shape[1])
    y0, hy = float(grid.origin[1]), float(grid.extent[1]) / ny
    n0, n1 = float(narrow_grid.origin[1]), float(narrow_grid.origin[1] + narrow_grid.extent[1])
    b_s = _overlap(n0, n1, -0.5 * narrow_blade_width, 0.5 * narrow_blade_width) / (n1 - n0)
    if not b_s > 0:
        raise ValueError("the narrow model's grid column does not cover its blade")
    wv, wf = np.empty(ny), np.empty(ny)
    for j in range(ny):
        lo, hi = y0 + j * hy, y0 + (j + 1) * hy
        inside = _overlap(lo, hi, -0.5 * blade_width, 0.5 * blade_width)
        wv[j] = min(1.0, (inside / hy) / b_s)
        wf[j] = inside / narrow_blade_width
    return wv, wf


def _widen_head(head: LinearHead, nx: int, ny: int, nz: int, nc: int, weights: np.ndarray,
                per_voxel_outputs: bool, weight_offset: np.ndarray | None = None) -> LinearHead:
    """Block-diagonal copy of ``head`` per column (velocity: outputs per voxel; force: summed)."""
    coef_s = np.asarray(head.coef, dtype=np.float64)
    t_s = coef_s.shape[0]
    cs = coef_s.reshape(t_s, nx, 1, nz, nc)
    if per_voxel_outputs:  # outputs 3 * voxel + c -> (nx, 1, nz, 3) blocks
        cs = cs.reshape(nx, 1, nz, 3, nx, 1, nz, nc)
        coef = np.zeros((nx, ny, nz, 3, nx, ny, nz, nc), dtype=np.float32)
        b_s = np.asarray(head.intercept, dtype=np.float64).reshape(nx, 1, nz, 3)
        intercept = np.zeros((nx, ny, nz, 3))
        for j in range(ny):
            coef[:, j, :, :, :, j, :, :] = weights[j] * cs[:, 0, :, :, :, 0, :, :]
            intercept[:, j] = weights[j] * b_s[:, 0]
        t = nx * ny * nz * 3
        coef = coef.reshape(t, nx * ny * nz * nc)
        intercept = intercept.reshape(t)
    else:  # summed outputs (force components)
        coef = np.zeros((t_s, nx, ny, nz, nc), dtype=np.float32)
        for j in range(ny):
            coef[:, :, j] = weights[j] * cs[:, :, 0]
        coef = coef.reshape(t_s, nx * ny * nz * nc)
        b = np.asarray(head.intercept, dtype=np.float64)
        w0 = np.zeros(t_s) if weight_offset is None else np.asarray(weight_offset, dtype=np.float64)
        intercept = w0 + float(np.sum(weights)) * (b - w0)
    return LinearHead(intercept=intercept, coef=coef, alpha=head.alpha,
                      scores={k: v for k, v in head.scores.items()}, sweep={})


def widen_blade_model(model: RomModel, spec: Any, narrow_spec: Any | None = None) -> RomModel:
    """The blade model ``model`` (grid ``(nx, 1, nz)``, trained on ``narrow_spec``, default the
    model's own provenance scene spec) widened to the blade scene ``spec`` (a BladeSpec) and its
    grid. Raises ValueError when the model is not a one-column blade model or the grids' x/z
    voxels differ."""
    from granrom.core.scene.spec import spec_from_dict, spec_to_dict

    if model.scene != "blade":
        raise ValueError(f"only blade models can be widened, got a {model.scene!r} model")
    g_s = model.grid
    if int(g_s.shape[1]) != 1:
        raise ValueError(f"the model's grid has {g_s.shape[1]} columns across the blade; widening needs 1")
    if narrow_spec is None:
        raw = model.provenance.get("scene_spec")
        if not raw:
            raise ValueError("the model file records no scene spec; give the narrow spec")
        narrow_spec = spec_from_dict(json.loads(raw) if isinstance(raw, str) else dict(raw))
    g = spec.grid()
    nx, ny, nz = (int(s) for s in g.shape)
    if (nx, nz) != (int(g_s.shape[0]), int(g_s.shape[2])) or not (
            np.allclose([g.origin[0], g.origin[2]], [g_s.origin[0], g_s.origin[2]])
            and np.allclose([g.extent[0], g.extent[2]], [g_s.extent[0], g_s.extent[2]])):
        raise ValueError(f"grids differ in x/z: model {g_s}, target {g}")
    if model.velocity.coef is None:
        raise ValueError("the model file is compact (low-rank only); widening needs the full coefficients")
    if getattr(model, "fill_density", 0.0) > 0:
        raise ValueError("widening a model with fill features is not supported; train it without --fill-density")
    nc = model.n_columns_per_voxel
    wv, wf = column_weights(g, spec.blade_width_eff, g_s, narrow_spec.blade_width_eff)
    velocity = _widen_head(model.velocity, nx, ny, nz, nc, wv, per_voxel_outputs=True)
    force = None
    if model.force is not None:
        gz = -G  # the engine's gravity along z, m/s^2; the weight is the blade mass times -g
        weight = np.zeros(model.force.n_outputs)
        if len(model.force_names) == weight.size and "blade_fz" in model.force_names:
            weight[model.force_names.index("blade_fz")] = -float(narrow_spec.blade_mass) * gz
        force = _widen_head(model.force, nx, ny, nz, nc, wf, per_voxel_outputs=False, weight_offset=weight)
    occ = np.asarray(model.envelope.occupancy_frequency, dtype=np.float32).reshape(nx, 1, nz)
    envelope = Envelope(control_min=np.asarray(model.envelope.control_min),
                        control_max=np.asarray(model.envelope.control_max),
                        occupancy_frequency=np.repeat(occ, ny, axis=1).reshape(-1),
                        occupied_min=ny * model.envelope.occupied_min, occupied_mean=ny * model.envelope.occupied_mean,
                        occupied_max=ny * model.envelope.occupied_max)
    prov = {k: v for k, v in model.provenance.items() if not isinstance(v, np.ndarray)}
    prov.update(
        scene_spec=json.dumps(spec_to_dict(spec), sort_keys=True, default=str), scale=float(spec.scale),
        widened_from=str(model.path or ""), widened_from_scale=float(narrow_spec.scale),
        widened_from_grid=g_s.to_json(), widened_velocity_weights=json.dumps(wv.tolist()),
        widened_force_weights=json.dumps(wf.tolist()),
        widened_scores_note="velocity/force scores are the narrow model's on its own test runs; "
                            "the widened model is judged by bench rom --experiments blade-paper",
        created=datetime.now(timezone.utc).isoformat(timespec="seconds"))
    for k in ("train_runs", "test_runs"):
        if isinstance(model.provenance.get(k), np.ndarray):
            prov[k] = model.provenance[k]
    return replace(model, grid=GridSpec(g.origin, g.extent, g.shape, g.frame), velocity=velocity, force=force,
                   envelope=envelope, provenance=prov, path=None)
