"""Widening a one-column blade model to the full-width blade (granrom.core.rom.train.widen)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from granrom.core.rom.modelfile import load_model, save_model
from granrom.core.rom.predictor import Predictor
from granrom.core.rom.train.widen import column_weights, widen_blade_model
from granrom.core.scene.engine import G
from granrom.core.scene.spec import load_scene_spec

MODELS = Path(__file__).resolve().parents[3] / "models"


def test_column_weights_cover_the_blade_width():
    narrow = load_scene_spec("blade", scale=0.25)
    wide = load_scene_spec("blade", scale=1.0)
    wv, wf = column_weights(wide.grid(), wide.blade_width_eff, narrow.grid(), narrow.blade_width_eff)
    assert wf.sum() == pytest.approx(wide.blade_width_eff / narrow.blade_width_eff)
    assert np.all((wv > 0) & (wv <= 1))
    assert wv[len(wv) // 2] == 1.0  # the centre column is under the blade


def test_widened_model_is_the_narrow_model_per_column(tmp_path):
    narrow = load_model(MODELS / "blade-5.h5")
    spec = load_scene_spec("blade", scale=1.0, bed_front_margin=2.5)
    wide = load_model(save_model(tmp_path / "wide.h5", widen_blade_model(narrow, spec)))
    assert wide.grid.shape == tuple(spec.grid().shape)
    wv = np.array(json.loads(wide.provenance["widened_velocity_weights"]))
    wf = np.array(json.loads(wide.provenance["widened_force_weights"]))
    nx, ny, nz = wide.grid.shape
    rng = np.random.default_rng(3)
    occ_s = rng.random(nx * nz) < 0.4
    controls = [0.8, -0.1]
    ps, pw = Predictor(narrow), Predictor(wide)
    out_s = ps.predict(occ_s, controls)
    occ_w = np.repeat(occ_s.reshape(nx, 1, nz), ny, axis=1).reshape(-1)
    out_w = pw.predict(occ_w, controls)
    vs = out_s.velocity.reshape(nx, nz, 3)
    vw = out_w.velocity.reshape(nx, ny, nz, 3)
    for j in range(ny):
        np.testing.assert_allclose(vw[:, j], wv[j] * vs, rtol=1e-4, atol=1e-5)
    weight = np.array([0.0, 0.0, narrow_blade_mass() * G])
    expect = weight + wf.sum() * (out_s.force - weight)
    np.testing.assert_allclose(out_w.force, expect, rtol=1e-4, atol=1e-2)
    # one column filled alone: only that column moves, the force from that column only
    occ_1 = np.zeros((nx, ny, nz), bool)
    occ_1[:, 2] = occ_s.reshape(nx, nz)
    out_1 = pw.predict(occ_1.reshape(-1), controls)
    np.testing.assert_allclose(out_1.force, weight + wf.sum() * (ps.predict(np.zeros(nx * nz, bool), controls).force
                                                                 - weight)
                               + wf[2] * (out_s.force - ps.predict(np.zeros(nx * nz, bool), controls).force),
                               rtol=1e-4, atol=1e-2)


def narrow_blade_mass() -> float:
    return float(load_scene_spec("blade", scale=0.25).blade_mass)


def test_widening_refuses_other_models():
    pile = load_model(MODELS / "pile-1.h5")
    with pytest.raises(ValueError, match="only blade models"):
        widen_blade_model(pile, load_scene_spec("blade", scale=1.0))
