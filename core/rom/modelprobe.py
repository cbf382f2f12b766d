"""Checking an untrusted model file in a child process.

:func:`granrom.core.rom.modelfile.load_model` refuses every damaged or malicious file it can
*see* (:class:`~granrom.core.rom.modelfile.ModelFileError`), but it reads through the HDF5 C
library, and a damaged file can crash that library itself: on h5py 3.16 / HDF5 2.0 the
property test of the loader (random bytes overwritten, the file cut short) once ended the whole
test process with a segmentation fault inside ``h5py.AttributeManager.__getitem__``. No Python
code can catch that. So a file that comes from outside (an upload to the service's registry) is
first loaded by a child Python (:func:`probe_model_file`): the child's death, a hang or a
refusal all become a ``ModelFileError`` in the caller, and the service goes on.

Command line (what the child runs)::

    python -m granrom.core.rom.modelprobe FILE [--scene S] [--grid JSON]

exit 0: the file loads; 2: refused (the reason on stdout); anything else: the loader itself failed.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from granrom.core.grid import GridSpec
from granrom.core.rom.modelfile import ModelFileError

PROBE_TIMEOUT = 60.0
"""Seconds the child may take to load a file (a model of the paper's size loads in about 1 s)."""


def _grid_json(grid: GridSpec) -> str:
    return json.dumps({"origin": [float(v) for v in grid.origin], "extent": [float(v) for v in grid.extent],
                       "shape": [int(v) for v in grid.shape], "frame": str(grid.frame)})


def probe_model_file(path: str | os.PathLike, expect_scene: str | None = None,
                     expect_grid: GridSpec | None = None, timeout: float = PROBE_TIMEOUT) -> None:
    """Load ``path`` with :func:`~granrom.core.rom.modelfile.load_model` (and its ``expect_scene``
    / ``expect_grid`` checks) in a child process; return when it loads.

    Raises:
        ModelFileError: the loader refused the file (its message), the child died by a signal
            (the HDF5 library crashed on the file), took longer than ``timeout`` s, or failed
            otherwise.
    """
    path = Path(path)
    cmd = [sys.executable, "-m", "granrom.core.rom.modelprobe", str(path)]
    if expect_scene is not None:
        cmd += ["--scene", str(expect_scene)]
    if expect_grid is not None:
        cmd += ["--grid", _grid_json(expect_grid)]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise ModelFileError(f"{path}: loading the file took longer than {timeout:g} s (damaged?)") from None
    if r.returncode == 0:
        return
    if r.returncode == 2:
        raise ModelFileError(r.stdout.strip() or f"{path}: refused")
    if r.returncode < 0:
        raise ModelFileError(f"{path}: the HDF5 library crashed reading the file (signal {-r.returncode}): "
                             "the file is damaged")
    tail = (r.stderr.strip().splitlines() or ["no output"])[-1]
    raise ModelFileError(f"{path}: the file could not be checked (exit status {r.returncode}: {tail})")


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m granrom.core.rom.modelprobe",
                                 description="load a model file (exit 0), or print why it is refused (exit 2)")
    ap.add_argument("file")
    ap.add_argument("--scene", default=None)
    ap.add_argument("--grid", default=None, help="the expected grid as JSON: origin, extent, shape, frame")
    a = ap.parse_args(argv)
    from granrom.core.rom.modelfile import load_model

    grid = None
    if a.grid:
        g = json.loads(a.grid)
        grid = GridSpec(tuple(g["origin"]), tuple(g["extent"]), tuple(g["shape"]), frame=g.get("frame", "world"))
    try:
        load_model(a.file, expect_scene=a.scene, expect_grid=grid)
    except ModelFileError as exc:
        print(exc)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover - the child process
    sys.exit(main())
