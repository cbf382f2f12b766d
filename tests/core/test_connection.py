"""The zenoh connection settings shared by the service and the clients: one model, one builder,
endpoint lists as JSON or comma-separated on both sides."""
import argparse

import pytest

from granrom.clients.config import add_arguments, from_args
from granrom.core.connection import DEFAULT_ENDPOINT, ConnectionConfig, parse_endpoints
from granrom.server.settings import Settings


@pytest.mark.parametrize("value", ['["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]',
                                   "tcp/10.0.0.2:7447,tcp/10.0.0.3:7447", " tcp/10.0.0.2:7447 , tcp/10.0.0.3:7447 ,",
                                   ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]])
def test_endpoint_lists_in_both_forms(value):
    assert parse_endpoints(value) == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]


def test_bad_endpoints_refused():
    with pytest.raises(ValueError, match="tcp/"):
        parse_endpoints("127.0.0.1:7447")
    with pytest.raises(ValueError, match="JSON"):
        parse_endpoints('["tcp/a:1"')
    assert parse_endpoints(None) == parse_endpoints("") == []


@pytest.mark.parametrize("env", ['["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]', "tcp/10.0.0.2:7447,tcp/10.0.0.3:7447"])
def test_server_and_clients_read_GRANROM_ZENOH_CONNECT_alike(env, monkeypatch):
    monkeypatch.setenv("GRANROM_ZENOH_CONNECT", env)
    monkeypatch.setenv("GRANROM_ZENOH_MODE", "client")
    s = Settings()
    p = argparse.ArgumentParser()
    add_arguments(p)
    client = from_args(p.parse_args(["--mode", "client"]))
    assert s.zenoh_connect == client.connect == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]
    conn = s.connection()
    assert isinstance(conn, ConnectionConfig) and conn.mode == "client" and conn.listen == []
    assert conn.connect == client.connect


def test_service_connection_and_config_builder():
    s = Settings(zenoh_listen="tcp/127.0.0.1:7999", instance="bench", key_prefix="lab")
    conn = s.connection()
    assert conn.mode == "peer" and conn.listen == ["tcp/127.0.0.1:7999"] and conn.connect == []
    assert conn.keys.base == "lab/bench"
    c = conn.zenoh_config(max_message_size=1 << 20)
    assert '"peer"' in c.get_json("mode") and "7999" in c.get_json("listen/endpoints")
    assert c.get_json("transport/link/rx/max_message_size") == str(1 << 20)
    assert ConnectionConfig().connect == [DEFAULT_ENDPOINT]
    router = ConnectionConfig(mode="router", listen=["tcp/127.0.0.1:7998"], connect=[]).zenoh_config()
    assert '"router"' in router.get_json("mode")
    with pytest.raises(ValueError, match="cannot listen"):
        ConnectionConfig(mode="client", listen=["tcp/127.0.0.1:7000"])
