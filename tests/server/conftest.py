"""Fixtures: the service in-process (lockstep and real time) with a tiny synthetic model."""
from __future__ import annotations

import pytest

from granrom.server.testing import ServiceHarness, make_test_model


@pytest.fixture(scope="session")
def model_files(tmp_path_factory):
    """Two valid pile models (different seeds) and one blade model."""
    d = tmp_path_factory.mktemp("models")
    return {"pile": make_test_model(d / "pile-a.h5", "pile", seed=0),
            "pile2": make_test_model(d / "pile-b.h5", "pile", seed=1),
            "blade": make_test_model(d / "blade.h5", "blade", seed=0)}


@pytest.fixture
def lockstep(tmp_path, model_files):
    with ServiceHarness(tmp_path, lockstep=True, model=model_files["pile"]) as h:
        yield h


@pytest.fixture
def realtime(tmp_path, model_files):
    with ServiceHarness(tmp_path, lockstep=False, model=model_files["pile"], watchdog_s=0.3) as h:
        yield h
