"""The wire codec of docs/wire.md: round trips (hypothesis) and every malformed case."""
from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from granrom.core import wire
from granrom.core.wire import WireError

DTYPES = [np.float32, np.float64, np.uint8, np.int32, np.int64]


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_array_round_trip(data):
    dt = data.draw(st.sampled_from(DTYPES))
    shape = data.draw(hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=5))
    arr = data.draw(hnp.arrays(dt, shape, elements=hnp.from_dtype(np.dtype(dt), allow_nan=False,
                                                                  allow_infinity=False)))
    tick = data.draw(st.integers(0, 2 ** 64 - 1))
    seq = data.draw(st.integers(0, 2 ** 63 - 1))
    t = data.draw(st.floats(allow_nan=False, allow_infinity=False))
    flags = data.draw(st.integers(0, 2 ** 32 - 1))
    origin = (1.5, -2.0, 0.25)
    payload = wire.encode_array(arr, tick=tick, sim_time=t, control_seq=seq, flags=flags,
                                origin=origin, spacing=(0.5, 0.5, 0.125))
    assert len(payload) == wire.HEADER_SIZE + arr.nbytes
    f = wire.decode_array(payload)
    assert f.data.dtype == np.dtype(dt).newbyteorder("<")
    assert f.data.shape == arr.shape
    np.testing.assert_array_equal(f.data, arr)
    assert (f.tick, f.sim_time, f.control_seq, f.flags) == (tick, t, seq, flags)
    assert f.origin == origin and f.spacing == (0.5, 0.5, 0.125)


def test_header_layout_matches_docs():
    a = np.arange(6, dtype=np.float32).reshape(2, 3)
    p = wire.encode_array(a, tick=7, sim_time=0.5, control_seq=3, flags=wire.FLAG_PAUSED)
    assert p[:4] == b"GRNM"
    assert struct.unpack_from("<H", p, 4)[0] == 1
    assert p[6] == 1 and p[7] == 2
    assert struct.unpack_from("<4I", p, 8) == (2, 3, 0, 0)
    assert struct.unpack_from("<Q", p, 24)[0] == 7
    assert struct.unpack_from("<d", p, 32)[0] == 0.5
    assert struct.unpack_from("<Q", p, 40)[0] == 3
    assert struct.unpack_from("<I", p, 48)[0] == wire.FLAG_PAUSED
    assert struct.unpack_from("<I", p, 52)[0] == 24
    assert np.frombuffer(p, "<f4", offset=80).tolist() == a.ravel().tolist()


def test_bool_travels_as_uint8():
    f = wire.decode_array(wire.encode_array(np.array([True, False, True])))
    assert f.data.dtype == np.uint8 and f.data.tolist() == [1, 0, 1]
    wire.decode_array(wire.encode_array(np.array([True])), dtype=bool)


def test_big_endian_input_is_converted():
    a = np.arange(4, dtype=">f4")
    f = wire.decode_array(wire.encode_array(a))
    assert f.data.tolist() == [0, 1, 2, 3]


def test_unsupported_dtype_and_ndim_on_encode():
    with pytest.raises(WireError, match="dtype"):
        wire.encode_array(np.zeros(3, np.float16))
    with pytest.raises(WireError, match="ndim"):
        wire.encode_array(np.zeros((1,) * 5, np.float32))


GOOD = wire.encode_array(np.ones((4, 3), np.float32), tick=1, sim_time=0.1)


def _patch(offset, fmt, value, base=GOOD):
    b = bytearray(base)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


@pytest.mark.parametrize("payload, reason", [
    (b"", "shorter than"),
    (GOOD[:40], "shorter than"),
    (GOOD[:-1], "data bytes"),
    (GOOD + b"\0", "data bytes"),
    (b"XXXX" + GOOD[4:], "magic"),
    (_patch(4, "<H", 2), "version"),
    (_patch(6, "<B", 99), "dtype code"),
    (_patch(7, "<B", 5), "ndim"),
    (_patch(16, "<I", 7), "unused shape"),
    (_patch(8, "<I", 5), "needs"),
    (_patch(52, "<I", 12), "needs"),
    (_patch(32, "<d", float("nan")), "finite"),
    (_patch(56, "<f", float("inf")), "finite"),
])
def test_malformed_payloads_are_rejected(payload, reason):
    with pytest.raises(WireError, match=reason):
        wire.decode_array(payload)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_data_is_rejected(bad):
    a = np.ones(10, np.float64)
    a[3] = bad
    with pytest.raises(WireError, match="non-finite"):
        wire.decode_array(wire.encode_array(a))
    # but may be accepted when asked
    wire.decode_array(wire.encode_array(a), require_finite=False)


def test_expected_dtype_shape_ndim():
    with pytest.raises(WireError, match="dtype"):
        wire.decode_array(GOOD, dtype=np.float64)
    with pytest.raises(WireError, match="shape"):
        wire.decode_array(GOOD, shape=(4, 4))
    with pytest.raises(WireError, match="shape"):
        wire.decode_array(GOOD, shape=(4,))
    with pytest.raises(WireError, match="ndim"):
        wire.decode_array(GOOD, ndim=3)
    assert wire.decode_array(GOOD, shape=(None, 3), dtype=np.float32).data.shape == (4, 3)


def test_size_limit():
    with pytest.raises(WireError, match="exceeds"):
        wire.decode_array(GOOD, max_bytes=len(GOOD) - 1)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash(b):
    try:
        wire.decode_array(b)
    except WireError:
        pass
    try:
        wire.decode_control(b)
    except WireError:
        pass


@settings(max_examples=100, deadline=None)
@given(seq=st.integers(0, 2 ** 63 - 1),
       controls=st.dictionaries(st.text(min_size=1, max_size=20),
                                st.floats(allow_nan=False, allow_infinity=False), max_size=5))
def test_control_round_trip(seq, controls):
    m = wire.decode_control(wire.encode_control(seq, controls, t_sent=12.5))
    assert m.seq == seq and m.controls == controls and m.t_sent == 12.5


@pytest.mark.parametrize("payload, reason", [
    (b"\xff\xfe", "not UTF-8 JSON"),
    (b"{", "not UTF-8 JSON"),
    (b"[1, 2]", "JSON object"),
    (b'{"controls": {}}', "seq"),
    (b'{"seq": -1}', "seq"),
    (b'{"seq": 1.5}', "seq"),
    (b'{"seq": true}', "seq"),
    (b'{"seq": 1, "controls": [1]}', "controls"),
    (b'{"seq": 1, "controls": {"a": "x"}}', "number"),
    (b'{"seq": 1, "controls": {"a": NaN}}', "non-finite"),
    (b'{"seq": 1, "controls": {"a": Infinity}}', "non-finite"),
    (b'{"seq": 1, "controls": {"a": 1e999}}', "not finite"),
    (b'{"seq": 1, "bogus": 2}', "unknown field"),
    (b'{"seq": 1, "t_sent": "now"}', "t_sent"),
    (b'{"seq": 1, "controls": {"zzz": 1.0}}', "unknown control"),
    (json.dumps({"seq": 1, "controls": {"a": 1.0}, "t_sent": 0, "x": "y" * 5000}).encode(), "exceeds"),
])
def test_malformed_controls_are_rejected(payload, reason):
    with pytest.raises(WireError, match=reason):
        wire.decode_control(payload, names={"a", "b"})


def test_step_request():
    assert wire.decode_step_request(b"") == 1
    assert wire.decode_step_request(None) == 1
    assert wire.decode_step_request(b'{"n": 5}') == 5
    for bad in (b'{"n": 0}', b'{"n": "x"}', b'{"m": 1}', b"[1]", b'{"n": 1000000000}'):
        with pytest.raises(WireError):
            wire.decode_step_request(bad)


def test_keys():
    k = wire.Keys("rig1")
    assert k.control == "granrom/rig1/in/control"
    assert k.height_map == "granrom/rig1/in/height_map"
    assert k.velocity == "granrom/rig1/out/velocity"
    assert k.error == "granrom/rig1/out/error"
    assert k.query_step == "granrom/rig1/q/step"
    assert k.alive == "granrom/rig1/alive"
    for bad in ("", "a*", "a/b", "x?"):
        with pytest.raises(ValueError):
            wire.Keys(bad)


def test_decode_control_refuses_integers_beyond_float64():
    """A JSON integer past float64 (OverflowError in float()) or past Python's digit limit
    (ValueError in json) is a WireError like any other bad control."""
    for text in ('{"seq": 1, "controls": {"a": ' + "9" * 400 + "}}",
                 '{"seq": 1, "controls": {"a": -' + "9" * 400 + "}}",
                 '{"seq": 1, "controls": {}, "t_sent": ' + "9" * 400 + "}",
                 '{"seq": 1, "controls": {"a": ' + "9" * 5000 + "}}"):
        with pytest.raises(wire.WireError):
            wire.decode_control(text.encode(), max_bytes=10_000)
    with pytest.raises(wire.WireError):
        wire.decode_json(("[" + "9" * 5000 + "]").encode(), max_bytes=10_000)
    assert wire.decode_control(b'{"seq": 1, "controls": {"a": 12345678901234567890}}').controls["a"] == pytest.approx(1.2345678901234567e19)


def test_input_limit_takes_the_documented_1024_map():
    """docs/wire.md: a 1024 x 1024 float32 height map is the largest accepted (header included)."""
    ok = wire.encode_array(np.zeros((1024, 1024), dtype=np.float32))
    assert len(ok) == wire.INPUT_LIMITS["in/height_map"]
    too_big = wire.encode_array(np.zeros((1024, 1025), dtype=np.float32))
    assert len(too_big) > wire.INPUT_LIMITS["in/height_map"]
