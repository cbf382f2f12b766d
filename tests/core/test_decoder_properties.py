"""Property tests (hypothesis) of every input decoder and REST body of the service: whatever
arrives, the answer is a clean refusal (WireError / InputRejected / HTTP 4xx), never another
exception. Issue 16: a 400-digit JSON integer in a control once raised OverflowError and ended
the loop thread; these strategies include such values on purpose."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from granrom.core import wire
from granrom.core.grid import GridSpec
from granrom.server.loop.inputs import InputRejected, InputState, accept_control, accept_height_map

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                         HealthCheck.function_scoped_fixture])

# JSON number texts: huge integers (past float64 and past Python's 4300-digit str limit),
# huge exponents, negative zero, ordinary values
number_texts = st.one_of(
    st.integers(-10 ** 400, 10 ** 400).map(str),
    st.integers(300, 5000).map(lambda n: "9" * n),
    st.integers(-400, 400).map(lambda e: f"1e{e}"),
    st.sampled_from(["-0", "-0.0", "0e0", "1E+309", "-1e309", "4.9e-324", "1.7976931348623157e308"]),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
)


@st.composite
def control_texts(draw):
    names = draw(st.lists(st.sampled_from(["outlet_velocity", "emitter_rate", "x", ""]), max_size=3))
    vals = [draw(number_texts) for _ in names]
    seq = draw(st.one_of(number_texts, st.integers(0, 2 ** 63 - 1).map(str)))
    body = ", ".join(f'"{n}": {v}' for n, v in zip(names, vals))
    parts = [f'"seq": {seq}', f'"controls": {{{body}}}']
    if draw(st.booleans()):
        parts.append(f'"t_sent": {draw(number_texts)}')
    return ("{" + ", ".join(parts) + "}").encode()


@FAST
@given(control_texts())
def test_control_decoder_with_extreme_numbers(b):
    try:
        m = wire.decode_control(b, names={"outlet_velocity", "emitter_rate"}, max_bytes=1 << 20)
    except wire.WireError:
        return
    assert all(math.isfinite(v) for v in m.controls.values())
    assert m.t_sent is None or math.isfinite(m.t_sent)


json_values = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers(-10 ** 30, 10 ** 30) | st.text(max_size=8),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4), max_leaves=12)


@FAST
@given(st.one_of(st.binary(max_size=200), number_texts.map(str.encode),
                 json_values.map(lambda o: json.dumps(o).encode()),
                 st.builds(lambda n: json.dumps({"n": 0}).replace("0", n).encode(), number_texts)))
def test_json_and_step_decoders_only_wire_error(b):
    for fn in (wire.decode_json, wire.decode_step_request):
        try:
            fn(b)
        except wire.WireError:
            pass


@FAST
@given(control_texts(), st.sampled_from(["reject", "clamp"]))
def test_accept_control_only_input_rejected(b, policy):
    s = InputState()
    s.reset_controls(["outlet_velocity", "emitter_rate"])
    try:
        accept_control(s, b, ["outlet_velocity", "emitter_rate"],
                       {"outlet_velocity": (0.0, 1.0), "emitter_rate": (0.0, 50.0)}, policy, 0.0)
    except InputRejected:
        return
    assert 0.0 <= s.controls["outlet_velocity"] <= 1.0 and 0.0 <= s.controls["emitter_rate"] <= 50.0


GRID = GridSpec(origin=(-3.0, -0.5, 0.0), extent=(6.0, 1.0, 3.0), shape=(10, 3, 6))
floats32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


@FAST
@given(hnp.arrays(np.float32, hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=12), elements=floats32),
       st.tuples(floats32, floats32, floats32), st.tuples(floats32, floats32, floats32))
def test_height_map_only_input_rejected(a, origin, spacing):
    s = InputState()
    try:
        payload = wire.encode_array(a, origin=origin, spacing=spacing)
    except (wire.WireError, ValueError, OverflowError):
        return
    try:
        accept_height_map(s, payload, GRID, 0.0)
    except InputRejected:
        return
    assert s.surface.shape == GRID.shape[:2] and np.isfinite(s.surface).all()


# -- REST bodies ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def service(tmp_path_factory):
    from granrom.server.testing import ServiceHarness, make_test_model

    d = tmp_path_factory.mktemp("props")
    m = make_test_model(d / "pile.h5", "pile")
    with ServiceHarness(d, lockstep=True, model=m, token="t", zenoh_client=False) as h:
        yield h


@FAST
@given(st.one_of(json_values, st.fixed_dictionaries({"mode": json_values}), st.fixed_dictionaries({"n": json_values}),
                 st.fixed_dictionaries({"n": number_texts}).map(lambda d: {"n": json.loads(d["n"]) if len(d["n"]) < 4000 else 0})))
def test_scene_bodies_never_500(service, body):
    h = service
    auth = {"Authorization": "Bearer t"}
    for path in ("/scene/mode", "/scene/step"):
        r = h.client.post(path, content=json.dumps(body), headers={**auth, "content-type": "application/json"})
        assert r.status_code in (200, 409, 413, 422), (path, body, r.status_code, r.text[:200])
        assert len(r.content) < 20_000  # no large echo


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(st.text(max_size=80), st.text(max_size=80))
def test_upload_form_fields_never_500(service, name, version):
    h = service
    m = (h.root / "pile.h5").read_bytes() if (h.root / "pile.h5").exists() else None
    if m is None:
        pytest.skip("model file not found")
    r = h.client.post("/models", files={"file": ("m.h5", m)}, data={"name": name, "version": version},
                      headers={"Authorization": "Bearer t"})
    assert r.status_code in (201, 409, 422), (name, version, r.status_code, r.text[:200])
