"""Walls and plates of a scene as finite quads for drawing (ParaView and friends).

A wall of :class:`~granrom.core.dem.state.Walls` is a rectangle ``point + s axis_u + t axis_v``,
``|s| <= half_u``, ``|t| <= half_v``; planes have infinite half-extents. For drawing, every
infinite extent is cut to the scene box: the quad spans the box's shadow on the plane (the
range of the box corners' coordinates along that axis), which for the axis-aligned planes of
the granrom scenes is exactly the box face. Walls attached to a body are placed at the body's
position of the frame (``point = body_position[body] + local_point``).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from granrom.core.dem.state import Walls


def scene_walls(spec: Any) -> Walls:
    """The walls of a scene spec (pile hopper; blade bed box and plates, body walls relative to
    the blade's reference point through ``local_point``)."""
    from granrom.core.scene.geometry import blade_bodies_and_walls, pile_walls
    from granrom.core.scene.spec import BladeSpec, PileSpec

    if isinstance(spec, PileSpec):
        return pile_walls(spec)
    if isinstance(spec, BladeSpec):
        return blade_bodies_and_walls(spec, np.zeros(3))[1]
    raise ValueError(f"not a scene spec: {type(spec).__name__}")


def placed_points(walls: Walls, body_position: np.ndarray) -> np.ndarray:
    """(W, 3) wall centres, m, with body walls at ``body_position`` (B, 3) + their local offset."""
    pts = np.array(walls.point, dtype=np.float64, copy=True)
    m = walls.body >= 0
    if m.any():
        bp = np.asarray(body_position, dtype=np.float64).reshape(-1, 3)
        if int(walls.body[m].max()) >= bp.shape[0]:
            raise ValueError(f"walls refer to body {int(walls.body[m].max())} but the frame has {bp.shape[0]} bodies")
        pts[m] = bp[walls.body[m]] + walls.local_point[m]
    return pts


def finite_corners(walls: Walls, body_position: np.ndarray) -> np.ndarray:
    """(k, 3) corners (m) of the walls whose both half-extents are finite."""
    pts = placed_points(walls, body_position)
    out = []
    for i in range(walls.count):
        hu, hv = float(walls.half_u[i]), float(walls.half_v[i])
        if np.isfinite(hu) and np.isfinite(hv):
            for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                out.append(pts[i] + su * hu * walls.axis_u[i] + sv * hv * walls.axis_v[i])
    return np.asarray(out, dtype=np.float64).reshape(-1, 3)


def bounding_box(*point_sets: np.ndarray, pad: float = 0.0) -> np.ndarray:
    """(2, 3) [lower, upper] corner (m) of all the given (k, 3) point sets, widened by ``pad``."""
    pts = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in point_sets] or [np.zeros((0, 3))])
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise ValueError("no finite points to make a scene box of")
    return np.stack([pts.min(axis=0) - pad, pts.max(axis=0) + pad])


def wall_quads(walls: Walls, body_position: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The walls as quads.

    Args:
        walls: the scene's walls. body_position: (B, 3) body positions of the frame, m.
        box: (2, 3) scene box [lower, upper], m, that infinite extents are cut to.

    Returns:
        points (4 W, 3), m, and quads (W, 4) int64 point indices, counter-clockwise seen from
        the +normal side (so VTK's cell normal is the wall's normal).
    """
    box = np.asarray(box, dtype=np.float64).reshape(2, 3)
    corners = np.array([[box[i, 0], box[j, 1], box[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    pts = placed_points(walls, body_position)
    out = np.zeros((4 * walls.count, 3))
    for i in range(walls.count):
        u, v = walls.axis_u[i], walls.axis_v[i]
        rel = corners - pts[i]
        lims = []
        for axis, half in ((u, float(walls.half_u[i])), (v, float(walls.half_v[i]))):
            if np.isfinite(half):
                lims.append((-half, half))
            else:
                s = rel @ axis
                lims.append((float(s.min()), float(s.max())))
        (u0, u1), (v0, v1) = lims
        for q, (a, b) in enumerate(((u0, v0), (u1, v0), (u1, v1), (u0, v1))):
            out[4 * i + q] = pts[i] + a * u + b * v
    return out, np.arange(4 * walls.count, dtype=np.int64).reshape(-1, 4)
