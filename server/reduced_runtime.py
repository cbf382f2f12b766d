"""The service's reduced-DEM runtime ("reduced" and "adaptive" modes).

Kept as the entry point used by :func:`granrom.server.service.make_runtime`; the work is done
by :class:`granrom.server.scene_runtime.SceneRuntime` over the core's reduced scene.
"""
from __future__ import annotations

from granrom.core.rom.scene_setup import fit_diameter_scale
from granrom.server.scene_runtime import SceneRuntime


class ReducedRuntime(SceneRuntime):
    """:class:`SceneRuntime` with the service's calling convention (``diameter_scale`` from the
    settings; 0 fits ``reduced_particles`` into the hopper). A mode the runtime cannot run (e.g.
    a model whose grid is not its scene's) raises ValueError."""

    def __init__(self, model, predictor, settings=None, mode: str = "reduced", particles=None,
                 n_particles: int | None = None, seed: int | None = None, **kwargs) -> None:
        ds = getattr(settings, "diameter_scale", 1.0)
        if ds == 0 and "diameter_scale" not in kwargs:
            n = n_particles if n_particles is not None else getattr(settings, "reduced_particles", None)
            kwargs["diameter_scale"] = fit_diameter_scale(model, int(n)) if n else 1.0
        elif ds != 1.0 and "diameter_scale" not in kwargs:
            kwargs["diameter_scale"] = float(ds)
        super().__init__(model, predictor, settings, mode=mode, particles=particles, n_particles=n_particles,
                         seed=seed, **kwargs)


__all__ = ["ReducedRuntime", "SceneRuntime"]
