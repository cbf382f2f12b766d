"""The models shipped with granrom and where ``granrom serve`` finds them.

The model files (``<scene>-<version>.h5``) and their settled initial states
(``states/<model file name>``) are package data of ``granrom.models`` -- the repository's
``models/`` folder, installed into the wheel -- found with :mod:`importlib.resources`, so a
wheel install serves the same models as an editable one. The environment variable
``GRANROM_MODELS_DIR`` replaces that folder (a machine's own set of default models).
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

ENV = "GRANROM_MODELS_DIR"
"""Environment variable naming a folder used instead of the packaged models."""

DEFAULT_SCALE = 0.25
"""The scale ``granrom serve`` picks when none is given: the smallest shipped scenes start quickest."""


def models_dir() -> Path | None:
    """``$GRANROM_MODELS_DIR`` if set, else the installed ``granrom.models`` package folder
    (None when it is not installed as files on disk)."""
    env = os.environ.get(ENV)
    if env:
        return Path(env).expanduser()
    from importlib.resources import files

    try:
        root = files("granrom.models")
    except ModuleNotFoundError:
        return None
    return root if isinstance(root, Path) else None


def _version_key(path: Path) -> tuple:
    """Sort key of a model file name that orders embedded numbers by value: ``blade-10.h5``
    after ``blade-5.h5`` (a plain string sort puts it first)."""
    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.findall(r"\d+|\D+", path.name))


def shipped_models(scene: str, root: str | Path | None = None) -> list[tuple[Path, float | None]]:
    """The shipped ``<scene>*.h5`` in ``root`` (default :func:`models_dir`) with the scale each was
    trained for, oldest version first (numbers in the names compared by value)."""
    from granrom.core.rom.modelfile import ModelFileError, read_model_scale

    root = models_dir() if root is None else Path(root)
    if root is None or not root.is_dir():
        return []
    out = []
    for f in sorted(root.glob(f"{scene}*.h5"), key=_version_key):
        try:
            out.append((f, read_model_scale(f)))
        except ModelFileError:  # unreadable here: loading it reports the error
            out.append((f, None))
    return out


def shipped_model(scene: str, root: str | Path | None = None, scale: float | None = None) -> Path | None:
    """The newest shipped ``<scene>*.h5`` (highest version number in its name) trained at
    ``scale`` (default :data:`DEFAULT_SCALE`, else any scale) in ``root`` (default
    :func:`models_dir`), or None when none is shipped. Raises ValueError when ``scale`` is given
    and no shipped model of the scene was trained at it."""
    files = shipped_models(scene, root)
    if not files:
        return None
    want = DEFAULT_SCALE if scale is None else float(scale)
    match = [f for f, s in files if s is not None and math.isclose(s, want, rel_tol=1e-9)]
    if match:
        return match[-1]
    if scale is None:
        return files[-1][0]
    have = sorted({s for _f, s in files if s is not None})
    raise ValueError(f"no shipped {scene} model is trained at scale {want:g} (shipped: "
                     f"{', '.join(f'{s:g}' for s in have) or 'none with a recorded scale'}); pass --model FILE")


def shipped_state(model_path: str | Path) -> Path | None:
    """The settled initial state shipped with a model: ``states/<model file name>`` beside it, or None."""
    p = Path(model_path).parent / "states" / Path(model_path).name
    return p if p.exists() else None
