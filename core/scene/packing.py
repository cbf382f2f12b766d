"""Fast initial states without a resolved DEM run: non-overlapping spheres packed under a surface.

:func:`pack_spheres` places spheres of given radii by random sequential addition (RSA) in an
allowed region below a surface ``z <= top(x, y) + level``: candidate positions are drawn in
numpy (uniform in the region's bounding box, filtered by the region's mask and the walls), and
a numba kernel accepts them one after the other when they overlap no sphere already placed
(a cell list of side >= the largest diameter, so 27 cells cover every possible contact).
Spheres are placed largest first. ``level`` is chosen so that the region's volume holds the
spheres at ``packing_fraction`` (Monte Carlo volume, bisection); spheres that still find no
place after a few rounds get a raised ``level`` (the region grows upward by half a diameter at a
time), so the requested count is always placed.

RSA jams near a solid fraction of ~0.38 (one size) to ~0.45 (the pile's mixture), well below
a poured bed's ~0.6: the packed heap is about 1.5x taller than a settled one of the same mass.
That is what the reduced runtime needs (occupancy under the surface); a resolved engine started
from it settles the material in a fraction of a second.

Scene helpers: :func:`pack_pile` (a flat-topped or heaped fill of the hopper by count, mass or
fraction of the hopper volume) and :func:`pack_blade_bed` (a flat bed, clear of the blade).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from granrom.core.scene.geometry import bed_surface_height, hopper_volume
from granrom.core.scene.kernels import rsa_insert

DEFAULT_PACKING_FRACTION = 0.3
"""Solid fraction assumed when sizing the region (RSA reaches it without many retries)."""


@dataclass
class Packing:
    """Result of :func:`pack_spheres`.

    Attributes:
        x: (n, 3) centres, m. radius: (n,) radii, m.
        level: final surface offset (m) added to ``top(x, y)``.
        rounds: candidate rounds used. solid_fraction: solid volume / region volume at ``level``.
    """

    x: np.ndarray
    radius: np.ndarray
    level: float
    rounds: int
    solid_fraction: float


Region = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""allowed(x (m, 3), r (m,)) -> (m,) bool: a sphere of radius r centred at x fits there."""


def _walls_ok(walls, x: np.ndarray, r: np.ndarray, gap: float) -> np.ndarray:
    if walls is None or walls.count == 0:
        return np.ones(len(x), dtype=bool)
    from granrom.core.scene.geometry import distance_to_walls

    return distance_to_walls(walls, x, r) >= gap


def pack_spheres(radius: np.ndarray, lo, hi, *, allowed: Region | None = None, walls=None,
                 top: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                 packing_fraction: float = DEFAULT_PACKING_FRACTION, seed: int = 0, gap: float | None = None,
                 candidates: int = 6, rounds_per_raise: int = 4, max_rounds: int = 400,
                 volume_samples: int = 200_000) -> Packing:
    """Place spheres of ``radius`` (n,) m without overlap in the region below a surface.

    Args:
        radius: (n,) radii, m (any order; they are placed largest first, returned in input order).
        lo, hi: (3,) bounding box of the region, m (centres are drawn inside it).
        allowed: extra region test ``allowed(x, r) -> bool`` (e.g. inside a hopper); None = box only.
        walls: a :class:`granrom.core.dem.state.Walls`; centres must keep ``r + gap`` from every
            wall (one-sided walls: in front of them), checked with
            :func:`granrom.core.scene.geometry.distance_to_walls`.
        top: surface ``top(x, y) -> z`` (arrays, m); the region is ``z + r <= top + level``;
            None = flat ``z = lo_z`` (so ``level`` is the fill height above ``lo_z``).
        packing_fraction: solid fraction used to size the region (``level``).
        seed: random seed. gap: clearance between spheres and from walls, m (default 1e-4 x the
            smallest diameter).
        candidates: candidate positions per unplaced sphere and round.
        rounds_per_raise: rounds without finishing after which the surface rises by half the
            largest diameter.
        max_rounds: give up (ValueError) after this many rounds.

    Returns:
        :class:`Packing` (``x`` in the input order of ``radius``).
    """
    r = np.asarray(radius, dtype=np.float64).reshape(-1)
    n = len(r)
    lo = np.asarray(lo, dtype=np.float64).reshape(3)
    hi = np.asarray(hi, dtype=np.float64).reshape(3)
    if n == 0:
        return Packing(np.zeros((0, 3)), r, 0.0, 0, 0.0)
    if np.any(~np.isfinite(r)) or np.any(r <= 0):
        raise ValueError("radii must be positive and finite")
    if np.any(hi <= lo):
        raise ValueError(f"bounding box needs hi > lo, got lo={lo}, hi={hi}")
    if not 0 < packing_fraction < 0.74:
        raise ValueError(f"packing_fraction must be in (0, 0.74), got {packing_fraction}")
    if candidates < 1 or rounds_per_raise < 1 or max_rounds < 1:
        raise ValueError("candidates, rounds_per_raise and max_rounds must be >= 1")
    rmax = float(r.max())
    if gap is None:
        gap = 2e-4 * float(r.min())
    rng = np.random.default_rng(seed)
    topf = top if top is not None else (lambda x, y: np.full(np.shape(x), lo[2]))

    def region(x: np.ndarray, rr: np.ndarray, level: float) -> np.ndarray:
        ok = np.all((x >= lo + rr[:, None]) & (x <= hi - rr[:, None]), axis=1)
        ok &= x[:, 2] + rr <= topf(x[:, 0], x[:, 1]) + level
        if allowed is not None and ok.any():
            idx = np.flatnonzero(ok)
            ok[idx] = allowed(x[idx], rr[idx])
        if ok.any():
            idx = np.flatnonzero(ok)
            ok[idx] = _walls_ok(walls, x[idx], rr[idx], gap)
        return ok

    # level from the region's Monte Carlo volume (with the mean radius as the margin)
    solid = float(np.sum(4.0 / 3.0 * np.pi * r**3))
    box_vol = float(np.prod(hi - lo))
    s = lo + rng.random((volume_samples, 3)) * (hi - lo)
    rm = np.full(volume_samples, float(np.mean(r)))
    base_ok = region(s, rm, np.inf)
    ztop_s = topf(s[:, 0], s[:, 1])
    need = solid / packing_fraction

    def vol(level: float) -> float:
        return box_vol * float(np.mean(base_ok & (s[:, 2] + rm <= ztop_s + level)))

    span = float(hi[2] - lo[2])
    zmin = float(np.min(ztop_s)) if len(ztop_s) else lo[2]
    a, b = lo[2] - zmin - span, hi[2] - float(np.min(ztop_s)) + span
    for _ in range(60):
        mid = 0.5 * (a + b)
        if vol(mid) < need:
            a = mid
        else:
            b = mid
    level = b

    order = np.argsort(-r, kind="stable")
    rs = np.ascontiguousarray(r[order])
    cell = 2.0 * rmax + gap
    dims = np.maximum(1, np.ceil((hi - lo) / cell).astype(np.int64))
    head = np.full(int(np.prod(dims)), -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    placed = np.zeros(n, dtype=np.uint8)
    pos = np.zeros((n, 3))
    rounds = 0
    stale = 0
    while True:
        todo = np.flatnonzero(placed == 0)
        if len(todo) == 0:
            break
        if rounds >= max_rounds:
            raise ValueError(f"could not place {len(todo)} of {n} spheres in {max_rounds} rounds; the region "
                             f"is too small or blocked (bounding box {lo}..{hi})")
        rounds += 1
        # owner-major candidates: each unplaced sphere tries `candidates` positions, largest first
        own = np.repeat(todo, candidates)
        c = lo + rng.random((len(own), 3)) * (hi - lo)
        # draw z uniformly between the box bottom and the surface, not the whole box height
        zt = np.minimum(topf(c[:, 0], c[:, 1]) + level, hi[2])
        c[:, 2] = lo[2] + rng.random(len(own)) * np.maximum(zt - lo[2], 0.0)
        ok = region(c, rs[own], level)
        c, own = np.ascontiguousarray(c[ok]), np.ascontiguousarray(own[ok])
        got = rsa_insert(c, own, rs, placed, pos, head, nxt, lo, cell, dims, gap) if len(own) else 0
        stale = stale + 1 if got < max(1, len(todo) // 20) else 0
        if stale >= rounds_per_raise:
            if float(np.min(zt)) >= hi[2] if len(zt) else True:
                raise ValueError(f"{len(todo) - got} of {n} spheres do not fit below the top of the bounding box "
                                 f"(z = {hi[2]:.3f} m); fewer or smaller spheres, or a larger region")
            level += rmax
            stale = 0
    out = np.empty_like(pos)
    out[order] = pos
    return Packing(x=out, radius=r, level=float(level), rounds=rounds, solid_fraction=solid / max(vol(level), 1e-300))


# -- scenes ------------------------------------------------------------------------------

def _diameters(sizes, density: float, n: int | None, mass: float | None, rng) -> np.ndarray:
    if (n is None) == (mass is None):
        raise ValueError("give exactly one of n (count) and mass (kg)")
    if n is not None:
        if n < 1:
            raise ValueError(f"need at least one particle, got n={n}")
        return sizes.sample(int(n), rng)
    if not mass > 0:
        raise ValueError(f"mass must be > 0 kg, got {mass}")
    return sizes.sample_mass(float(mass), density, rng)


def pile_fill_mass(spec, fill: float, bulk_fraction: float = 0.6) -> float:
    """kg of material filling ``fill`` of the hopper's volume at a bulk solid fraction (as
    :func:`granrom.core.scene.pile_state.fill_pile`'s default, 0.5 of the volume at 0.6)."""
    if not 0 < fill <= 1:
        raise ValueError(f"fill must be in (0, 1], got {fill}")
    return fill * hopper_volume(spec) * bulk_fraction * spec.material.density


def pack_pile(spec, n: int | None = None, mass: float | None = None, fill: float | None = None,
              heap_angle_deg: float = 0.0, heap_x: float = 0.0, diameters: np.ndarray | None = None,
              seed: int = 0, packing_fraction: float = DEFAULT_PACKING_FRACTION):
    """Particles filling the pile's hopper from the bottom (no resolved DEM run).

    Give one of ``n`` (count), ``mass`` (kg) or ``fill`` (fraction of the hopper volume at a
    bulk solid fraction 0.6, as ``fill_pile``), or the ``diameters`` themselves (m); sizes are
    drawn from the spec's mixture. The surface is flat (``heap_angle_deg = 0``) or a heap
    peaking at ``heap_x`` (m) with that slope. Every centre is inside the hopper, at least its
    radius from the walls and above the outlet plane (z >= r). Returns a
    :class:`~granrom.core.dem.state.Particles` at rest.
    """
    from granrom.core.dem.state import Particles
    from granrom.core.scene.geometry import inside_hopper, pile_walls

    rng = np.random.default_rng(seed)
    if diameters is None:
        if fill is not None:
            if n is not None or mass is not None:
                raise ValueError("give only one of n, mass and fill")
            mass = pile_fill_mass(spec, fill)
        d = _diameters(spec.sizes, spec.material.density, n, mass, rng)
    else:
        d = np.asarray(diameters, dtype=np.float64).reshape(-1)
    g = spec.grid()
    S = spec.half_span
    top = float(g.origin[2] + g.extent[2])
    lo = (-S, -0.5 * spec.depth_eff, 0.0)
    hi = (S, 0.5 * spec.depth_eff, max(top, spec.hopper_height + 2 * spec.sizes.d_max) + 50 * spec.sizes.d_max)
    tan = math.tan(math.radians(heap_angle_deg))
    topf = (lambda x, y: -tan * np.abs(x - heap_x)) if heap_angle_deg else None
    pk = pack_spheres(0.5 * d, lo, hi, allowed=lambda x, r: inside_hopper(spec, x, r), walls=pile_walls(spec),
                      top=topf, seed=seed, packing_fraction=packing_fraction)
    return Particles.from_arrays(pk.x, pk.radius, spec.material.density)


def fcc_fill(diameter: float, lo, hi, *, solid_fraction: float = 0.6, walls=None,
             allowed: Region | None = None, seed: int = 0, spacing: float = 1.01) -> np.ndarray:
    """Centres (k, 3) of equal spheres on a face-centred cubic lattice filling the box lo..hi.

    Nearest neighbours are ``spacing * diameter`` apart (solid fraction 0.74 / spacing^3 = 0.72
    at 1.01); random sites are left empty to reach ``solid_fraction`` (<= that). Centres keep
    their radius inside the box, from the ``walls`` and satisfy ``allowed(x, r)``. Spheres
    never overlap (each sits within a jitter of 0.4 (spacing - 1) d of its site).
    """
    rng = np.random.default_rng(seed)
    lo = np.asarray(lo, dtype=np.float64).reshape(3)
    hi = np.asarray(hi, dtype=np.float64).reshape(3)
    d = float(diameter)
    if not d > 0 or spacing < 1:
        raise ValueError(f"need diameter > 0 and spacing >= 1, got {diameter}, {spacing}")
    phi_max = math.pi / (3 * math.sqrt(2)) / spacing**3
    if not 0 < solid_fraction <= phi_max + 1e-12:
        raise ValueError(f"solid_fraction must be in (0, {phi_max:.3f}] at spacing {spacing}, got {solid_fraction}")
    c = spacing * d * math.sqrt(2.0)
    r = 0.5 * d
    jit = 0.4 * (spacing - 1.0) * d / math.sqrt(3.0)  # max jitter per component
    m = r + jit + 1e-6 * d  # sites keep the radius plus the jitter from the box faces
    n = np.maximum(1, np.floor((hi - lo - 2 * m) / c).astype(int) + 2)
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]) * c
    g = np.stack(np.meshgrid(*(np.arange(k) for k in n), indexing="ij"), -1).reshape(-1, 3) * c
    x = (g[:, None, :] + base[None, :, :]).reshape(-1, 3) + lo + m
    x = x[np.all(x <= hi - m, axis=1)]
    x = x + rng.uniform(-1, 1, x.shape) * jit
    rr = np.full(len(x), r)
    ok = np.all((x >= lo + r) & (x <= hi - r), axis=1)
    if allowed is not None:
        ok &= allowed(x, rr)
    ok &= _walls_ok(walls, x, rr, 1e-6 * d)
    x = x[ok]
    keep = rng.random(len(x)) < solid_fraction / phi_max
    return x[keep]


def pack_blade_bed(spec, thickness: float | None = None, walls=None, seed: int = 0, solid_fraction: float = 0.6):
    """A flat bed of the given ``thickness`` (m, default ``spec.bed_thickness``) filling the
    blade's bed box at a settled bed's solid fraction (0.6), without a resolved DEM run.

    The bed is an FCC lattice of the spec's (single) diameter with random empty sites
    (:func:`fcc_fill`): a flat surface at the thickness, no overlaps. ``walls``: the scene's
    walls including the blade plates (particles keep clear of them; default: the bed box only).
    Returns (particles, surface height m: the median top of the highest layer).
    """
    from granrom.core.dem.state import Particles
    from granrom.core.scene.geometry import blade_bodies_and_walls

    if len(spec.sizes.diameters) != 1:
        raise ValueError("pack_blade_bed needs a single particle size (the FCC bed); use pack_spheres otherwise")
    H = float(spec.bed_thickness if thickness is None else thickness)
    if not H > spec.sizes.d_max:
        raise ValueError(f"bed thickness must exceed the particle diameter, got {H} m")
    L, W = spec.bed_length, spec.bed_width_eff
    if walls is None:
        _, walls = blade_bodies_and_walls(spec, np.array([spec.start_x, 0.0, H + 10.0]))
    x = fcc_fill(spec.sizes.d_max, (0.0, -0.5 * W, 0.0), (L, 0.5 * W, H), solid_fraction=solid_fraction,
                 walls=walls, seed=seed)
    p = Particles.from_arrays(x, np.full(len(x), 0.5 * spec.sizes.d_max), spec.material.density)
    return p, bed_surface_height(p, area=L * W)
