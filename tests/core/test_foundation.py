"""The package layout, the CLI and the shared grid spec."""
import subprocess
import sys

import numpy as np
import pytest

from granrom.core.grid import GridSpec


def test_namespace_layout():
    import granrom.clients
    import granrom.core
    import granrom.server

    assert granrom.core.__file__.replace("\\", "/").endswith("core/__init__.py")
    assert granrom.server and granrom.clients


def test_cli_help_lists_groups():
    out = subprocess.run([sys.executable, "-m", "granrom.core.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "bench" in out.stdout


def test_gridspec_centres_and_order():
    g = GridSpec(origin=(0, 0, 0), extent=(24, 1.9, 15), shape=(40, 3, 25))
    assert g.n_voxels == 3000
    c = g.centres()
    assert c.shape == (3000, 3)
    np.testing.assert_allclose(c[0], g.voxel_size / 2)
    # flat = (i*ny + j)*nz + k
    i, j, k = 5, 2, 7
    np.testing.assert_allclose(c[(i * 3 + j) * 25 + k], (np.array([i, j, k]) + 0.5) * g.voxel_size)
    assert GridSpec.from_json(g.to_json()) == g


def test_gridspec_body_frame_needs_position():
    g = GridSpec(origin=(0, -1.25, -0.5), extent=(1, 2.5, 1), shape=(8, 5, 8), frame="body:blade")
    assert g.body == "blade"
    with pytest.raises(ValueError):
        g.world_origin()
    np.testing.assert_allclose(g.world_origin(np.array([2.0, 0, 1])), [2, -1.25, 0.5])


@pytest.mark.parametrize("bad", [dict(extent=(0, 1, 1)), dict(shape=(0, 1, 1)), dict(frame="moon")])
def test_gridspec_rejects_bad(bad):
    kw = dict(origin=(0, 0, 0), extent=(1, 1, 1), shape=(1, 1, 1))
    kw.update(bad)
    with pytest.raises(ValueError):
        GridSpec(**kw)


def test_atomic_writes_get_the_umask_mode(tmp_path):
    """Files written through a temporary sibling keep the usual mode, not mkstemp's 0600."""
    import os

    from granrom.core.fileio import atomic_write_bytes

    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "a.json", b"{}")
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
