"""Fixtures of the experiment tests: a synthetic pile model on the scale-0.25 grid and a small
packed pile state (no resolved fill run)."""
from __future__ import annotations

import pytest

from granrom.core.rom.train import train_synthetic_model
from granrom.core.scene.spec import load_scene_spec

SCALE = 0.25


@pytest.fixture(scope="module")
def pile_model(tmp_path_factory):
    grid = load_scene_spec("pile", scale=SCALE).grid()
    return train_synthetic_model(tmp_path_factory.mktemp("m") / "pile.h5", scene="pile", grid=grid, seed=0)


@pytest.fixture(scope="module")
def pile_state(tmp_path_factory):
    """A packed (unsettled) pile of 300 particles as a state file."""
    from granrom.core.scene.packing import pack_pile
    from granrom.core.scene.scene import build_pile
    from granrom.core.scene.statefile import save_state

    spec = load_scene_spec("pile", scale=SCALE)
    scene = build_pile(spec, particles=pack_pile(spec, n=300, seed=0))
    return save_state(tmp_path_factory.mktemp("s") / "pile.h5", scene.sim, {"scene": "pile"})

