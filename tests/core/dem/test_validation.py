"""The validation suite (same functions as `granrom validate dem`) on small cases; each within 2%."""
import pytest

from granrom.core.dem import validate as V


def _check(rows):
    bad = [r for r in rows if not r["passed"]]
    assert not bad, V.format_table(bad)
    assert rows


def test_hertz_elastic_impacts():
    _check(V.hertz_impacts())


def test_restitution():
    _check(V.restitution(values=(0.2, 0.6, 1.0)))


def test_oblique_impact():
    _check(V.oblique(angles_above=(45.0, 70.0), angles_below=(15.0,)))


def test_sliding_and_rolling():
    _check(V.sliding(nx=2))
    _check(V.rolling())


def test_momentum_and_no_tunnelling():
    _check(V.momentum(n=27))
    _check(V.no_tunnelling(n=8))


def test_settled_bed_stays_at_rest():
    _check(V.settled_bed(n_side=4, layers=3, settle=8.0, hold=1.0))
