"""Fixtures for the ridge model tests: small synthetic datasets and model files.

The model files come from :func:`granrom.core.rom.train.train_synthetic_model` (synthetic data,
for tests and demos only); other parts' tests may use these fixtures too.
"""
from __future__ import annotations

import pytest

from granrom.core.rom.train import make_synthetic_samples, train_synthetic_model


@pytest.fixture(scope="session")
def synthetic_pile_samples():
    """SampleSet-like pile data on an 8x1x5 grid: 10 runs x 12 samples, control outlet_velocity."""
    return make_synthetic_samples("pile", n_runs=10, samples_per_run=12, seed=0)


@pytest.fixture(scope="session")
def synthetic_blade_samples():
    """SampleSet-like blade data on a 4x2x4 body grid, control blade_velocity, forces fx, fy, fz."""
    return make_synthetic_samples("blade", n_runs=10, samples_per_run=12, seed=1)


@pytest.fixture(scope="session")
def pile_model_file(tmp_path_factory):
    """Path of a small valid pile model file (full + low-rank velocity, no force)."""
    return train_synthetic_model(tmp_path_factory.mktemp("models") / "pile-synthetic.h5", scene="pile", seed=0)


@pytest.fixture(scope="session")
def blade_model_file(tmp_path_factory):
    """Path of a small valid blade model file (velocity + force, constant entry)."""
    return train_synthetic_model(tmp_path_factory.mktemp("models") / "blade-synthetic.h5", scene="blade", seed=1)
