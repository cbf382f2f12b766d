"""What a reduced scene is built from: the scene spec that fits a model, and the initial particles.

:func:`resolve_scene_spec` finds the spec (and scale) a model was trained on;
:func:`initial_state` makes the initial particles without a resolved DEM run (a packing, or a
state file), :func:`settled_state` the resolved-DEM ones of the experiments (the filled and
settled pile, the settled blade bed, both cached), :func:`empty_state` an empty hopper.
"""
from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from granrom.core.dem.state import Particles
from granrom.core.grid import GridSpec, grid_of

log = logging.getLogger("granrom.core.rom")

FALLBACK_SCALES = (1.0, 0.5, 0.3, 0.25, 0.2, 0.15, 0.1)
"""Scales tried to match a model's grid when the model carries no usable scene spec."""


def grid_close(a: GridSpec, b: GridSpec, tol: float = 1e-6) -> bool:
    """Same shape and frame, origin and extent within ``tol`` m."""
    return (tuple(a.shape) == tuple(b.shape) and a.frame == b.frame
            and np.allclose(a.origin, b.origin, atol=tol) and np.allclose(a.extent, b.extent, atol=tol))


def resolve_scene_spec(model, *, scene: str | None = None, scale: float | None = None,
                       spec_path: str | Path | None = None):
    """The scene spec to build for ``model``: (spec, source description).

    In order: ``spec_path`` (a spec file, with ``scale`` if set); the model's
    ``provenance/scene_spec`` JSON (the spec and scale it was trained on; a ``scene`` or ``scale``
    given that differs from it raises ValueError); the scene ``scene``
    (default the model's) at ``scale``; or, without a scale, the first of
    :data:`FALLBACK_SCALES` whose grid equals the model's; else scale 1. Raises ValueError if the
    model's grid box (origin, extent, frame) is not the spec's; the voxel counts may differ (the
    model's grid carries the field).
    """
    from granrom.core.scene.spec import load_scene_spec, spec_from_dict

    grid = grid_of(model)
    prov = getattr(model, "provenance", None) or {}
    name = scene or getattr(model, "scene", None) or prov.get("scene") or "pile"
    spec = None
    source = ""
    if spec_path is not None:
        spec, source = load_scene_spec(spec_path, scale=scale), f"settings scene_spec {spec_path}"
    if spec is None:
        raw = prov.get("scene_spec")
        if raw:
            try:
                data = json.loads(raw) if isinstance(raw, (str, bytes)) else dict(raw)
                if isinstance(data, dict) and data.get("scene") in ("pile", "blade") and not data.get("synthetic"):
                    spec = spec_from_dict(data)
                    source = f"model provenance (scale {spec.scale:g})"
                    if spec.dt is not None:
                        # the engine step of the training runs is the campaign's choice, not part of
                        # what the model learned (the field); the runtime's engine takes its own
                        # automatic step (an older engine's recorded step can be above today's
                        # stable limit: pile-1's 1.5e-4 s against 5.8e-5 s)
                        spec = replace(spec, dt=None)
            except (ValueError, TypeError) as exc:
                log.warning("model's scene_spec does not load (%s); falling back to the settings' scene", exc)
        if spec is not None and scene is not None and spec.scene != scene:
            raise ValueError(f"the model was trained for the {spec.scene} scene, not {scene!r}")
        if spec is not None and scale is not None and not math.isclose(spec.scale, float(scale), rel_tol=1e-9):
            raise ValueError(f"the model was trained for the {spec.scene} scene at scale {spec.scale:g}, not "
                             f"{float(scale):g}: give a model trained at scale {float(scale):g} (granrom serve "
                             f"--scene {spec.scene} --scale {float(scale):g} picks the shipped one) or drop the scale")
    if spec is None:
        if scale is not None:
            spec, source = load_scene_spec(name, scale=scale), f"settings scene {name!r} at scale {scale:g}"
        else:
            for s in FALLBACK_SCALES:
                cand = load_scene_spec(name, scale=s)
                cg = cand.grid()
                if grid_close(GridSpec(cg.origin, cg.extent, grid.shape, cg.frame), grid, tol=1e-3):
                    spec, source = cand, f"settings scene {name!r}, scale {s:g} matched to the model's grid"
                    break
            if spec is None:
                spec, source = load_scene_spec(name, scale=1.0), f"settings scene {name!r} at scale 1 (no grid match)"
    g = spec.grid()
    if g.frame != grid.frame or not grid_close(GridSpec(g.origin, g.extent, grid.shape, g.frame), grid, tol=1e-3):
        raise ValueError(f"model grid {grid.origin}+{grid.extent} ({grid.frame}) is not the {spec.scene} scene's "
                         f"grid box {g.origin}+{g.extent} ({g.frame}) at scale {spec.scale:g} ({source}); set "
                         "scene_scale or scene_spec")
    if tuple(g.shape) != tuple(grid.shape):
        log.info("model grid %s voxels on the scene's box (scene grid %s); the model's is used", grid.shape, g.shape)
    return spec, source


def fit_diameter_scale(model, n: int, solid_fraction: float = 0.2) -> float:
    """1, or the factor by which the scene's particle diameters shrink so ``n`` pile particles
    fit the hopper below the grid top at the packing's solid fraction."""
    from granrom.core.scene.geometry import inside_hopper

    try:
        spec, _ = resolve_scene_spec(model)
    except ValueError:
        return 1.0
    if spec.scene != "pile":
        return 1.0
    g = spec.grid()
    rng = np.random.default_rng(0)
    lo, ext = np.asarray(g.origin), np.asarray(g.extent)
    s = lo + rng.random((100_000, 3)) * ext
    vol = float(np.prod(ext)) * float(np.mean(inside_hopper(spec, s, 0.0)))
    d = np.asarray(spec.diameters)
    mean_vol = float(spec.sizes.number_probabilities @ (np.pi / 6 * d**3))
    need = n * mean_vol / solid_fraction
    return 1.0 if need <= vol else float((vol / need) ** (1 / 3))


def scale_diameters(spec, factor: float):
    """``spec`` with every particle diameter multiplied by ``factor`` (> 0)."""
    if factor == 1.0:
        return spec
    if not factor > 0:
        raise ValueError(f"diameter_scale must be > 0, got {factor}")
    return replace(spec, diameters=tuple(float(d) * factor for d in spec.diameters))


@dataclass
class InitialState:
    """The initial particles of a reduced scene.

    Attributes:
        particles: the particles at rest (the scene copies them at every reset).
        source: how they were made (for status).
        bed_surface: blade: the bed's surface height, m (0 for the pile).
        edge: blade: the cutting edge's start position (3,) m, the blade ``depth`` below the
            surface; None for the pile, or for a blade that starts where its trajectory does.
        seconds: wall time it took to make them, s.
    """

    particles: Particles
    source: str
    bed_surface: float = 0.0
    edge: np.ndarray | None = None
    seconds: float = 0.0


def blade_edge(spec, surface: float, depth: float | None = None) -> np.ndarray:
    """(3,) cutting-edge position, m: at the spec's start x, ``depth`` (default the spec's
    ``push_depth``) below ``surface``."""
    depth = spec.push_depth if depth is None else float(depth)
    return np.array([spec.start_x, 0.0, surface - depth])


def initial_state(spec, *, state: str | Path | None = None, n: int | None = None, fill: float | None = None,
                  blade_depth: float | None = None, seed: int = 0) -> InitialState:
    """Initial particles without a resolved DEM run: a state file (``state``), or a packing
    (:mod:`granrom.core.scene.packing`): the pile filled from the bottom with ``n`` particles,
    or ``fill`` (default 0.5) of the hopper volume; the blade bed a flat FCC bed of the spec's
    thickness, clear of the blade whose cutting edge is ``blade_depth`` (default the spec's
    ``push_depth``) below the bed surface."""
    t0 = time.perf_counter()
    out = _initial_state(spec, state, n, fill, blade_depth, seed)
    out.seconds = time.perf_counter() - t0
    return out


def _initial_state(spec, state, n, fill, blade_depth, seed) -> InitialState:
    if state is not None:
        from granrom.core.scene.geometry import bed_surface_height
        from granrom.core.scene.statefile import load_state

        p, _t, extra = load_state(state)
        if spec.scene == "blade":
            surface = float(extra.get("bed_surface") or bed_surface_height(p))
            return InitialState(p, f"state file {state}", surface, blade_edge(spec, surface, blade_depth))
        return InitialState(p, f"state file {state}")
    if spec.scene == "pile":
        from granrom.core.scene.packing import pack_pile

        if n:
            return InitialState(pack_pile(spec, n=int(n), seed=seed), f"packed pile, {int(n)} particles")
        fill = float(fill or 0.5)
        return InitialState(pack_pile(spec, fill=fill, seed=seed), f"packed pile, {fill:g} of the hopper volume")
    from granrom.core.scene.geometry import blade_bodies_and_walls
    from granrom.core.scene.packing import pack_blade_bed

    H = spec.bed_thickness
    edge = blade_edge(spec, H, blade_depth)
    _, walls = blade_bodies_and_walls(spec, edge)
    p, surface = pack_blade_bed(spec, walls=walls, seed=seed)
    return InitialState(p, f"packed bed, {H:g} m thick", surface, edge)


def settled_state(spec, seed: int = 0, state: str | Path | None = None) -> InitialState:
    """The resolved-DEM initial state of the experiments: the pile filled and settled
    (:func:`granrom.core.scene.pile_state.pile_state`, or the state file ``state``), the blade's
    settled random bed (:func:`granrom.core.scene.blade_bed.blade_bed`) with the blade where its
    standard trajectory starts. Cached on disk."""
    t0 = time.perf_counter()
    if spec.scene == "pile":
        from granrom.core.scene.pile_state import pile_state
        from granrom.core.scene.statefile import load_state

        path = state or pile_state(spec, seed=seed)
        p, _t, _extra = load_state(path)
        out = InitialState(p, f"settled pile {path}")
    else:
        from granrom.core.scene.blade_bed import blade_bed

        p, surface = blade_bed(spec, seed=seed)
        out = InitialState(p, "settled bed", float(surface))
    out.seconds = time.perf_counter() - t0
    return out


def empty_state(capacity: int = 1024) -> InitialState:
    """No particles (the pile filled by its emitter)."""
    return InitialState(Particles.empty(capacity), "empty")
