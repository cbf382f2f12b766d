"""Wall and body geometry of the scenes (pile hopper, blade plates and bed box).

Functions here return the engine's state objects (:class:`Walls`, :class:`KinematicBodies`)
built from a spec; they hold no simulation state.
"""
from __future__ import annotations

import math

import numpy as np

from granrom.core.dem.state import KinematicBodies, Particles, Walls
from granrom.core.scene.spec import BladeSpec, PileSpec


def pile_walls(spec: PileSpec) -> Walls:
    """The hopper: two 48-degree sidewalls from the outlet to the plateau, plateau strips with
    end walls, and frictionless front/rear walls (all one-sided, normals into the domain).

    Coordinates: z = 0 is the outlet plane, the opening is |x| < outlet_width / 2.
    """
    W, P, D, H = spec.outlet_width_eff, spec.plateau_width_eff, spec.depth_eff, spec.hopper_height
    a = math.radians(spec.wall_angle_deg)
    c, s = math.cos(a), math.sin(a)
    dmax = spec.sizes.d_max
    hv = 0.5 * D + 2 * dmax  # plates reach past the front/rear walls so no edge is exposed
    L = math.hypot(0.5 * (P - W), H)
    mu, mur = spec.sidewall_friction, spec.sidewall_rolling_friction
    w = Walls()
    w.add("front", (0.0, -0.5 * D, 0.0), (0, 0, 1), (1, 0, 0), friction=spec.frontrear_friction, rolling_friction=0.0)
    w.add("rear", (0.0, 0.5 * D, 0.0), (1, 0, 0), (0, 0, 1), friction=spec.frontrear_friction, rolling_friction=0.0)
    mid_l = np.array([-0.25 * (W + P), 0.0, 0.5 * H])
    w.add("sidewall_left", mid_l, (-c, 0, s), (0, -1, 0), half_u=0.5 * L, half_v=hv, friction=mu, rolling_friction=mur)
    mid_r = np.array([0.25 * (W + P), 0.0, 0.5 * H])
    w.add("sidewall_right", mid_r, (c, 0, s), (0, 1, 0), half_u=0.5 * L, half_v=hv, friction=mu, rolling_friction=mur)
    m = spec.plateau_margin_eff
    S = spec.half_span
    if m > 0:
        # strips from the sidewall top outward, reaching past the end walls
        hu = 0.5 * (m + dmax)
        w.add("plateau_left", (-(0.5 * P + hu), 0.0, H), (1, 0, 0), (0, 1, 0), half_u=hu,
              half_v=hv, friction=mu, rolling_friction=mur)
        w.add("plateau_right", ((0.5 * P + hu), 0.0, H), (1, 0, 0), (0, 1, 0), half_u=hu,
              half_v=hv, friction=mu, rolling_friction=mur)
    w.add("end_left", (-S, 0.0, H), (0, 1, 0), (0, 0, 1), friction=mu, rolling_friction=mur)
    w.add("end_right", (S, 0.0, H), (0, 0, 1), (0, 1, 0), friction=mu, rolling_friction=mur)
    return w


def inside_hopper(spec: PileSpec, x: np.ndarray, radius: np.ndarray | float = 0.0) -> np.ndarray:
    """(n,) bool: sphere centres x (n, 3) at least ``radius`` inside the fluid domain
    (above the sidewalls / plateau, between the walls), or inside the outlet slot below z = 0."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(x),))
    W, P, D, H = spec.outlet_width_eff, spec.plateau_width_eff, spec.depth_eff, spec.hopper_height
    a = math.radians(spec.wall_angle_deg)
    c, s = math.cos(a), math.sin(a)
    ax = np.abs(x[:, 0])
    ok_y = np.abs(x[:, 1]) <= 0.5 * D - r
    ok_ends = ax <= spec.half_span - r
    # signed distance to the sidewall plane (normal (s, 0, c) on the right side mirrored)
    dist_side = -(ax - 0.5 * W) * s + x[:, 2] * c
    in_funnel = (x[:, 2] >= 0) & (x[:, 2] <= H) & (dist_side >= r)
    above = (x[:, 2] >= H + r) & ok_ends
    above_funnel = (x[:, 2] > H) & (ax <= 0.5 * P) & (dist_side >= r)
    in_slot = (x[:, 2] < 0) & (ax <= 0.5 * W - r)
    return ok_y & ok_ends & (in_funnel | above | above_funnel | in_slot)


def blade_profile(spec: BladeSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cross-section of the blade relative to the cutting edge: (edge, joint, top) points (3,) each, m."""
    a1 = math.radians(spec.lower_plate_angle_deg)
    a2 = math.radians(spec.lower_plate_angle_deg + spec.bend_angle_deg)
    edge = np.zeros(3)
    joint = edge + spec.lower_plate_height * np.array([-math.cos(a1), 0.0, math.sin(a1)])
    top = joint + spec.upper_plate_height * np.array([-math.cos(a2), 0.0, math.sin(a2)])
    return edge, joint, top


def blade_bodies_and_walls(spec: BladeSpec, edge_position: np.ndarray) -> tuple[KinematicBodies, Walls]:
    """The bed box (floor, side and end walls) and the blade: a kinematic body ``"blade"``
    (reference point = middle of the cutting edge, at ``edge_position`` (3,), m) carrying two
    two-sided plates of width ``blade_width_eff``."""
    L, Wb = spec.bed_length, spec.bed_width_eff
    mu, mur = spec.wall_friction, spec.wall_rolling_friction
    w = Walls()
    w.add("floor", (0.5 * L, 0.0, 0.0), (1, 0, 0), (0, 1, 0), friction=mu, rolling_friction=mur)
    w.add("side_front", (0.5 * L, -0.5 * Wb, 0.0), (0, 0, 1), (1, 0, 0), friction=mu, rolling_friction=mur)
    w.add("side_rear", (0.5 * L, 0.5 * Wb, 0.0), (1, 0, 0), (0, 0, 1), friction=mu, rolling_friction=mur)
    w.add("end_start", (0.0, 0.0, 0.0), (0, 1, 0), (0, 0, 1), friction=mu, rolling_friction=mur)
    w.add("end_finish", (L, 0.0, 0.0), (0, 0, 1), (0, 1, 0), friction=mu, rolling_friction=mur)
    bodies = KinematicBodies()
    pos = np.asarray(edge_position, dtype=np.float64)
    b = bodies.add("blade", pos, mass=spec.blade_mass)
    edge, joint, top = blade_profile(spec)
    hw = 0.5 * spec.blade_width_eff
    for name, p0, p1 in (("blade_lower", edge, joint), ("blade_upper", joint, top)):
        t = p1 - p0
        length = float(np.linalg.norm(t))
        w.add(name, pos + 0.5 * (p0 + p1), t / length, (0, 1, 0), half_u=0.5 * length, half_v=hw,
              friction=spec.blade_friction, rolling_friction=spec.blade_rolling_friction, one_sided=False,
              body=b, body_position=pos)
    return bodies, w


def distance_to_walls(walls: Walls, x: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(n,) smallest signed gap (m) between spheres x (n, 3), radius (n,) and the static
    one-sided walls: negative = overlapping (centre-to-rectangle distance minus radius; for
    one-sided walls a centre behind the plane inside the rectangle counts as inside)."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    best = np.full(len(x), np.inf)
    for i in range(walls.count):
        d = x - walls.point[i]
        du = d @ walls.axis_u[i]
        dv = d @ walls.axis_v[i]
        dn = d @ walls.normal[i]
        cu = np.clip(du, -walls.half_u[i], walls.half_u[i])
        cv = np.clip(dv, -walls.half_v[i], walls.half_v[i])
        dist = np.sqrt((du - cu) ** 2 + (dv - cv) ** 2 + dn**2)
        inside = (du == cu) & (dv == cv)
        if walls.one_sided[i]:
            signed = np.where(inside, dn, dist)
        else:
            signed = dist
        best = np.minimum(best, signed - radius)
    return best


def hopper_volume(spec: PileSpec) -> float:
    """Volume (m^3) of the hopper below the plateau."""
    return 0.5 * (spec.outlet_width_eff + spec.plateau_width_eff) * spec.hopper_height * spec.depth_eff


def bed_surface_height(particles: Particles, area: float | None = None) -> float:
    """Height (m) of a bed's free surface: the median top (z + r) of the highest layer.

    ``area`` (m^2, the bed's footprint) sets how many particles make one layer; without it the
    top 5% of particles are used.
    """
    n = particles.n
    if n == 0:
        return 0.0
    top = particles.x[:n, 2] + particles.radius[:n]
    if area is not None:
        d = 2.0 * float(np.median(particles.radius[:n]))
        k = int(max(1, min(n, area / (d * d))))
    else:
        k = max(1, n // 20)
    return float(np.median(np.sort(top)[-k:]))
