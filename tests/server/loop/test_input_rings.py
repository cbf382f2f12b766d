"""The zenoh bridge's input rings: samples sorted by their exact key (no zenoh needed)."""
from __future__ import annotations

from dataclasses import dataclass

from granrom.server.loop.bridge import _InputRings


@dataclass
class _Sample:
    key_expr: str
    payload: bytes = b""


def test_wildcard_keys_go_to_the_unknown_ring():
    r = _InputRings("g/a/", {"in/control": 8, "in/height_map": 2}, other=4)
    r(_Sample("g/a/in/control", b"c1"))
    for _ in range(1000):
        r(_Sample("g/a/in/*"))
        r(_Sample("g/a/in/**"))
    r(_Sample("g/a/in/height_map", b"h"))
    got = r.drain()
    keys = [k for k, _ in got]
    assert keys.count("in/control") == 1 and keys.count("in/height_map") == 1
    assert len(got) == 2 + 4 and r.dropped >= 1996
    assert [s.payload for k, s in got if k == "in/control"] == [b"c1"]
    assert r.drain() == []


def test_each_key_keeps_its_latest_values():
    r = _InputRings("b/", {"in/control": 3}, other=2)
    for i in range(10):
        r(_Sample("b/in/control", str(i).encode()))
    assert [s.payload for _, s in r.drain()] == [b"7", b"8", b"9"]
