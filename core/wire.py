"""zenoh key names and payload codecs shared by the service (granrom.server) and its clients.

Byte layouts are documented in docs/wire.md (with a C struct). Summary:

* Array payloads (``out/velocity``, ``out/density``, ``out/surface``, ``out/blade_force``,
  ``in/height_map``): an 80-byte little-endian header followed by the raw array in C order.
  The header carries magic, version, dtype code, ndim, shape[4], tick, sim time (s), the last
  applied control sequence number, flags, the data size in bytes, and the grid's origin and
  spacing (m) for spatial arrays.
* Control messages (``in/control``): a small UTF-8 JSON object
  ``{"seq": 12, "controls": {"outlet_velocity": 0.5}, "t_sent": 1712.3}``.
* Status (``out/status`` and the status queryable), errors (``out/error``) and step requests/
  replies are JSON.

Every decoder validates its input fully and raises :class:`WireError` (a ``ValueError``) with the
reason; nothing here talks to zenoh, so the codec is testable without a network.
"""
from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field

import numpy as np

# -- key names -------------------------------------------------------------------------------

DEFAULT_PREFIX = "granrom"
DEFAULT_INSTANCE = "default"


@dataclass(frozen=True)
class Keys:
    """The key expressions of one service instance, all under ``<prefix>/<instance>/``."""

    instance: str = DEFAULT_INSTANCE
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        for name, v in (("prefix", self.prefix), ("instance", self.instance)):
            if not v or any(c in v for c in "*$?#") or v.startswith("/") or v.endswith("/") or "//" in v:
                raise ValueError(f"invalid zenoh key {name} {v!r}: must be non-empty, without "
                                 "'*', '$', '?', '#', leading/trailing or double '/'")
        if "/" in self.instance:
            raise ValueError(f"instance name {self.instance!r} must not contain '/'")

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.instance}"

    def key(self, rel: str) -> str:
        return f"{self.base}/{rel}"

    # inputs
    @property
    def control(self) -> str:
        return self.key("in/control")

    @property
    def height_map(self) -> str:
        return self.key("in/height_map")

    # outputs
    @property
    def velocity(self) -> str:
        return self.key("out/velocity")

    @property
    def density(self) -> str:
        return self.key("out/density")

    @property
    def surface(self) -> str:
        return self.key("out/surface")

    @property
    def blade_force(self) -> str:
        return self.key("out/blade_force")

    @property
    def status(self) -> str:
        return self.key("out/status")

    @property
    def error(self) -> str:
        return self.key("out/error")

    # liveliness and queryables
    @property
    def alive(self) -> str:
        return self.key("alive")

    @property
    def query_status(self) -> str:
        return self.key("q/status")

    @property
    def query_step(self) -> str:
        return self.key("q/step")

    @property
    def inputs_wildcard(self) -> str:
        """``<base>/in/**``: every input key, including unknown ones (which are reported)."""
        return self.key("in/**")


# -- array payloads --------------------------------------------------------------------------

MAGIC = b"GRNM"
VERSION = 1
HEADER = struct.Struct("<4sHBB4IQdQII3f3f")
"""magic, version, dtype, ndim, shape[4], tick, sim_time, control_seq, flags, data_bytes,
origin[3], spacing[3]; 80 bytes, little-endian, no padding."""
HEADER_SIZE = HEADER.size
assert HEADER_SIZE == 80

MAX_NDIM = 4
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024
"""Default upper bound on an array payload (header + data), bytes."""

INPUT_LIMITS: dict[str, int] = {"in/control": 4096, "in/height_map": 4 * 1024 * 1024 + HEADER_SIZE}
"""Largest payload the service takes on each input key, bytes (a control message is JSON of at
most 4096 bytes; a height map is at most 1024 x 1024 float32 values, 4 MiB, plus the 80-byte
header: the 4 MiB limit once refused the documented 1024 x 1024 map by its header). A bigger payload is rejected by
its length alone, before it is copied out of the network buffer or decoded, so a flood of
64 MiB messages costs the loop nothing but the count."""

DTYPE_CODES: dict[int, np.dtype] = {
    1: np.dtype("<f4"),
    2: np.dtype("<f8"),
    3: np.dtype("u1"),
    4: np.dtype("<i4"),
    5: np.dtype("<i8"),
}
CODE_OF: dict[str, int] = {dt.str: code for code, dt in DTYPE_CODES.items()}
CODE_OF["|b1"] = 3  # bool travels as uint8 0/1

# flag bits
FLAG_EXTRAPOLATING = 1 << 0
"""The predictor was evaluated outside its training envelope."""
FLAG_PAUSED = 1 << 1
"""The simulation is paused (outputs repeat the last state)."""
FLAG_SENSOR_SURFACE = 1 << 2
"""The occupancy came from a fresh sensor height map (in/height_map)."""
FLAG_WATCHDOG = 1 << 3
"""Controls are stale and the watchdog's safe action is applied."""
FLAG_LOCKSTEP = 1 << 4
"""The service runs in lockstep mode."""


class WireError(ValueError):
    """A payload that does not follow docs/wire.md; the message says what is wrong."""


@dataclass
class Frame:
    """A decoded array payload.

    Attributes:
        data: the array (read-only view on the payload when possible), shape ``shape``.
        tick: loop tick that produced it (0 for client inputs if unused).
        sim_time: simulated time, s.
        control_seq: sequence number of the last applied control message (0 = none yet).
        flags: bit set of ``FLAG_*``.
        origin: (3,) grid lower corner in world coordinates, m (zeros when not spatial).
        spacing: (3,) grid cell size, m (zeros when not spatial).
    """

    data: np.ndarray
    tick: int = 0
    sim_time: float = 0.0
    control_seq: int = 0
    flags: int = 0
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    spacing: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _check_vec3(name: str, v) -> tuple[float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != 3:
        raise WireError(f"{name} must have 3 entries, got {len(t)}")
    return t  # type: ignore[return-value]


def encode_array(data: np.ndarray, *, tick: int = 0, sim_time: float = 0.0, control_seq: int = 0,
                 flags: int = 0, origin=(0.0, 0.0, 0.0), spacing=(0.0, 0.0, 0.0)) -> bytes:
    """Encode ``data`` (ndim <= 4, dtype float32/float64/uint8/bool/int32/int64) as a payload.

    Returns ``header (80 bytes) + data`` as little-endian C-order bytes.
    """
    a = np.asarray(data)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    dt = a.dtype
    code = CODE_OF.get(dt.str if dt.itemsize == 1 else dt.newbyteorder("<").str)
    if code is None:
        raise WireError(f"dtype {a.dtype} cannot be sent; use one of "
                        f"{sorted(str(d) for d in DTYPE_CODES.values())}")
    if a.ndim > MAX_NDIM:
        raise WireError(f"ndim {a.ndim} > {MAX_NDIM}")
    if tick < 0 or control_seq < 0 or not (0 <= flags < 2 ** 32):
        raise WireError("tick, control_seq and flags must be non-negative")
    a = np.asarray(a, dtype=DTYPE_CODES[code], order="C")
    shape = list(a.shape) + [0] * (MAX_NDIM - a.ndim)
    o = _check_vec3("origin", origin)
    s = _check_vec3("spacing", spacing)
    head = HEADER.pack(MAGIC, VERSION, code, a.ndim, *shape, int(tick), float(sim_time),
                       int(control_seq), int(flags), a.nbytes, *o, *s)
    return head + a.tobytes()


def decode_array(payload: bytes | bytearray | memoryview, *, dtype=None, shape=None,
                 ndim: int | None = None, require_finite: bool = True,
                 max_bytes: int = MAX_PAYLOAD_BYTES) -> Frame:
    """Decode and validate an array payload.

    Args:
        payload: the received bytes.
        dtype: expected dtype (None = any supported one).
        shape: expected shape; entries may be None for "any" (None = any shape).
        ndim: expected number of dimensions (None = any).
        require_finite: reject NaN/inf in floating-point data.
        max_bytes: reject payloads larger than this.

    Raises:
        WireError: with the reason (size, magic, version, dtype, shape, finiteness).
    """
    n = len(payload)
    if n > max_bytes:
        raise WireError(f"payload of {n} bytes exceeds the limit of {max_bytes} bytes")
    if n < HEADER_SIZE:
        raise WireError(f"payload of {n} bytes is shorter than the {HEADER_SIZE}-byte header")
    (magic, version, code, nd, s0, s1, s2, s3, tick, sim_time, seq, flags, nbytes,
     ox, oy, oz, dx, dy, dz) = HEADER.unpack_from(payload, 0)
    if magic != MAGIC:
        raise WireError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise WireError(f"unsupported wire version {version}, this side speaks {VERSION}")
    if code not in DTYPE_CODES:
        raise WireError(f"unknown dtype code {code}; known: {sorted(DTYPE_CODES)}")
    if nd > MAX_NDIM:
        raise WireError(f"ndim {nd} > {MAX_NDIM}")
    dims = (s0, s1, s2, s3)
    if any(dims[nd:]):
        raise WireError(f"unused shape entries must be 0, got shape field {list(dims)} with ndim {nd}")
    shp = tuple(int(x) for x in dims[:nd])
    dt = DTYPE_CODES[code]
    expect = int(np.prod(shp, dtype=np.int64)) * dt.itemsize if shp else dt.itemsize
    if nbytes != expect:
        raise WireError(f"header says {nbytes} data bytes but shape {shp} of {dt} needs {expect}")
    if n - HEADER_SIZE != nbytes:
        raise WireError(f"payload carries {n - HEADER_SIZE} data bytes, header says {nbytes}")
    if not (math.isfinite(sim_time) and all(math.isfinite(v) for v in (ox, oy, oz, dx, dy, dz))):
        raise WireError("header sim_time, origin and spacing must be finite")
    if dtype is not None and dt != np.dtype(dtype).newbyteorder("<") and not (
            np.dtype(dtype) == np.bool_ and code == 3):
        raise WireError(f"dtype {dt} where {np.dtype(dtype)} is expected")
    if ndim is not None and nd != ndim:
        raise WireError(f"ndim {nd} where {ndim} is expected")
    if shape is not None:
        if len(shape) != nd or any(e is not None and int(e) != g for e, g in zip(shape, shp)):
            want = tuple("*" if e is None else int(e) for e in shape)
            raise WireError(f"shape {shp} where {want} is expected")
    arr = np.frombuffer(payload, dtype=dt, count=expect // dt.itemsize, offset=HEADER_SIZE).reshape(shp)
    if require_finite and dt.kind == "f" and arr.size and not np.isfinite(arr).all():
        bad = int(arr.size - np.count_nonzero(np.isfinite(arr)))
        raise WireError(f"{bad} non-finite value(s) (NaN/inf) in the data")
    return Frame(arr, int(tick), float(sim_time), int(seq), int(flags), (ox, oy, oz), (dx, dy, dz))


# -- control messages ------------------------------------------------------------------------

MAX_CONTROL_BYTES = 4096
"""Upper bound on a control message, bytes."""


@dataclass
class ControlMessage:
    """A decoded ``in/control`` message.

    Attributes:
        seq: sequence number chosen by the sender (>= 0; echoed as ``control_seq`` in outputs).
        controls: control name -> value in SI units (as named by the model/scene, e.g.
            ``outlet_velocity`` m/s); a message may set a subset of the controls.
        t_sent: optional sender wall-clock time, s (for latency measurement; not interpreted).
    """

    seq: int
    controls: dict[str, float] = field(default_factory=dict)
    t_sent: float | None = None


def encode_control(seq: int, controls: dict[str, float], t_sent: float | None = None) -> bytes:
    """Encode a control message as compact UTF-8 JSON."""
    msg: dict = {"seq": int(seq), "controls": {str(k): float(v) for k, v in controls.items()}}
    if t_sent is not None:
        msg["t_sent"] = float(t_sent)
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


def _reject_constant(name: str):
    raise WireError(f"non-finite value {name} in control message")


def decode_control(payload: bytes | bytearray | memoryview, names=None,
                   max_bytes: int = MAX_CONTROL_BYTES) -> ControlMessage:
    """Decode and validate a control message.

    Args:
        payload: UTF-8 JSON bytes.
        names: the allowed control names (None = any); an unknown name is an error.

    Raises:
        WireError: not JSON, not an object, missing/negative ``seq``, non-numeric or
            non-finite values, unknown control names, or too large.
    """
    if len(payload) > max_bytes:
        raise WireError(f"control message of {len(payload)} bytes exceeds {max_bytes} bytes")
    try:
        msg = json.loads(bytes(payload).decode("utf-8"), parse_constant=_reject_constant)
    except WireError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        # ValueError covers JSONDecodeError and integers past Python's digit limit
        raise WireError(f"control message is not UTF-8 JSON: {exc}") from None
    if not isinstance(msg, dict):
        raise WireError("control message must be a JSON object with 'seq' and 'controls'")
    extra = set(msg) - {"seq", "controls", "t_sent"}
    if extra:
        raise WireError(f"unknown field(s) in control message: {sorted(extra)}")
    seq = msg.get("seq")
    if isinstance(seq, bool) or not isinstance(seq, int) or not (0 <= seq < 2 ** 63):
        raise WireError(f"'seq' must be an integer in [0, 2^63), got {seq!r}")
    ctl = msg.get("controls", {})
    if not isinstance(ctl, dict):
        raise WireError("'controls' must be an object of name -> number")
    out: dict[str, float] = {}
    for k, v in ctl.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise WireError(f"control {k!r} must be a number, got {type(v).__name__}")
        if names is not None and k not in names:
            raise WireError(f"unknown control {k!r}; this scene has {sorted(names)}")
        out[k] = _finite_float(v, f"control {k!r}")
    t_sent = msg.get("t_sent")
    if t_sent is not None and (isinstance(t_sent, bool) or not isinstance(t_sent, (int, float))):
        raise WireError("'t_sent' must be a number")
    return ControlMessage(seq, out, None if t_sent is None else _finite_float(t_sent, "'t_sent'"))


def _finite_float(v: int | float, what: str) -> float:
    """``float(v)`` for a JSON number, or WireError when it is not a finite float64 (a
    400-digit integer raises OverflowError in ``float``)."""
    try:
        f = float(v)
    except OverflowError:
        raise WireError(f"{what} is out of the float64 range (an integer of {int(v).bit_length()} bits)") from None
    if not math.isfinite(f):
        raise WireError(f"{what} is not finite ({f})")
    return f


# -- JSON helpers (status, error, step) ------------------------------------------------------

def encode_json(obj) -> bytes:
    """Compact UTF-8 JSON (NaN is refused)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def decode_json(payload: bytes | bytearray | memoryview, max_bytes: int = MAX_CONTROL_BYTES):
    """Parse a small JSON payload (status, error, step request); raises WireError."""
    if len(payload) > max_bytes:
        raise WireError(f"JSON payload of {len(payload)} bytes exceeds {max_bytes} bytes")
    try:
        return json.loads(bytes(payload).decode("utf-8") or "null", parse_constant=_reject_constant)
    except WireError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise WireError(f"payload is not UTF-8 JSON: {exc}") from None


def decode_step_request(payload: bytes | bytearray | memoryview | None, max_steps: int = 100_000) -> int:
    """Number of ticks asked for by a lockstep step request (empty payload = 1).

    The request payload is empty or JSON ``{"n": 5}``; raises WireError on anything else.
    """
    if payload is None or len(payload) == 0:
        return 1
    msg = decode_json(payload)
    if not isinstance(msg, dict) or set(msg) - {"n"}:
        raise WireError("step request must be empty or a JSON object {\"n\": <int>}")
    n = msg.get("n", 1)
    if isinstance(n, bool) or not isinstance(n, int) or not (1 <= n <= max_steps):
        raise WireError(f"step count 'n' must be an integer in [1, {max_steps}], got {n!r}")
    return n
