"""The fast cases of ``granrom bench reliability`` against a real ``granrom serve`` subprocess.

No timing assertions: each case asserts that the service stayed up, that bad input was rejected,
counted and reported, that the registry stayed consistent, etc. (``Case.held``).
"""
import errno
import io

import pytest

from granrom.core import wire
from granrom.server.bench import reliability as rel
from granrom.server.testing import connect_client

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]  # a real granrom serve per case, floods and kills


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    from granrom.server.testing import make_test_model

    d = tmp_path_factory.mktemp("models")
    return make_test_model(d / "pile.h5"), make_test_model(d / "blade.h5", scene="blade")


@pytest.fixture(scope="module")
def svc(tmp_path_factory, models):
    s = rel.ServiceProcess(tmp_path_factory.mktemp("svc"), models[0], max_upload_bytes=4 << 20)
    s.start()
    yield s
    s.stop()


def _show(cases):
    return [(c.name, c.detail) for c in cases if not c.held]


def test_zenoh_bad_inputs_rejected_counted_reported(svc, models):
    from granrom.core.rom.modelfile import load_model
    from granrom.server.modelinfo import allowed_ranges

    m = load_model(models[0])
    L = connect_client(wire.Keys(), svc.endpoint, keys=rel.LISTEN_KEYS, keep=8192)
    try:
        cases = []
        for only in ("bad_magic", "truncated_data", "height_map.nan", "wrong_grid", "control.nan",
                     "control.huge", "unknown_name", "in_foo"):
            cases += rel.zenoh_input_cases(svc, L, m.grid, m.control_names, allowed_ranges(m, 2.0, {}),
                                           seconds_60hz=0.2, seconds_flood=0.2, only=only, log=lambda *a: None)
    finally:
        L.close()
    assert len(cases) >= 16
    assert all(c.held for c in cases), _show(cases)
    assert all(c.detail["rejected"] >= 1 and c.detail["reason"] for c in cases)


def test_rest_bad_uploads_names_auth_and_races(svc, models, tmp_path):
    cases = rel.rest_cases(svc, models[0], models[1], tmp_path, big_bytes=16 << 20, schemathesis_examples=0,
                           log=lambda *a: None, schemathesis=False)
    names = {c.name for c in cases}
    assert {"rest.upload.truncated_hdf5", "rest.upload.nan_coefficients", "rest.upload.other_scene",
            "rest.concurrent_uploads_same_name", "rest.concurrent_activations_same_name"} <= names
    assert any(n.startswith("rest.upload.16MB.chunked") for n in names)
    assert all(c.held for c in cases), _show(cases)


def test_client_vanishing_mid_stream(svc):
    c = rel.fault_client_vanishes(svc, log=lambda *a: None)
    assert c.held, c.detail


def test_sigkill_during_upload_and_activation_restores_registry(tmp_path, models):
    cases = rel.fault_sigkill(tmp_path, models[0], log=lambda *a: None, delays=(0.05,))
    assert all(c.held for c in cases), _show(cases)


def test_campaign_worker_killed_resumes_complete(tmp_path):
    c = rel.fault_campaign_worker(tmp_path, n_runs=4, log=lambda *a: None)
    assert c.held, c.detail


def test_registry_disk_full_is_a_storage_error(tmp_path, models, monkeypatch):
    """In-process variant of the disk-full fault: the write fails with ENOSPC."""
    from granrom.server.registry import Registry, StorageError

    reg = Registry(tmp_path / "reg", "pile")

    class Full(io.BytesIO):
        def read(self, n=-1):
            raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(StorageError, match="No space"):
        reg.store_stream(Full(), "pile", "v1")
    assert reg.list() == [] and not list((tmp_path / "reg").glob(".upload-*"))
    e = reg.store_path(models[0], "pile", "v1")
    real = rel.registry_consistent
    ok, d = real(tmp_path / "reg") if (tmp_path / "reg" / "index.json").exists() else (True, {})
    assert ok, d
    monkeypatch.setattr("granrom.server.registry.atomic_write_bytes",
                        lambda *a, **k: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")))
    with pytest.raises(StorageError):
        reg.set_active(e["name"], e["version"])
    assert reg.active is None


def test_chunked_upload_over_the_limit_is_413_in_process(tmp_path):
    from granrom.server.testing import ServiceHarness

    with ServiceHarness(tmp_path, zenoh=False, zenoh_client=False, max_upload_bytes=1 << 20) as h:
        def gen():
            yield b"--b\r\nContent-Disposition: form-data; name=\"file\"; filename=\"x.h5\"\r\n\r\n"
            for _ in range(8):
                yield bytes(1 << 20)
            yield b"\r\n--b--\r\n"
        r = h.client.post("/models", content=gen(), headers={"Content-Type": "multipart/form-data; boundary=b"})
        assert r.status_code == 413
        assert h.client.get("/health/live").status_code == 200
