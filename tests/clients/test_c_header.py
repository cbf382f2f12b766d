"""clients/granrom_wire.h: a tiny C program decodes payloads the service produced."""
from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

import granrom.clients as clients_pkg
from granrom.core import wire

HEADER = Path(clients_pkg.__file__).resolve().parent / "granrom_wire.h"

PROGRAM = r"""
#include <stdio.h>
#include <stdlib.h>
#include "granrom_wire.h"

int main(int argc, char **argv) {
    if (argc < 2) return 11;
    FILE *f = fopen(argv[1], "rb");
    if (!f) return 10;
    static uint8_t buf[1 << 22];
    size_t n = fread(buf, 1, sizeof buf, f);
    fclose(f);
    grnm_header h;
    const uint8_t *data;
    int err = grnm_decode(buf, n, &h, &data);
    if (err) { printf("error %d %s\n", err, grnm_strerror(err)); return 1; }
    double sum = 0, first = 0, last = 0;
    uint64_t count = grnm_count(&h);
    for (uint64_t i = 0; i < count; ++i) {
        double v = grnm_get(&h, data, i);
        sum += v;
        if (i == 0) first = v;
        last = v;
    }
    printf("dtype %u ndim %u shape %u %u %u %u tick %llu seq %llu flags %u bytes %u\n", h.dtype, h.ndim,
           h.shape[0], h.shape[1], h.shape[2], h.shape[3], (unsigned long long)h.tick,
           (unsigned long long)h.control_seq, h.flags, h.data_bytes);
    printf("time %.17g origin %.9g %.9g %.9g spacing %.9g %.9g %.9g\n", h.sim_time, h.origin[0], h.origin[1],
           h.origin[2], h.spacing[0], h.spacing[1], h.spacing[2]);
    printf("sum %.17g first %.17g last %.17g\n", sum, first, last);
    return 0;
}
"""


@pytest.fixture(scope="module")
def decoder(tmp_path_factory):
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        pytest.skip("no C compiler (gcc) on PATH")
    d = tmp_path_factory.mktemp("cwire")
    (d / "main.c").write_text(PROGRAM)
    exe = d / "decode"
    r = subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O1", "-I", str(HEADER.parent),
                        str(d / "main.c"), "-o", str(exe)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return exe


def _run(exe, payload: bytes, tmp_path, name="p.bin") -> list[str]:
    p = tmp_path / name
    p.write_bytes(payload)
    r = subprocess.run([str(exe), str(p)], capture_output=True, text=True, timeout=10)
    return [r.returncode] + r.stdout.split()


def test_decodes_service_payloads(decoder, pile_lockstep, tmp_path):
    from granrom.clients.session import GranromClient

    import time

    import zenoh

    raw: dict[str, bytes] = {}
    with GranromClient(pile_lockstep.conn(), realtime=False) as c:
        c.wait_alive()
        # the service's own bytes, straight from zenoh
        sub = c.session.declare_subscriber(c.keys.key("out/*"), zenoh.handlers.RingChannel(32))
        try:
            c.send_control({"outlet_velocity": 0.25})
            c.step(1)
            deadline = time.monotonic() + 5
            while len(raw) < 3 and time.monotonic() < deadline:
                s = sub.try_recv()
                if s is None:
                    time.sleep(0.01)
                    continue
                k = str(s.key_expr).rsplit("/", 1)[-1]
                if k in ("velocity", "density", "surface"):
                    raw[k] = s.payload.to_bytes()
        finally:
            sub.undeclare()
    assert set(raw) == {"velocity", "density", "surface"}
    frames = {k: (None, v) for k, v in raw.items()}
    for key, (o, payload) in frames.items():
        f = wire.decode_array(payload)
        out = _run(decoder, payload, tmp_path, f"{key}.bin")
        assert out[0] == 0, out
        tok = out[1:]

        def val(name, k=1):
            i = tok.index(name) + 1
            return tok[i:i + k] if k > 1 else tok[i]

        assert int(val("dtype")) == wire.CODE_OF[f.data.dtype.str if f.data.dtype.itemsize > 1 else "|u1"]
        assert int(val("tick")) == f.tick and int(val("seq")) == f.control_seq
        assert int(val("flags")) == f.flags and int(val("bytes")) == f.data.nbytes
        assert [int(x) for x in val("shape", 4)] == list(f.data.shape) + [0] * (4 - f.data.ndim)
        assert float(val("time")) == f.sim_time
        a = f.data.astype(np.float64).reshape(-1)
        assert float(val("sum")) == pytest.approx(a.sum(), rel=1e-12, abs=1e-9)
        assert float(val("first")) == a[0] and float(val("last")) == a[-1]
        org = [float(x) for x in val("origin", 3)]
        assert [float(x) for x in val("spacing", 3)] == pytest.approx(list(f.spacing), rel=1e-6)
        assert org == pytest.approx(list(f.origin), rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("mutate,code", [
    (lambda b: b[:40], 1),
    (lambda b: b"XXXX" + b[4:], 2),
    (lambda b: b[:4] + b"\x02\x00" + b[6:], 3),
    (lambda b: b[:6] + b"\x09" + b[7:], 4),
    (lambda b: b[:-4], 7),
    # a shape whose element count wraps to 0 in 64 bits (2^16 in each of 4 dims) once passed
    (lambda b: b[:7] + bytes([4]) + (65536).to_bytes(4, "little") * 4 + b[24:52] + (0).to_bytes(4, "little") + b[56:80], 6),
    # 2^31 int32 elements: 2^33 bytes, beyond the 32-bit data_bytes
    (lambda b: b[:7] + bytes([1]) + (1 << 31).to_bytes(4, "little") + bytes(12) + b[24:52] + (0).to_bytes(4, "little") + b[56:80], 6),
    (lambda b: b[:32] + struct.pack("<d", float("nan")) + b[40:], 8),
    (lambda b: b[:68] + struct.pack("<f", float("inf")) + b[72:], 8),
])
def test_rejects_bad_payloads(decoder, tmp_path, mutate, code):
    good = wire.encode_array(np.arange(6, dtype=np.int32).reshape(2, 3), tick=3)
    out = _run(decoder, good, tmp_path)
    assert out[0] == 0 and "sum" in out and out[out.index("sum") + 1] == "15"
    bad = _run(decoder, mutate(good), tmp_path, "bad.bin")
    assert bad[0] == 1 and bad[2] == str(code)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_rejects_non_finite_float_data(decoder, tmp_path, bad):
    for dt in (np.float32, np.float64):
        a = np.arange(6, dtype=dt)
        a[4] = bad
        out = _run(decoder, wire.encode_array(a), tmp_path)
        assert out[0] == 1 and out[2] == "8"
