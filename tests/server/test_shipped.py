"""Where the service finds its shipped models (package data, GRANROM_MODELS_DIR) and
``granrom warmup``."""
from __future__ import annotations

import shutil

from granrom.core.cli import main as cli
from granrom.server.shipped import ENV, models_dir, shipped_model, shipped_state


def test_the_shipped_models_are_package_data(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    d = models_dir()
    assert d is not None and (d / "pile-1.h5").is_file() and (d / "pile-2.h5").is_file()
    m = shipped_model("pile")  # the newest at the default scale 0.25
    assert m == d / "pile-2.h5" and shipped_state(m) == d / "states" / "pile-2.h5"


def test_granrom_models_dir_replaces_the_shipped_folder(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    shutil.copy(models_dir() / "pile-1.h5", tmp_path / "pile-7.h5")
    monkeypatch.setenv(ENV, str(tmp_path))
    assert models_dir() == tmp_path
    assert shipped_model("pile") == tmp_path / "pile-7.h5"
    assert shipped_state(tmp_path / "pile-7.h5") is None
    monkeypatch.setenv(ENV, str(tmp_path / "missing"))
    assert shipped_model("pile") is None


def test_warmup_runs_the_service_runtime_without_serving(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv(ENV, raising=False)
    assert cli(["warmup", "--mode", "predict", "--ticks", "2", "--model-dir", str(tmp_path / "reg")]) == 0
    out = capsys.readouterr().out
    assert "pile predict" in out and "pile-2.h5" in out and "numba cache" in out
