"""Property tests (hypothesis) of the zenoh payload codec (granrom.core.wire)."""
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from granrom.core import wire

DTYPES = [np.float32, np.float64, np.uint8, np.int32, np.int64, np.bool_]
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def arrays(draw):
    dt = draw(st.sampled_from(DTYPES))
    shape = draw(hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=5))
    elems = st.floats(-1e6, 1e6, width=32) if np.dtype(dt).kind == "f" else None
    return draw(hnp.arrays(dt, shape, elements=elems))


meta = st.fixed_dictionaries({
    "tick": st.integers(0, 2 ** 64 - 1), "sim_time": st.floats(-1e9, 1e9), "control_seq": st.integers(0, 2 ** 64 - 1),
    "flags": st.integers(0, 2 ** 32 - 1),
    "origin": st.tuples(*[st.floats(-1e6, 1e6, width=32)] * 3), "spacing": st.tuples(*[st.floats(0, 1000, width=32)] * 3)})


@FAST
@given(arrays(), meta)
def test_roundtrip(a, m):
    f = wire.decode_array(wire.encode_array(a, **m))
    want = a.astype(np.uint8) if a.dtype == np.bool_ else a
    assert f.data.shape == a.shape and f.data.dtype == want.dtype.newbyteorder("<")
    np.testing.assert_array_equal(f.data, want)
    assert (f.tick, f.control_seq, f.flags) == (m["tick"], m["control_seq"], m["flags"])
    assert f.sim_time == m["sim_time"]
    np.testing.assert_array_equal(np.float32(f.origin), np.float32(m["origin"]))


@FAST
@given(st.binary(max_size=400))
def test_arbitrary_bytes_only_wire_error(b):
    try:
        wire.decode_array(b)
    except wire.WireError:
        pass


@FAST
@given(arrays(), st.data())
def test_mutated_payload_decodes_or_wire_error(a, data):
    p = bytearray(wire.encode_array(a))
    i = data.draw(st.integers(0, len(p) - 1))
    p[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(p)))
    for payload in (bytes(p), bytes(p[:cut])):
        try:
            f = wire.decode_array(payload)
        except wire.WireError:
            continue
        # whatever decodes is self-consistent
        assert f.data.nbytes == len(payload) - wire.HEADER_SIZE
        if f.data.dtype.kind == "f":
            assert np.isfinite(f.data).all()


@FAST
@given(st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode),
                 st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
                              lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                              max_leaves=12).map(lambda o: json.dumps(o).encode())))
def test_control_decoder_only_wire_error(b):
    try:
        m = wire.decode_control(b, names={"outlet_velocity"})
    except wire.WireError:
        return
    assert set(m.controls) <= {"outlet_velocity"}
    assert all(np.isfinite(v) for v in m.controls.values()) and 0 <= m.seq < 2 ** 63


@FAST
@given(st.integers(0, 2 ** 63 - 1), st.dictionaries(st.sampled_from(["a", "b"]), st.floats(-1e300, 1e300), max_size=2),
       st.none() | st.floats(0, 1e10))
def test_control_roundtrip(seq, ctl, t):
    m = wire.decode_control(wire.encode_control(seq, ctl, t), names={"a", "b"})
    assert m.seq == seq and m.controls == ctl and m.t_sent == t


def test_regression_nonfinite_header_and_data():
    a = np.ones((2, 2), np.float32)
    with pytest.raises(wire.WireError, match="finite"):
        wire.decode_array(wire.encode_array(a, spacing=(float("nan"), 1, 1)))
    a[0, 0] = np.inf
    with pytest.raises(wire.WireError, match="non-finite"):
        wire.decode_array(wire.encode_array(a))


def test_regression_deep_json_nesting():
    with pytest.raises(wire.WireError):
        wire.decode_control(b"[" * 3000 + b"]" * 3000)
