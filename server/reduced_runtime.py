"""The service's reduced-DEM runtime ("reduced" and "adaptive" modes).

Kept as the entry point used by :func:`granrom.server.service.make_runtime`; the work is done
by :class:`granrom.server.scene_runtime.SceneRuntime`, which builds the model's scene (walls,
outlet, emitter, blade body, co-moving grid) and a packed initial state. See that module.
"""
from __future__ import annotations

from granrom.server.scene_runtime import SceneRuntime, fit_diameter_scale


class ReducedRuntime(SceneRuntime):
    """:class:`SceneRuntime` with the service's calling convention.

    A mode the runtime cannot run (e.g. a model whose grid is not its scene's) raises
    :class:`granrom.server.service.ServiceError` (HTTP 409).
    """

    def __init__(self, model, predictor, settings=None, mode: str = "reduced", particles=None,
                 n_particles: int | None = None, seed: int | None = None, **kwargs) -> None:
        try:
            ds = getattr(settings, "diameter_scale", 1.0)
            if ds == 0 and "diameter_scale" not in kwargs:
                n = n_particles if n_particles is not None else getattr(settings, "reduced_particles", None)
                kwargs["diameter_scale"] = fit_diameter_scale(model, int(n)) if n else 1.0
            elif ds != 1.0 and "diameter_scale" not in kwargs:
                kwargs["diameter_scale"] = float(ds)
            super().__init__(model, predictor, settings, mode=mode, particles=particles, n_particles=n_particles,
                             seed=seed, **kwargs)
        except ValueError as exc:
            from granrom.server.service import ServiceError

            raise ServiceError(f"cannot run mode {mode!r} for this model: {exc}") from None


__all__ = ["ReducedRuntime", "SceneRuntime"]
