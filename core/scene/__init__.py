"""Scenes of the paper (section 5): the pile with emitter and outlet, and the bulldozer blade.

    from granrom.core.scene import load_scene_spec, build_scene
    spec = load_scene_spec("pile", scale=0.3)
    scene = build_scene(spec, seed=0)

Specs are plain data (:mod:`.spec`); geometry in :mod:`.geometry`; the emitter and outlet are
engine operations (:mod:`.emitter`, :mod:`.outlet`); initial states in :mod:`.initial`.
Engine-dependent modules are imported lazily so the specs load without numba.
"""
from __future__ import annotations

from granrom.core.scene.sizes import SizeDistribution
from granrom.core.scene.spec import BladeSpec, MaterialSpec, PileSpec, load_scene_spec, spec_from_dict, spec_to_dict

__all__ = ["BladeSpec", "MaterialSpec", "PileSpec", "SizeDistribution", "build_scene", "load_scene_spec",
           "spec_from_dict", "spec_to_dict"]


def build_scene(spec, seed: int = 0, state=None, **kwargs):
    """See :func:`granrom.core.scene.scene.build_scene`."""
    from granrom.core.scene.scene import build_scene as _build

    return _build(spec, seed=seed, state=state, **kwargs)
