"""`granrom models ...` over REST and `granrom client sensor` against `granrom serve` subprocesses."""
from __future__ import annotations

import json
import subprocess
import time

import h5py
import numpy as np
import pytest

from granrom.clients.rest import ModelsClient, RestError
from granrom.clients.sensor import ColumnGrid, RecordedSurface, SyntheticPile
from granrom.clients.session import GranromClient
from granrom.core import wire

from .conftest import GRANROM, TOKEN, run_cli


@pytest.fixture
def cli(capsys, monkeypatch):
    """`granrom ARGS` in-process (the same parser and handlers as the console script, without the
    interpreter start-up): returns an object with returncode, stdout, stderr."""
    from types import SimpleNamespace

    from granrom.core.cli import main

    def run(*args, env=None):
        for k in ("GRANROM_TOKEN", "GRANROM_URL"):
            monkeypatch.delenv(k, raising=False)
        for k, v in (env or {}).items():
            monkeypatch.setenv(k, v)
        capsys.readouterr()
        rc = main(list(args))
        out = capsys.readouterr()
        return SimpleNamespace(returncode=rc, stdout=out.out, stderr=out.err)
    return run


def test_models_cli_round_trip(pile_realtime, models, cli):
    url = ["--url", pile_realtime.url]
    r = run_cli("models", "list", *url)                         # the console script itself
    assert r.returncode == 0, r.stderr
    assert "*" in r.stdout and "pile" in r.stdout           # the active model is starred
    # upload needs the token: the server's reason is shown, exit 1
    r = cli("models", "upload", str(models["pile2"]), "--name", "pile", "--version", "b", *url)
    assert r.returncode == 1 and "Authorization: Bearer" in r.stderr
    r = cli("models", "upload", str(models["pile2"]), "--name", "pile", "--version", "b", *url,
                "--token", "wrong")
    assert r.returncode == 1 and "wrong token" in r.stderr
    env = {"GRANROM_TOKEN": TOKEN, "GRANROM_URL": pile_realtime.url}
    r = cli("models", "upload", str(models["pile2"]), "--name", "pile", "--version", "b", env=env)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["id"] == "pile/b"
    r = cli("models", "upload", str(models["pile2"]), "--name", "pile", "--version", "b", env=env)
    assert r.returncode == 1 and "HTTP 409" in r.stderr
    r = cli("models", "show", "pile/b", env=env)
    assert r.returncode == 0 and json.loads(r.stdout)["sha256"]
    r = cli("models", "activate", "pile/b", env=env)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["active_from_tick"] >= 1
    r = cli("models", "list", "--json", env=env)
    active = [e["id"] for e in json.loads(r.stdout) if e["active"]]
    assert active == ["pile/b"]
    r = cli("models", "delete", "pile/b", env=env)
    assert r.returncode == 1 and "HTTP 409" in r.stderr     # the active model cannot be deleted
    other = [e["id"] for e in json.loads(cli("models", "list", "--json", env=env).stdout) if not e["active"]]
    assert other
    r = cli("models", "activate", other[0], env=env)
    assert r.returncode == 0
    r = cli("models", "delete", "pile/b", env=env)
    assert r.returncode == 0 and "pile/b" in r.stdout
    r = cli("models", "show", "pile/b", env=env)
    assert r.returncode == 1 and "HTTP 404" in r.stderr
    r = cli("models", "show", "no-slash", env=env)
    assert r.returncode == 1 and "NAME/VERSION" in r.stderr


def test_models_invalid_upload_reason(pile_realtime, tmp_path):
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["x"] = 1
    with ModelsClient(pile_realtime.url, TOKEN) as m:
        with pytest.raises(RestError) as e:
            m.upload(bad, name="bad", version="1")
        assert e.value.status == 422 and e.value.reason


def test_models_unreachable():
    from granrom.server.testing import free_port

    r = run_cli("models", "list", "--url", f"http://127.0.0.1:{free_port()}")
    assert r.returncode == 1 and "cannot reach" in r.stderr


def _cols():
    return ColumnGrid((8, 1), (-12.0, -0.95, 0.0), (3.0, 1.9, 3.0), 0.0, 15.0)


def test_synthetic_pile_moves_and_stays_in_the_grid():
    src = SyntheticPile(_cols(), period=4.0)
    h0, h1 = src(0.0), src(1.0)
    assert h0.shape == (8, 1) and h0.dtype == np.float32
    assert (h0 >= 0).all() and (h0 <= 15).all()
    assert np.argmax(h1[:, 0]) > np.argmax(h0[:, 0])          # the crest moved towards +x
    np.testing.assert_allclose(src(4.0), h0, atol=1e-5)        # periodic


def _snapshot_file(path, heights_per_frame):
    """A snapshot file (granrom.core.dem.snapshot layout) with one particle column per grid column."""
    from granrom.core.dem.snapshot import Snapshot

    cols = _cols()
    with h5py.File(path, "w") as f:
        g = f.create_group("frames")
        for n, (t, hs) in enumerate(heights_per_frame):
            xs = []
            for i, h in enumerate(hs):
                x = cols.origin[0] + (i + 0.5) * cols.spacing[0]
                xs.append((x, 0.0, h - 0.1))            # a particle of radius 0.1 whose top is at h
            x = np.asarray(xs)
            k = len(x)
            z3 = np.zeros((1, 3))
            Snapshot(t=t, step=n, x=x, v=np.zeros_like(x), w=np.zeros_like(x), radius=np.full(k, 0.1),
                     mass=np.ones(k), ids=np.arange(k), flags=np.zeros(k, np.uint8), body_position=z3,
                     body_velocity=z3, body_reaction=z3, body_contact_force=z3).write(g.create_group(f"{n:06d}"))


def test_recorded_surface_from_snapshots(tmp_path):
    p = tmp_path / "run.h5"
    frames = [(0.0, [3.0] * 8), (1.0, [6.0] * 4 + [9.0] * 4)]
    _snapshot_file(p, frames)
    src = RecordedSurface(p, _cols())
    np.testing.assert_allclose(src(0.5)[:, 0], 3.0)
    np.testing.assert_allclose(src(1.0)[:, 0], [6.0] * 4 + [9.0] * 4)


@pytest.mark.parametrize("source", ["synthetic", "run"])
def test_sensor_cli_feeds_the_service(pile_lockstep, tmp_path, source):
    arg = "synthetic"
    if source == "run":
        arg = str(tmp_path / "run.h5")
        _snapshot_file(arg, [(0.0, [6.0] * 8)])
    with GranromClient(pile_lockstep.conn(), realtime=False) as c:
        c.wait_alive()
        c.step(1)                                   # so the sensor can learn the grid from out/surface
        proc = subprocess.Popen([GRANROM, "client", "sensor", "--from", arg, "--rate", "20", "--duration", "20",
                                 *pile_lockstep.cli_conn()], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            # the service keeps the last sensed surface (lockstep), so wait for this sensor's own map
            if source == "run":
                mine = lambda o: np.allclose(o.data, 6.0)  # noqa: E731
            else:
                mine = lambda o: o.data.max() > o.data.min()  # noqa: E731  (a heap, not flat)
            deadline = time.monotonic() + 20
            got = None
            while time.monotonic() < deadline:
                c.step(1)
                s = c.latest("surface")
                if s.flags & wire.FLAG_SENSOR_SURFACE and mine(s):
                    got = s
                    break
                time.sleep(0.05)
            assert got is not None, "the service never used this sensor's surface"
            if source == "run":
                # every column's surface is 6 m: the voxels under it are occupied (centres below 6 m)
                dens = c.latest("density").data
                zc = got.origin[2] + (np.arange(dens.shape[2]) + 0.5) * got.spacing[2]
                assert ((dens > 0) == (zc < 6.0)[None, None, :]).all()
        finally:
            proc.terminate()
            out, err = proc.communicate(timeout=10)
        assert "columns (from the service's out/density)" in out, out + err
