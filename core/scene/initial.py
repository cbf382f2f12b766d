"""Initial states: filled piles and settled blade beds, saved to files and cached.

State files are the engine's HDF5 state files (:func:`granrom.core.dem.snapshot.save_state`)
with a JSON ``extra`` attribute (scene spec, seed, how it was made, bed surface height).
They carry the contact history for exact restarts (:mod:`granrom.core.dem.restart`), but a
scene built from one (``build_scene(spec, state=...)``) is a new start: its springs begin at
zero and a settled state re-settles within a few steps.

Cached states live in ``$GRANROM_CACHE_DIR`` (default ``~/.cache/granrom/states``), named by a
hash of the spec and the recipe, so tests and campaigns reuse them.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from granrom.core.dem.state import Particles
from granrom.core.scene.spec import BladeSpec, PileSpec, spec_to_dict

def cache_dir() -> Path:
    """Directory of cached initial states (created on demand)."""
    d = Path(os.environ.get("GRANROM_CACHE_DIR", Path.home() / ".cache" / "granrom")) / "states"
    d.mkdir(parents=True, exist_ok=True)
    return d


def save_state(path: str | Path, sim, extra: dict[str, Any] | None = None) -> Path:
    """Write ``sim``'s state with the engine's :func:`granrom.core.dem.snapshot.save_state`
    (HDF5), plus ``extra`` as a JSON attribute; written to a temporary file, then renamed."""
    from granrom.core.dem.snapshot import save_state as _save

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    ex = extra or {}
    _save(sim, tmp, scene=str(ex.get("scene", "")), extra=json.dumps(ex, sort_keys=True, default=str))
    os.replace(tmp, path)
    return path


def load_state(path: str | Path) -> tuple[Particles, float, dict[str, Any]]:
    """Read a state file (the engine's format): (particles, time s, extra dict)."""
    from granrom.core.dem.snapshot import load_state as _load

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"state file {path} does not exist")
    particles, _bodies, info = _load(path)
    raw = info.get("extra", "{}")
    extra = json.loads(raw.decode() if isinstance(raw, bytes) else str(raw) or "{}")
    return particles, float(info.get("t", 0.0)), extra


def _key(spec, recipe: dict[str, Any]) -> str:
    blob = json.dumps({"spec": spec_to_dict(spec), "recipe": recipe}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def bed_surface_height(particles: Particles, area: float | None = None) -> float:
    """Height (m) of a bed's free surface: the median top (z + r) of the highest layer.

    ``area`` (m^2, the bed's footprint) sets how many particles make one layer; without it the
    top 5% of particles are used.
    """
    n = particles.n
    if n == 0:
        return 0.0
    top = particles.x[:n, 2] + particles.radius[:n]
    if area is not None:
        d = 2.0 * float(np.median(particles.radius[:n]))
        k = int(max(1, min(n, area / (d * d))))
    else:
        k = max(1, n // 20)
    return float(np.median(np.sort(top)[-k:]))


# ------------------------------------------------------------------------------ blade bed
def make_blade_bed(spec: BladeSpec, seed: int = 0, settle_time: float = 1.5, progress: bool = False):
    """A settled random bed of thickness ~``spec.bed_thickness`` filling the bed box.

    Spheres of the spec's size distribution are placed without overlap at random
    (:func:`granrom.core.scene.packing.pack_spheres`, a loose random packing about 1.9 times
    taller than the target), collapse under gravity, the particles above the target thickness
    are removed and the bed settles again. Returns (sim, surface height m).

    (Recipe v1 started from a jittered simple-cubic lattice, which never lost its layers: the
    settled bed kept five horizontal layers about 0.1 m apart, so the blade's push force stepped
    with the cutting depth; see models/README.md.)
    """
    from granrom.core.scene.geometry import blade_bodies_and_walls
    from granrom.core.scene.packing import pack_spheres
    from granrom.core.scene.scene import _make_sim

    rng = np.random.default_rng(seed)
    sizes = spec.sizes
    L, W, H = spec.bed_length, spec.bed_width_eff, spec.bed_thickness
    # solid for 1.5 H at a solid fraction of 0.6 (settled beds reach about 0.52): the top is trimmed
    target = 0.6 * L * W * 1.5 * H
    diam = np.zeros(0)
    while (math.pi / 6.0) * float(np.sum(diam ** 3)) < target:
        diam = np.concatenate([diam, sizes.sample(256, rng)])
    vol = np.cumsum((math.pi / 6.0) * diam ** 3)
    diam = diam[: int(np.searchsorted(vol, target)) + 1]
    _, walls = blade_bodies_and_walls(spec, np.array([spec.start_x, 0.0, 10.0 * H + 10.0]))
    pk = pack_spheres(0.5 * diam, (0.0, -0.5 * W, 0.0), (L, 0.5 * W, 10.0 * H), walls=walls,
                      seed=int(rng.integers(2**31)))
    p = Particles.empty(len(diam))
    p.add(pk.x, 0.5 * diam, spec.material.density)
    # the blade far above the bed during the preparation
    bodies, walls = blade_bodies_and_walls(spec, np.array([spec.start_x, 0.0, 3.0 * H + 2.0]))
    sim = _make_sim(spec, p, walls, bodies, impact_velocity=2.0)
    sim.run(settle_time, progress=progress)
    above = p.x[: p.n, 2] + p.radius[: p.n] > H
    p.remove(above)
    p.v[: p.n] = 0.0
    p.w[: p.n] = 0.0
    sim.run(0.3 * settle_time, progress=progress)
    p.v[: p.n] = 0.0
    p.w[: p.n] = 0.0
    return sim, bed_surface_height(p, area=L * W)


def blade_bed(spec: BladeSpec, seed: int = 0, refresh: bool = False, progress: bool = False) -> tuple[Particles, float]:
    """The settled bed for ``spec`` (cached by spec and seed): (particles, surface height m)."""
    recipe = {"kind": "blade_bed", "seed": int(seed), "v": 2}
    path = cache_dir() / f"blade-{_key(spec, recipe)}.h5"
    if not path.exists() or refresh:
        sim, surface = make_blade_bed(spec, seed=seed, progress=progress)
        save_state(path, sim, {"scene": "blade", "spec": spec_to_dict(spec), "seed": seed, "bed_surface": surface,
                               "recipe": recipe})
    p, _, extra = load_state(path)
    return p, float(extra["bed_surface"])


# ------------------------------------------------------------------------------ pile fill
def fill_pile(spec: PileSpec, seed: int = 0, fill_mass: float | None = None, rate: float | None = None,
              emitter_path: list[float] | None = None, outlet_velocity: float = 0.0, settle_time: float = 2.0,
              max_time: float = 600.0, progress: bool = False):
    """Fill the hopper from the emitter and let it settle; returns the :class:`PileScene`.

    Args:
        fill_mass: kg to insert (default: half the hopper's volume at bulk density 0.6 rho).
        rate: emitter mass rate, kg/s (default: 0.5 x the spec's maximum).
        emitter_path: emitter x positions (m) visited in equal time shares while filling
            (default: the centre); with the outlet open, material also leaves during filling.
        outlet_velocity: j during filling, m/s (0 = closed).
        settle_time: s of settling after filling, with emitter off and the outlet closed.
    """
    from granrom.core.scene.scene import build_pile

    scene = build_pile(spec, seed=seed)
    if fill_mass is None:
        fill_mass = 0.5 * hopper_volume(spec) * 0.6 * spec.material.density
    if rate is None:
        rate = 0.5 * spec.emitter_rate_max_eff
    path = list(emitter_path) if emitter_path else [0.0]
    fill_time = fill_mass / rate
    scene.set_controls({"emitter_rate": rate, "emitter_x": path[0], "outlet_velocity": outlet_velocity})
    share = fill_time / len(path)
    sim = scene.sim
    for x in path:
        scene.set_controls({"emitter_x": x})
        sim.run(share, progress=progress)
    while scene.emitter.mass_inserted < fill_mass and sim.t < max_time:
        sim.run(min(1.0, (fill_mass - scene.emitter.mass_inserted) / rate + 0.05), progress=progress)
    scene.set_controls({"emitter_rate": 0.0, "outlet_velocity": 0.0})
    sim.run(settle_time, progress=progress)
    return scene


def hopper_volume(spec: PileSpec) -> float:
    """Volume (m^3) of the hopper below the plateau."""
    return 0.5 * (spec.outlet_width_eff + spec.plateau_width_eff) * spec.hopper_height * spec.depth_eff


def pile_state(spec: PileSpec, seed: int = 0, refresh: bool = False, progress: bool = False, **recipe: Any) -> Path:
    """Path of a cached filled-and-settled pile state (built by :func:`fill_pile` with ``recipe``)."""
    rec = {"kind": "pile_fill", "seed": int(seed), "v": 1, **recipe}
    path = cache_dir() / f"pile-{_key(spec, rec)}.h5"
    if path.exists() and not refresh:
        return path
    scene = fill_pile(spec, seed=seed, progress=progress, **recipe)
    p = scene.sim.particles
    save_state(path, scene.sim, {"scene": "pile", "spec": spec_to_dict(spec), "seed": seed, "recipe": rec,
                                 "mass": float(p.mass[: p.n].sum()), "mass_inserted": scene.emitter.mass_inserted,
                                 "count_inserted": scene.emitter.count_inserted, "count_out": scene.outlet.count_out,
                                 "fill_end_t": float(scene.sim.t)})
    return path
