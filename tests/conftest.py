"""Suite-wide fixtures: nothing a test runs writes resolved reference runs into the user's cache."""
from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _reference_cache_in_tmp(tmp_path, monkeypatch):
    """Resolved references that experiments save (:mod:`granrom.core.experiments.reference`) go
    to the test's tmp folder."""
    monkeypatch.setenv("GRANROM_REFERENCE_DIR", str(tmp_path / "references"))
