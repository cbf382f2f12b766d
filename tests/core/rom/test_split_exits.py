"""The co-moving grid's exits in the split kernel (``classify`` with ``exits="release"``, the
paper's rule): a reduced particle leaving the grid is resolved until at rest, then frozen; the
default (``"freeze"``) keeps it reduced where it left. Kernel-level, one row per case."""
from __future__ import annotations

import numpy as np
import pytest

from granrom.core.dem.state import KINEMATIC, OUTLET, REDUCED, SLEEPING
from granrom.core.rom.adaptive import FROZEN, RELEASED, AdaptiveSplit
from granrom.core.rom.kernels import split as S
from granrom.core.grid import GridSpec

RB = int(REDUCED | KINEMATIC)
G_Z = -9.81
REST = 0.01


def run(flags, v=(0.0, 0.0, 0.0), f=(0.0, 0.0, 0.0), inside=0, release=True, rest_accel=1.0):
    """classify one particle of mass 1 kg, fully reduced split (threshold inf) with a zero field
    outside the grid; returns (flags, v, turned)."""
    n = 1
    x = np.array([[0.05, 0.05, 0.05]])
    vv = np.array([v], dtype=float)
    w = np.ones((1, 3))
    ff = np.array([f], dtype=float)
    mass = np.ones(1)
    radius = np.full(1, 0.05)
    fl = np.array([flags], dtype=np.uint8)
    u = np.zeros((1, 3))
    ins = np.array([inside], dtype=np.uint8)
    org, h, shape = np.zeros(3), np.full(3, 0.1), np.array([2, 2, 2], dtype=np.int64)
    turned = np.zeros(1, dtype=np.uint8)
    S.classify(x, vv, w, ff, mass, radius, fl, n, u, ins, org, h, shape, np.zeros((2, 2)), False, 0.0,
               np.inf, 0.0, 1e-4, np.zeros((2, 2, 2), dtype=np.bool_), False, True, REST, RB, int(REDUCED),
               int(OUTLET), turned, 0.0, int(SLEEPING) if release else 0, RELEASED, FROZEN, G_Z, rest_accel)
    return int(fl[0]), vv[0], int(turned[0])


def test_freeze_keeps_a_reduced_particle_that_leaves_the_grid_reduced():
    fl, v, turned = run(RB, release=False)
    assert fl == RB and turned == 0 and np.all(v == 0.0)


def test_release_turns_a_leaving_reduced_particle_resolved_and_marks_it():
    fl, v, turned = run(RB)
    assert fl & RB == 0 and fl & RELEASED and turned == 1
    assert np.all(v == 0.0)  # starts from the field outside (zero)


def test_a_released_particle_freezes_only_at_rest_and_in_equilibrium():
    # still, but nothing carries it (falling): stays resolved
    fl, _, _ = run(RELEASED, v=(0.0, 0.0, 0.0), f=(0.0, 0.0, 0.0))
    assert fl == RELEASED
    # carried by its contacts (f = -m g) and still: frozen, the release mark cleared
    fl, v, turned = run(RELEASED, v=(0.0, 0.0, 0.005), f=(0.0, 0.0, 9.81))
    assert fl == RB | FROZEN and turned == 0 and np.all(v == 0.0)
    # in equilibrium but moving: stays resolved
    fl, _, _ = run(RELEASED, v=(0.1, 0.0, 0.0), f=(0.0, 0.0, 9.81))
    assert fl == RELEASED
    # without the acceleration test only the engine's sleep freezes it
    assert run(RELEASED, f=(0.0, 0.0, 9.81), rest_accel=0.0)[0] == RELEASED
    assert run(RELEASED | int(SLEEPING), rest_accel=0.0)[0] == RB | FROZEN


def test_frozen_stays_frozen_outside_and_is_plain_reduced_inside():
    assert run(RB | FROZEN, v=(0.0, 0.0, 0.0))[0] == RB | FROZEN
    fl, _, turned = run(RB | FROZEN, inside=1)
    assert fl == RB and turned == 0
    fl, _, _ = run(RELEASED, inside=1)  # back in the grid: reduced by the field (threshold inf)
    assert fl == RB


def test_never_released_rows_outside_freeze_at_rest_as_before():
    assert run(0, v=(0.0, 0.0, 0.001))[0] == RB | FROZEN
    assert run(0, v=(0.5, 0.0, 0.0))[0] == 0
    assert run(0, v=(0.0, 0.0, 0.001), release=False)[0] == RB


def test_outlet_rows_are_untouched():
    assert run(int(OUTLET))[0] == int(OUTLET)


def test_exits_are_checked():
    g = GridSpec((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (2, 2, 2))
    with pytest.raises(ValueError, match="exits must be one of"):
        AdaptiveSplit(None, False, 4, g, exits="melt")
    with pytest.raises(ValueError, match="rest_accel"):
        AdaptiveSplit(None, False, 4, g, exits="release", rest_accel=0.0)
