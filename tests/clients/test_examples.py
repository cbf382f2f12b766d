"""The example scripts run against `granrom serve` (lockstep for determinism)."""
from __future__ import annotations

import subprocess
import sys

from granrom.clients.examples import z_status, z_step, z_sub


def test_status_and_step_examples(pile_lockstep, capsys):
    conf = pile_lockstep.conn()
    st = z_status.main(conf)
    assert st["lockstep"] is True
    rows = z_step.main(conf, ticks=3, value=0.2)
    assert [r["tick"] for r in rows] == [st["tick"] + 1, st["tick"] + 2, st["tick"] + 3]
    assert all(r["applied_seq"] == r["sent_seq"] for r in rows)
    assert "applied seq" in capsys.readouterr().out


def test_sub_example_as_a_script(pile_realtime):
    r = subprocess.run([sys.executable, "-m", "granrom.clients.examples.z_sub", *pile_realtime.cli_conn(),
                        "--count", "5"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count(">> [") == 5


def test_sub_example_in_client_mode(pile_realtime):
    from granrom.clients.config import ConnectionConfig

    # zenoh client mode, connecting to the service's peer endpoint
    assert z_sub.main(ConnectionConfig(mode="client", connect=[pile_realtime.endpoint]), count=3) == 3
