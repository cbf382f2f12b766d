"""Synthetic samples and models with a known structure, FOR TESTS AND DEMOS ONLY."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from granrom.core.grid import GridSpec
from granrom.core.rom.modelfile import save_model
from granrom.core.rom.train.fit import ArraySamples, train_model

_SCENES = {
    # scene: (control names, units, ranges, force names, units)
    "pile": (["outlet_velocity"], ["m/s"], [(0.0, 0.5)], [], []),
    "blade": (["blade_velocity"], ["m/s"], [(0.0, 1.5)], ["fx", "fy", "fz"], ["N", "N", "N"]),
}
_SMALL_SHAPES = {"pile": (8, 1, 5), "blade": (4, 2, 4)}


def scene_grid(scene: str, size: str = "small") -> GridSpec:
    """A grid for synthetic models on the box of the scene's paper grid (its spec at scale 1):
    ``size="full"`` is the paper's grid (pile 40x3x25, blade 8x5x8), ``"small"`` a coarse one
    over the same box (pile 8x1x5, blade 4x2x4)."""
    from granrom.core.scene.spec import load_scene_spec

    if size not in ("small", "full"):
        raise ValueError(f"size must be 'small' or 'full', got {size!r}")
    if scene not in _SCENES:
        raise ValueError(f"synthetic data knows scenes {sorted(_SCENES)}, got {scene!r}")
    g = load_scene_spec(scene).grid()
    shape = g.shape if size == "full" else _SMALL_SHAPES[scene]
    return GridSpec(origin=g.origin, extent=g.extent, shape=shape, frame=g.frame)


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
