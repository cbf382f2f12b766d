"""The blade's initial state: a settled random bed of the spec's particles, cached by spec and seed."""
from __future__ import annotations

import math

import numpy as np

from granrom.core.dem.state import Particles
from granrom.core.scene.engine import make_sim
from granrom.core.scene.geometry import bed_surface_height, blade_bodies_and_walls
from granrom.core.scene.packing import pack_spheres
from granrom.core.scene.spec import BladeSpec, spec_to_dict
from granrom.core.scene.statefile import cache_dir, cache_key, load_state, save_state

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
    sim = make_sim(spec, p, walls, bodies, impact_velocity=2.0)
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
    path = cache_dir() / f"blade-{cache_key(spec, recipe)}.h5"
    if not path.exists() or refresh:
        sim, surface = make_blade_bed(spec, seed=seed, progress=progress)
        save_state(path, sim, {"scene": "blade", "spec": spec_to_dict(spec), "seed": seed, "bed_surface": surface,
                               "recipe": recipe})
    p, _, extra = load_state(path)
    return p, float(extra["bed_surface"])
