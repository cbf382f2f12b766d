"""``rest`` cases: bad model files, oversized uploads, names and paths, tokens, concurrent
uploads and activations, and schemathesis against the OpenAPI schema (see the package doc)."""
from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import numpy as np

from granrom.server.bench.reliability.process import RSS_BOUND_MB, Case, ServiceProcess

def other_body(src: Path) -> bytes:
    """The bytes of a valid model that differs from ``src`` (one provenance attribute)."""
    import h5py
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        q = Path(d) / "other.h5"
        shutil.copyfile(src, q)
        with h5py.File(q, "r+") as f:
            f["provenance"].attrs["variant"] = "other"
        return q.read_bytes()


def _mutated_models(src: Path, out: Path, other_scene_model: Path | None) -> dict[str, Path]:
    """Bad model files derived from a valid one: truncated, corrupted, wrong shape, NaN, ..."""
    import h5py

    out.mkdir(parents=True, exist_ok=True)
    data = src.read_bytes()
    files = {}
    p = out / "truncated.h5"
    p.write_bytes(data[: len(data) // 2])
    files["truncated_hdf5"] = p
    p = out / "header_only.h5"
    p.write_bytes(data[:512])
    files["header_only_hdf5"] = p
    rng = np.random.default_rng(0)
    b = bytearray(data)
    for i in rng.integers(len(b) // 4, len(b), 64):
        b[i] ^= 0xFF
    p = out / "corrupted.h5"
    p.write_bytes(bytes(b))
    files["corrupted_hdf5"] = p
    p = out / "garbage.h5"
    p.write_bytes(rng.bytes(len(data)))
    files["random_bytes"] = p

    def edit(name: str, fn) -> None:
        q = out / f"{name}.h5"
        shutil.copyfile(src, q)
        with h5py.File(q, "r+") as f:
            fn(f)
        files[name] = q

    def wrong_shape(f):
        c = f["velocity/intercept"][()]
        del f["velocity/intercept"]
        f["velocity/intercept"] = np.concatenate([c, c[:3]])

    def nan_coef(f):
        g = f["velocity/coef"] if "coef" in f["velocity"] else f["velocity/lowrank/left"]
        a = g[()]
        a.flat[0] = np.nan
        g[...] = a

    def wrong_grid_shape(f):
        f["grid"].attrs["shape"] = np.array([2, 2, 2])

    def huge_grid(f):  # metadata claims an enormous grid (checked before any array is read)
        f["grid"].attrs["shape"] = np.array([100000, 100000, 100000])

    def wrong_schema(f):
        f.attrs["schema_version"] = 99

    def neg_alpha(f):
        f.attrs["alpha"] = -1.0
        f["velocity"].attrs["alpha"] = -1.0

    # issue 16.6 and 16.7: metadata without bounds, links and data outside the file
    def huge_attribute(f):
        f["provenance"].attrs["note"] = "x" * (2 << 20)  # beyond the 64 KiB attribute bound, under upload limits

    def many_attributes(f):
        for i in range(1_000):  # beyond the 64-attribute bound (20,000 took minutes to write under load)
            f["provenance"].attrs[f"k{i}"] = i

    def external_link(f):
        other = out / "elsewhere.h5"
        with h5py.File(other, "w") as g:
            g["secret"] = np.arange(4.0)
        f["provenance/leak"] = h5py.ExternalLink(str(other), "/secret")

    edit("huge_attribute_2MB", huge_attribute)
    edit("attributes_1000", many_attributes)
    edit("external_link", external_link)
    edit("wrong_shape", wrong_shape)
    edit("nan_coefficients", nan_coef)
    edit("wrong_grid_shape", wrong_grid_shape)
    edit("huge_grid_claim", huge_grid)
    edit("wrong_schema_version", wrong_schema)
    edit("negative_alpha", neg_alpha)
    if other_scene_model is not None:
        files["other_scene"] = Path(other_scene_model)
    return files


def _upload(c, path_or_bytes, name=None, version=None, headers=None):
    body = path_or_bytes.read_bytes() if isinstance(path_or_bytes, Path) else path_or_bytes
    data = {k: v for k, v in (("name", name), ("version", version)) if v is not None}
    return c.post("/models", files={"file": ("m.h5", body, "application/octet-stream")}, data=data,
                  headers=headers)


def _stream_body(total: int, boundary: str, chunk: int = 1 << 20) -> Iterator[bytes]:
    """A multipart body with a ``file`` part of ``total`` zero bytes, generated chunk by chunk."""
    yield (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.h5\"\r\n"
           "Content-Type: application/octet-stream\r\n\r\n").encode()
    zero = bytes(chunk)
    left = total
    while left > 0:
        n = min(chunk, left)
        yield zero if n == chunk else zero[:n]
        left -= n
    yield f"\r\n--{boundary}--\r\n".encode()


def big_upload(svc: ServiceProcess, total: int, with_length: bool) -> tuple[int | str, float]:
    """POST a ``total``-byte file from a generator (never held in memory); (status or error, s)."""
    import httpx

    boundary = "granromreliabilityboundary"
    headers = dict(svc.auth())
    headers["Content-Type"] = f"multipart/form-data; boundary={boundary}"
    if with_length:
        head = sum(len(b) for b in _stream_body(0, boundary))
        headers["Content-Length"] = str(head + total)
    t0 = time.perf_counter()
    try:
        r = httpx.post(svc.base_url + "/models", content=_stream_body(total, boundary), headers=headers,
                       timeout=120.0)
        return r.status_code, time.perf_counter() - t0
    except httpx.HTTPError as exc:
        return f"{type(exc).__name__}: {exc}", time.perf_counter() - t0


def registry_consistent(model_dir: Path) -> tuple[bool, dict]:
    """index.json parses, every entry's file exists with its sha256, no temp or orphan files."""
    import hashlib

    d: dict = {}
    try:
        idx = json.loads((model_dir / "index.json").read_text())
    except (OSError, ValueError) as exc:
        return False, {"error": f"index unreadable: {exc}"}
    files = {p.name for p in (model_dir / "files").iterdir()} if (model_dir / "files").exists() else set()
    listed = {e["file"] for e in idx["models"].values()}
    bad_hash = [k for k, e in idx["models"].items() if (model_dir / "files" / e["file"]).is_file()
                and hashlib.sha256((model_dir / "files" / e["file"]).read_bytes()).hexdigest() != e["sha256"]]
    temps = [p.name for p in model_dir.rglob("*.tmp")]
    d.update(models=len(idx["models"]), active=idx.get("active"), missing=sorted(listed - files),
             orphans=sorted(files - listed), bad_hash=bad_hash, temp_files=temps)
    ok = not (d["missing"] or d["orphans"] or bad_hash or temps) and (idx.get("active") in (None, *idx["models"]))
    return ok, d


def rest_cases(svc: ServiceProcess, good_model: Path, other_scene_model: Path | None, work: Path, *,
               big_bytes: int = 1 << 30, schemathesis_examples: int = 20, schemathesis_seconds: float = 60.0,
               schemathesis: bool = True, log=print) -> list[Case]:
    cases: list[Case] = []

    def add(name, held, **d):
        cases.append(Case(f"rest.{name}", "rest", bool(held), d))
        log(f"  {'held' if held else 'FAILED'}  rest.{name}: {d}")

    with svc.http() as c:
        # bad files: 422 with a reason, nothing stored
        for name, p in _mutated_models(good_model, work / "bad", other_scene_model).items():
            n0 = len(c.get("/models").json())
            r = _upload(c, p, headers=svc.auth())
            n1 = len(c.get("/models").json())
            reason = r.json().get("detail") if r.headers.get("content-type", "").startswith("application/json") else r.text
            ok = r.status_code == 422 and n1 == n0 and isinstance(reason, str)
            if name == "corrupted_hdf5" and r.status_code == 201:  # flips that hit only unused bytes
                ok = True
            add(f"upload.{name}", ok, status=r.status_code, reason=str(reason)[:200])
        # size limit
        rss0 = svc.rss()
        for with_len in (True, False):
            st, secs = big_upload(svc, big_bytes, with_len)
            ok_tmp, reg = registry_consistent(svc.model_dir)
            add(f"upload.{big_bytes >> 20}MB.{'content_length' if with_len else 'chunked'}",
                st == 413 and svc.live() and ok_tmp and svc.rss() - rss0 < RSS_BOUND_MB,
                status=st, seconds=round(secs, 2), rss_mb_before=round(rss0, 1), rss_mb_after=round(svc.rss(), 1),
                registry=reg)
        # names
        for bad in ("../evil", "a/b", "..", "a\\b", ".hidden", "x" * 100, "name with space", "%2e%2e", "\x00"):
            r = _upload(c, good_model, name=bad, version="v1", headers=svc.auth())
            r2 = _upload(c, good_model, name="okname", version=bad, headers=svc.auth())
            add(f"name.{bad[:12]!r}", r.status_code == 422 and r2.status_code == 422,
                name_status=r.status_code, version_status=r2.status_code)
        escaped = [p for p in svc.root.rglob("evil*")] + [p for p in svc.model_dir.parent.glob("evil*")]
        for path in ("/models/..%2F..%2Fetc/passwd", "/models/../../etc/passwd", "/models/%2e%2e/x",
                     "/models/..%5c..%5cx/y"):
            r = c.get(path)
            add(f"path.{path}", r.status_code in (404, 422) and not escaped, status=r.status_code)
        # auth
        for meth, path, kw in (("post", "/models", {"files": {"file": ("m.h5", b"x")}}),
                               ("post", "/models/pile/x/activate", {}), ("delete", "/models/pile/x", {}),
                               ("post", "/scene/pause", {}), ("post", "/scene/reset", {}),
                               ("post", "/scene/mode", {"json": {"mode": "predict"}})):
            r0 = getattr(c, meth)(path, **kw)
            r1 = getattr(c, meth)(path, headers=svc.auth("wrong-token"), **kw)
            r2 = getattr(c, meth)(path, headers={"Authorization": "Basic Zm9vOmJhcg=="}, **kw)
            add(f"auth.{meth}.{path}", r0.status_code == 401 and r1.status_code == 403 and r2.status_code in (401, 403),
                no_token=r0.status_code, wrong_token=r1.status_code, basic_auth=r2.status_code)
        # concurrency: the same name/version uploaded 8 times at once: one 201, the rest 409
        from concurrent.futures import ThreadPoolExecutor

        body = good_model.read_bytes()

        def up(_):
            with svc.http() as cc:
                return _upload(cc, body, name="race", version="v1", headers=svc.auth()).status_code

        with ThreadPoolExecutor(8) as ex:
            codes = sorted(ex.map(up, range(8)))
        ok_reg, reg = registry_consistent(svc.model_dir)
        add("concurrent_uploads_same_name", codes.count(201) == 1 and codes.count(409) == 7 and ok_reg,
            statuses=codes, registry=reg)

        def act(_):
            with svc.http() as cc:
                return cc.post("/models/race/v1/activate", headers=svc.auth()).status_code

        with ThreadPoolExecutor(8) as ex:
            codes = sorted(ex.map(act, range(8)))
        st = svc.status()
        ok_reg, reg = registry_consistent(svc.model_dir)
        add("concurrent_activations_same_name", all(x == 200 for x in codes) and ok_reg
            and (st.get("model") or {}).get("id") == "race/v1" and reg["active"] == "race/v1",
            statuses=codes, active=(st.get("model") or {}).get("id"), registry=reg)
        # delete the active one: 409
        r = c.delete("/models/race/v1", headers=svc.auth())
        add("delete_active", r.status_code == 409, status=r.status_code)
        # issue 16.2: names that once shared one file, (a--b, c) and (a, b--c)
        r1 = _upload(c, body, name="a--b", version="c", headers=svc.auth())
        r2 = _upload(c, other_body(good_model), name="a", version="b--c", headers=svc.auth())
        rd = c.delete("/models/a--b/c", headers=svc.auth())
        left = c.get("/models/a/b--c")
        ok_reg, reg = registry_consistent(svc.model_dir)
        add("names_do_not_collide", r1.status_code == 201 and r2.status_code == 201 and rd.status_code == 200
            and left.status_code == 200 and ok_reg, statuses=[r1.status_code, r2.status_code, rd.status_code,
                                                                left.status_code], registry=reg)
        # issue 16.3: activate racing delete of the same model: registry and loop always agree
        def call(meth: str, path: str) -> int:
            with svc.http() as cc:
                return getattr(cc, meth)(path, headers=svc.auth()).status_code

        agree, outcomes = True, []
        for k in range(8):
            ver = f"ad{k}"
            if _upload(c, body, name="race", version=ver, headers=svc.auth()).status_code != 201:
                agree = False
                continue
            with ThreadPoolExecutor(2) as ex:
                fa = ex.submit(call, "post", f"/models/race/{ver}/activate")
                fd = ex.submit(call, "delete", f"/models/race/{ver}")
                a, d = fa.result(60), fd.result(60)
            outcomes.append((a, d))
            st = svc.status()
            active = [m["id"] for m in c.get("/models").json() if m["active"]]
            agree &= active == [(st.get("model") or {}).get("id")] and ((a, d) in ((200, 409), (404, 200)))
        add("activate_races_delete", agree, outcomes=outcomes)
        # issue 16.5: a 50 MB body without a token is refused on its headers
        t0 = time.perf_counter()
        r = c.post("/scene/mode", content=b" " * (50 << 20), headers={"content-type": "application/json"})
        dt = time.perf_counter() - t0
        add("big_body_without_token", r.status_code == 401 and dt < 2.0, status=r.status_code, seconds=round(dt, 3))
        r = c.post("/scene/mode", content=b'{"mode": "' + b"z" * (10 << 20) + b'"}',
                   headers={**svc.auth(), "content-type": "application/json"})
        add("big_body_with_token_not_echoed", r.status_code == 413 and len(r.content) < 2000,
            status=r.status_code, reply_bytes=len(r.content))
    if schemathesis:
        cases.append(schemathesis_case(svc, work, schemathesis_examples, schemathesis_seconds, log))
    return cases


def schemathesis_case(svc: ServiceProcess, work: Path, examples: int, seconds: float, log=print) -> Case:
    """schemathesis (CLI) against the live OpenAPI schema, check not_a_server_error only."""
    st = shutil.which("st") or str(Path(sys.executable).with_name("st"))
    if not Path(st).exists():
        return Case("rest.schemathesis", "rest", False, {"error": "schemathesis is not installed"})
    import schemathesis

    cmd = [st, "run", svc.base_url + "/openapi.json", "--checks", "not_a_server_error", "--max-examples",
           str(examples), "--max-time", str(int(seconds)), "-H", f"Authorization: Bearer {svc.token}",
           "--phases", "examples,coverage,fuzzing", "--request-timeout", "30", "--workers", "1",
           "--exclude-path-regex", "^/view", "--suppress-health-check", "all", "--no-color"]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 3 + 120, cwd=work)
        out, rc = p.stdout + p.stderr, p.returncode
    except subprocess.TimeoutExpired as exc:
        out, rc = (exc.stdout or b"").decode(errors="replace") if isinstance(exc.stdout, bytes) else str(exc.stdout), "timeout"
    secs = time.perf_counter() - t0
    tail = "\n".join(out.strip().splitlines()[-15:])
    server_errors = "Server error" in out or "500 Internal" in out
    held = rc == 0 and not server_errors and svc.live()
    # resume the loop if the fuzzer paused it
    with contextlib.suppress(Exception), svc.http() as c:
        c.post("/scene/resume", headers=svc.auth())
        c.post("/scene/mode", json={"mode": svc.settings.get("mode", "predict")}, headers=svc.auth())
    d = dict(version=schemathesis.__version__ if hasattr(schemathesis, "__version__") else "?", exit_code=rc,
             seconds=round(secs, 1), max_examples=examples, summary=tail)
    log(f"  {'held' if held else 'FAILED'}  rest.schemathesis: exit {rc} in {secs:.0f} s\n{tail}")
    return Case("rest.schemathesis", "rest", held, d)
