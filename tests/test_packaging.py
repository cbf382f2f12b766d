"""The wheel: built from the tree, it carries the shipped models, their states and the view page,
and its base requirements are the service's (the training stack is in extras)."""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    pytest.importorskip("setuptools")
    pytest.importorskip("wheel")
    src = tmp_path_factory.mktemp("src")
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc", "*.egg-info")
    for name in ("core", "server", "clients", "models"):
        shutil.copytree(ROOT / name, src / name, ignore=skip)
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(ROOT / name, src / name)
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    (whl,) = out.glob("granrom-*.whl")
    return zipfile.ZipFile(whl)


def test_the_wheel_carries_the_models_their_states_and_the_view(wheel):
    names = set(wheel.namelist())
    shipped = [p.relative_to(ROOT / "models").as_posix() for p in (ROOT / "models").rglob("*.h5")]
    assert "pile-1.h5" in shipped and "states/pile-1.h5" in shipped
    for rel in shipped:
        assert f"granrom/models/{rel}" in names, rel
        assert wheel.getinfo(f"granrom/models/{rel}").file_size == (ROOT / "models" / rel).stat().st_size
    assert "granrom/server/api/static/view.html" in names
    assert "granrom/server/shipped.py" in names and "granrom/server/warmup.py" in names
    assert not [n for n in names if n.endswith((".nbi", ".nbc", ".pyc"))]


def test_the_wheel_declares_the_console_script_and_lean_base_requirements(wheel):
    meta = next(n for n in wheel.namelist() if n.endswith(".dist-info/METADATA"))
    text = wheel.read(meta).decode()
    base = [line.split(":", 1)[1].strip() for line in text.splitlines()
            if line.startswith("Requires-Dist:") and "extra ==" not in line]
    base_names = {b.split(">")[0].split("<")[0].split("[")[0].split(";")[0].strip().lower() for b in base}
    assert {"numpy", "numba", "h5py", "eclipse-zenoh", "fastapi", "uvicorn", "pydantic-settings"} <= base_names
    assert not base_names & {"scikit-learn", "matplotlib", "dask", "distributed"}
    for extra in ("serve", "train", "campaign", "plot", "export", "all", "test"):
        assert f"Provides-Extra: {extra}" in text, extra
    eps = wheel.read(meta.replace("METADATA", "entry_points.txt")).decode()
    assert "granrom = granrom.core.cli:main" in eps
