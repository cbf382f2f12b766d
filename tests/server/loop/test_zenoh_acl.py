"""docs/security.md's deployment, on loopback: a zenoh router with usrpwd authentication and an
access-control list (docs/examples/zenoh/router-acl.json5); the service's bridge and the clients
connect in client mode with their own users (issue 16.10: outputs could be spoofed by any peer)."""
from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest

from granrom.core import wire
from granrom.core.connection import ConnectionConfig
from granrom.server.loop.bridge import ZenohBridge, bridge_config
from granrom.server.router import open_router

EXAMPLES = Path(__file__).resolve().parents[3] / "docs" / "examples" / "zenoh"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout=10.0):
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout:
        time.sleep(0.02)
    return cond()


@pytest.fixture
def router():
    ep = f"tcp/127.0.0.1:{_port()}"
    r = open_router(EXAMPLES / "router-acl.json5", listen=[ep])
    try:
        yield ep
    finally:
        r.close()


def test_only_the_service_publishes_outputs(router):
    import zenoh

    keys = wire.Keys("acl")
    svc = ZenohBridge(keys, bridge_config(ConnectionConfig(mode="client", connect=[router], instance="acl",
                                                           config_file=str(EXAMPLES / "service-client.json5"))))
    op_conf = ConnectionConfig(mode="client", connect=[router], instance="acl",
                               config_file=str(EXAMPLES / "operator-client.json5"))
    hil, spoofer = zenoh.open(op_conf.zenoh_config()), zenoh.open(op_conf.zenoh_config())
    got = []
    sub = hil.declare_subscriber(keys.key("out/velocity"), lambda s: got.append(wire.decode_array(s.payload.to_bytes()).tick))
    try:
        time.sleep(0.5)
        frame = np.zeros((2, 2, 2, 3), np.float32)
        for _ in range(3):
            spoofer.put(keys.key("out/velocity"), wire.encode_array(frame, tick=2 ** 64 - 1))
            svc.publish("out/velocity", wire.encode_array(frame, tick=7))
        assert _wait(lambda: 7 in got)
        time.sleep(0.3)
        assert set(got) == {7}  # the spoofed tick never arrives
        # an operator's control reaches the service
        spoofer.put(keys.key("in/control"), wire.encode_control(3, {"outlet_velocity": 0.1}))
        inputs = []
        assert _wait(lambda: inputs.extend(svc.poll_inputs()) or any(k == "in/control" for k, _ in inputs))
    finally:
        sub.undeclare()
        for s in (hil, spoofer):
            s.close()
        svc.close()


def test_wrong_password_cannot_connect(router, tmp_path):
    import zenoh

    bad = tmp_path / "bad.json5"
    bad.write_text('{ transport: { auth: { usrpwd: { user: "operator", password: "wrong" } } } }')
    for conf in (ConnectionConfig(mode="client", connect=[router], config_file=str(bad)),
                 ConnectionConfig(mode="client", connect=[router])):
        with pytest.raises(Exception):
            zenoh.open(conf.zenoh_config()).close()
