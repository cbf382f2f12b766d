"""Model management over REST: validation before storing, immutability, auth, persistence."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from granrom.server.registry import Registry, RegistryError
from granrom.server.settings import Settings
from granrom.server.testing import ServiceHarness

TOKEN = "s3cret"


def _upload(h, path_or_bytes, name=None, version=None, headers=None):
    data = path_or_bytes if isinstance(path_or_bytes, bytes) else path_or_bytes.read_bytes()
    form = {k: v for k, v in (("name", name), ("version", version)) if v}
    return h.client.post("/models", files={"file": ("m.h5", data)}, data=form, headers=h.auth() if headers is None else headers)


@pytest.fixture
def api(tmp_path, model_files):
    with ServiceHarness(tmp_path, lockstep=True, model=model_files["pile"], token=TOKEN,
                        max_upload_bytes=2_000_000, zenoh_client=False) as h:
        yield h


def _nan_model(src, dst):
    dst.write_bytes(src.read_bytes())
    with h5py.File(dst, "r+") as f:
        ds = f["velocity/intercept"]
        a = ds[...]
        a[0] = np.nan
        ds[...] = a
    return dst


def test_upload_get_activate_delete(api, model_files):
    h = api
    r = _upload(h, model_files["pile2"], "pile", "v2")
    assert r.status_code == 201, r.text
    e = r.json()
    assert e["id"] == "pile/v2" and len(e["sha256"]) == 64 and e["size"] == model_files["pile2"].stat().st_size
    assert e["scene"] == "pile" and "outlet_velocity" in e["envelope"] and "velocity" in e["scores"]
    assert h.client.get("/models/pile/v2").json()["sha256"] == e["sha256"]
    ids = {m["id"]: m["active"] for m in h.client.get("/models").json()}
    assert ids["pile/v2"] is False and sum(ids.values()) == 1
    r = h.client.post("/models/pile/v2/activate", headers=h.auth())
    assert r.status_code == 200 and r.json()["active_from_tick"] == 1
    old = [m["id"] for m in h.client.get("/models").json() if not m["active"]][0]
    r = h.client.delete("/models/pile/v2", headers=h.auth())
    assert r.status_code == 409 and "active" in r.json()["detail"]
    n, v = old.split("/")
    assert h.client.delete(f"/models/{n}/{v}", headers=h.auth()).status_code == 200
    assert h.client.get(f"/models/{n}/{v}").status_code == 404


def test_duplicate_version_409(api, model_files):
    assert _upload(api, model_files["pile2"], "pile", "v2").status_code == 201
    r = _upload(api, model_files["pile"], "pile", "v2")
    assert r.status_code == 409 and "immutable" in r.json()["detail"]


@pytest.mark.parametrize("kind", ["garbage", "truncated", "nan", "other_scene", "bad_name"])
def test_bad_uploads_422_with_reason(api, model_files, tmp_path, kind):
    src = model_files["pile2"]
    name, version, reason = "pile", "bad", "invalid model file"
    if kind == "garbage":
        data = b"this is not hdf5" * 100
    elif kind == "truncated":
        data = src.read_bytes()[: src.stat().st_size // 2]
    elif kind == "nan":
        data = _nan_model(src, tmp_path / "nan.h5").read_bytes()
        reason = "finite"
    elif kind == "other_scene":
        data = model_files["blade"].read_bytes()
        reason = "scene"
    else:
        data, name, reason = src.read_bytes(), "../etc", "invalid model name"
    r = _upload(api, data, name, version)
    assert r.status_code == 422, r.text
    assert reason in r.json()["detail"]
    assert "bad" not in {m["version"] for m in api.client.get("/models").json()}
    assert not list((api.root / "registry").glob(".upload-*"))


def test_upload_size_limit_413(api):
    r = _upload(api, b"\0" * 2_100_000, "pile", "big")
    assert r.status_code == 413


def test_token_required_for_changes(api, model_files):
    h = api
    assert _upload(h, model_files["pile2"], "pile", "v9", headers={}).status_code == 401
    assert _upload(h, model_files["pile2"], "pile", "v9",
                   headers={"Authorization": "Bearer nope"}).status_code == 403
    assert h.client.post("/scene/reset").status_code == 401
    assert h.client.post("/scene/pause", headers={"Authorization": "Bearer nope"}).status_code == 403
    # reads stay open
    assert h.client.get("/models").status_code == 200 and h.client.get("/status").status_code == 200


def test_registry_and_active_model_survive_restart(tmp_path, model_files):
    with ServiceHarness(tmp_path, lockstep=True, model=model_files["pile"], zenoh_client=False) as h:
        assert _upload(h, model_files["pile2"], "pile", "v2").status_code == 201
        assert h.client.post("/models/pile/v2/activate").status_code == 200
    with ServiceHarness(tmp_path, lockstep=True, model=None, zenoh_client=False) as h:
        st = h.client.get("/status").json()
        assert st["model"]["id"] == "pile/v2" and st["ready"]
        assert len(h.client.get("/models").json()) == 2


def test_starts_without_model_not_ready(tmp_path):
    with ServiceHarness(tmp_path, lockstep=True, model=None, zenoh_client=False) as h:
        r = h.client.get("/health/ready")
        assert r.status_code == 503
        assert r.json()["model_active"] is False and "no model is active" in r.json()["reason"]
        assert h.client.get("/health/live").status_code == 200


def test_registry_index_is_atomic_and_validates(tmp_path, model_files):
    reg = Registry(tmp_path / "r", "pile")
    e = reg.store_path(model_files["pile"], "pile", "a")
    assert (tmp_path / "r" / "files" / e["file"]).is_file()
    (tmp_path / "r" / ".upload-x.tmp").write_bytes(b"partial")
    reg2 = Registry(tmp_path / "r", "pile")  # reopen: index read back, stale temp removed
    assert [m["id"] for m in reg2.list()] == ["pile/a"]
    assert not (tmp_path / "r" / ".upload-x.tmp").exists()
    with pytest.raises(RegistryError, match="scene"):
        reg2.store_path(model_files["blade"], "blade", "a")


def test_non_loopback_bind_needs_token():
    with pytest.raises(ValueError, match="non-loopback"):
        Settings(host="0.0.0.0")
    assert Settings(host="0.0.0.0", token="x").host == "0.0.0.0"
    assert Settings(host="::1").host == "::1"


def test_settings_from_env_and_file(tmp_path, monkeypatch):
    monkeypatch.setenv("GRANROM_PORT", "8123")
    monkeypatch.setenv("GRANROM_ZENOH_LISTEN", '["tcp/127.0.0.1:9999"]')
    p = tmp_path / "s.toml"
    p.write_text('scene = "blade"\nwatchdog_action = "zero"\n')
    s = Settings.load(p, lockstep=True, host=None)
    assert (s.port, s.scene, s.watchdog_action, s.lockstep) == (8123, "blade", "zero", True)
    assert s.zenoh_listen == ["tcp/127.0.0.1:9999"] and s.zenoh_multicast is False
    with pytest.raises(ValueError):
        Settings(zenoh_mode="client")


def test_chunked_upload_over_limit_413(api):
    # no Content-Length: the registry counts the bytes while copying
    from granrom.server.registry import Registry, TooLarge
    import io

    reg = Registry(api.root / "r2", "pile", max_bytes=1000)
    with pytest.raises(TooLarge):
        reg.store_stream(io.BytesIO(b"\0" * 5000), "pile", "x")
    assert not list((api.root / "r2").glob(".upload-*"))


def test_status_and_models_have_a_schema_and_replies_pass_through(api):
    """/status and /models are described in OpenAPI by pydantic models; a reply is the service's
    dict unchanged (extra fields allowed, nothing added)."""
    h = api
    schema = h.client.get("/openapi.json").json()
    ok = schema["paths"]["/status"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert ok == {"$ref": "#/components/schemas/Status"}
    lst = schema["paths"]["/models"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert lst["items"] == {"$ref": "#/components/schemas/ModelEntry"}
    props = schema["components"]["schemas"]["Status"]["properties"]
    assert {"tick", "work_ms", "inputs", "watchdog", "zenoh"} <= set(props)
    st = h.client.get("/status").json()
    assert set(st) == set(h.service.status())
    assert h.client.get("/models").json() == h.service.registry.list()


def test_names_that_looked_alike_do_not_share_a_file(tmp_path, model_files):
    """Issue 16.2: (a--b, c) and (a, b--c) were one file; deleting one removed the other's."""
    reg = Registry(tmp_path / "reg", "pile")
    e1 = reg.store_path(model_files["pile"], "a--b", "c")
    e2 = reg.store_path(model_files["pile2"], "a", "b--c")
    assert e1["file"] != e2["file"]
    assert reg.path_of("a--b", "c").read_bytes() == model_files["pile"].read_bytes()
    assert reg.path_of("a", "b--c").read_bytes() == model_files["pile2"].read_bytes()
    reg.delete("a--b", "c")
    assert reg.path_of("a", "b--c").read_bytes() == model_files["pile2"].read_bytes()


def test_same_content_twice_is_one_file_removed_with_its_last_entry(tmp_path, model_files):
    reg = Registry(tmp_path / "reg", "pile")
    e1 = reg.store_path(model_files["pile"], "p", "1")
    e2 = reg.store_path(model_files["pile"], "p", "2")
    assert e1["file"] == e2["file"] == f"{e1['sha256']}.h5"
    reg.delete("p", "1")
    assert reg.path_of("p", "2").is_file()
    reg.delete("p", "2")
    assert list((tmp_path / "reg" / "files").glob("*.h5")) == []


def test_unindexed_files_are_removed_at_start(tmp_path, model_files):
    """Issue 16.9: a kill -9 between storing the file and writing the index left a file that
    stayed forever; it was never acknowledged, so the next start removes it."""
    root = tmp_path / "reg"
    reg = Registry(root, "pile")
    kept = reg.store_path(model_files["pile"], "p", "1")
    orphan = root / "files" / ("0" * 64 + ".h5")
    orphan.write_bytes(model_files["pile2"].read_bytes())
    legacy_orphan = root / "files" / "q--1.h5"
    legacy_orphan.write_bytes(b"x")
    reg2 = Registry(root, "pile")
    assert sorted(reg2.orphans_removed) == sorted([orphan.name, legacy_orphan.name])
    assert not orphan.exists() and reg2.path_of("p", "1").name == kept["file"]


def test_index_copies_bounded_provenance(tmp_path, model_files):
    """Issue 16.6: the index (and GET /models) copies at most 4 KiB per provenance value."""
    p = tmp_path / "big.h5"
    p.write_bytes(model_files["pile"].read_bytes())
    with h5py.File(p, "r+") as f:
        f["provenance"].attrs["note"] = "y" * 60_000  # within the file limit, beyond the index's
    reg = Registry(tmp_path / "reg", "pile")
    e = reg.store_path(p, "p", "1")
    assert e["provenance"]["note"].startswith("<") and "not indexed" in e["provenance"]["note"]
    assert (tmp_path / "reg" / "index.json").stat().st_size < 50_000


def test_delete_waits_for_an_activation(api, model_files):
    """Issue 16.3: activate racing delete of the same model. One lock over the whole activation:
    the delete either runs first (activate: 404, nothing swapped) or after (409: active)."""
    import threading

    h = api
    for k in range(6):
        ver = f"r{k}"
        assert _upload(h, model_files["pile2"] if k % 2 else model_files["pile"], "pile", ver).status_code == 201
        res = {}

        def act():
            res["a"] = h.client.post(f"/models/pile/{ver}/activate", headers=h.auth()).status_code

        t = threading.Thread(target=act)
        t.start()
        res["d"] = h.client.delete(f"/models/pile/{ver}", headers=h.auth()).status_code
        t.join(60)
        st = h.client.get("/status").json()
        ids = [m["id"] for m in h.client.get("/models").json()]
        active = [m["id"] for m in h.client.get("/models").json() if m["active"]]
        if res["d"] == 200:
            assert res["a"] == 404 and f"pile/{ver}" not in ids
        else:
            assert res["d"] == 409 and res["a"] == 200
        assert active == [st["model"]["id"]]  # registry and loop agree


class _Counting:
    """A streamed request body of ``total`` bytes that counts what the server pulled."""

    def __init__(self, total: int, chunk: int = 1 << 16, head: bytes = b"") -> None:
        self.total, self.chunk, self.head, self.sent = total, chunk, head, 0

    def __iter__(self):
        if self.head:
            self.sent += len(self.head)
            yield self.head
        while self.sent < self.total:
            n = min(self.chunk, self.total - self.sent)
            self.sent += n
            yield b" " * n


def test_refused_before_the_body_is_read(api):
    """Issue 16.5: the token and the declared size are checked on the headers; a 50 MB body
    without a token, or a 200 MB upload, is refused without being read (or spooled)."""
    h = api
    body = _Counting(50 << 20, head=b'{"mode": "')
    r = h.client.post("/scene/mode", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 401 and body.sent < (1 << 20)
    up = _Counting(200 << 20)
    r = h.client.post("/models", content=up, headers={"content-type": "multipart/form-data; boundary=x"})
    assert r.status_code == 401 and up.sent < (1 << 20)
    # with the token, a declared size over the route's limit: 413 before reading
    r = h.client.post("/scene/mode", content=b"x" * 200_000, headers={**h.auth(), "content-type": "application/json"})
    assert r.status_code == 413 and "limit" in r.json()["detail"]
    # ... and a chunked JSON body over the limit is cut off while it streams (the test
    # transport drains the rest of the generator itself, so only the status is checked)
    body = _Counting(10 << 20, head=b'{"mode": "')
    r = h.client.post("/scene/mode", content=body, headers={**h.auth(), "content-type": "application/json"})
    assert r.status_code == 413
    assert h.client.get("/health/live").status_code == 200


def test_validation_errors_do_not_echo_large_inputs(api):
    h = api
    r = h.client.post("/scene/mode", json={"mode": "z" * 50_000}, headers=h.auth())
    assert r.status_code == 422 and len(r.content) < 2_000
    (err,) = r.json()["detail"]
    assert err["loc"] == ["body", "mode"] and "not echoed" in err["input"]
    r = h.client.post("/scene/mode", json={"mode": "fast"}, headers=h.auth())
    assert r.status_code == 422 and r.json()["detail"][0]["input"] == "fast"


def test_api_docs_work_offline(api):
    """Issue 16.9: /docs loaded Swagger UI from a CDN (blank without internet); its assets are
    served by the service itself now."""
    import re

    h = api
    page = h.client.get("/docs")
    assert page.status_code == 200
    urls = re.findall(r"""(?:src|href)=['"]([^'"]+)['"]""", page.text)
    assert urls and not [u for u in urls if u.startswith(("http://", "https://", "//"))]
    for u in urls:
        r = h.client.get(u)
        assert r.status_code == 200 and len(r.content) > 100, u
    assert h.client.get("/redoc").status_code == 200
    assert h.client.get("/openapi.json").json()["info"]["title"] == "granrom service"
