"""The pile's initial state: the hopper filled from the emitter by the resolved DEM and settled,
cached by spec, seed and recipe."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from granrom.core.scene.geometry import hopper_volume
from granrom.core.scene.scene import build_pile
from granrom.core.scene.spec import PileSpec, spec_to_dict
from granrom.core.scene.statefile import cache_dir, cache_key, save_state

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


def pile_state(spec: PileSpec, seed: int = 0, refresh: bool = False, progress: bool = False, **recipe: Any) -> Path:
    """Path of a cached filled-and-settled pile state (built by :func:`fill_pile` with ``recipe``)."""
    rec = {"kind": "pile_fill", "seed": int(seed), "v": 1, **recipe}
    path = cache_dir() / f"pile-{cache_key(spec, rec)}.h5"
    if path.exists() and not refresh:
        return path
    scene = fill_pile(spec, seed=seed, progress=progress, **recipe)
    p = scene.sim.particles
    save_state(path, scene.sim, {"scene": "pile", "spec": spec_to_dict(spec), "seed": seed, "recipe": rec,
                                 "mass": float(p.mass[: p.n].sum()), "mass_inserted": scene.emitter.mass_inserted,
                                 "count_inserted": scene.emitter.count_inserted, "count_out": scene.outlet.count_out,
                                 "fill_end_t": float(scene.sim.t)})
    return path
