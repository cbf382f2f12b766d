"""What the live view (``/view``) draws, read from the loop: scene geometry, a particle sample,
the applied controls and the training-envelope check that decides the page's warning.

Everything here is read from another thread than the loop's (the view's WebSocket handler):
plain reads of arrays the loop may be rewriting, so a frame can mix two ticks; the loop is
never waited on. Lengths are world metres, x-z plane (the scenes are quasi-2D in y).

The envelope check (:func:`envelope_report`) is the page's extrapolation warning. The
predictor's own flag (``Prediction.extrapolating``, published as ``FLAG_EXTRAPOLATING``) is
strict: any control outside the sampled ``[control_min, control_max]`` or any occupied voxel
that no training sample occupied. A service that has received no controls yet runs at zero,
and the pile's outlet envelope starts at the smallest *sampled* outlet velocity (0.006 m/s for
the shipped ``pile-1``), so the flag was on in every frame of a freshly started service. The
view warns only when the inputs are really outside:

- a model control beyond its envelope by more than :data:`CONTROL_TOLERANCE` of the envelope's
  span (the sampled extremes of a Latin hypercube stop short of the design range by about
  span / runs; 0 m/s against 0.006 m/s is not extrapolation);
- occupied voxels that no training sample occupied (the model has no coefficients there);
- neither while a scene runtime holds the material at rest because every control is exactly
  zero (``ReducedSimulation.static_at_zero_control``: the model is not used then).

The warning says which input it is (name, value, range; or how many voxels).
"""
from __future__ import annotations

import math
import weakref

import numpy as np

from granrom.server.modelinfo import control_names_of, envelope_of

CONTROL_TOLERANCE = 0.02
"""A control counts as outside the training envelope beyond this fraction of its span."""

PARTICLES_MAX = 5000
"""Upper bound of the particle sample a client may ask for (``?particles=``)."""

_static: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()
_unseen: "weakref.WeakKeyDictionary[object, np.ndarray]" = weakref.WeakKeyDictionary()
_units_cache: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


def _r(a, nd: int = 3) -> list:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


# -- geometry ---------------------------------------------------------------------------------
def pile_outline(spec) -> dict:
    """The hopper of a :class:`~granrom.core.scene.spec.PileSpec` in x-z (see
    :func:`granrom.core.scene.geometry.pile_walls`): one polyline per side (end wall top, plateau
    strip, 48-degree sidewall down to the outlet edge), the outlet opening at z = 0 with its sink
    plane, and the emitter box (its x is a control)."""
    W, P, H, S = spec.outlet_width_eff, spec.plateau_width_eff, spec.hopper_height, spec.half_span
    box = spec.emitter_box_size
    top = max(spec.emitter_bottom + box[2], spec.grid().extent[2])
    left = [[-S, top], [-S, H], [-0.5 * P, H], [-0.5 * W, 0.0]]
    right = [[x * -1.0, z] for x, z in left]
    return {"walls": [{"name": "hopper_left", "pts": _r(left)}, {"name": "hopper_right", "pts": _r(right)}],
            "outlet": {"x0": round(-0.5 * W, 4), "x1": round(0.5 * W, 4), "z": 0.0, "z_sink": round(spec.sink_z, 4)},
            "emitter": {"width": round(box[0], 4), "z0": round(spec.emitter_bottom, 4),
                        "z1": round(spec.emitter_bottom + box[2], 4)}}


def blade_polyline(spec, edge) -> list:
    """The blade's cross-section (cutting edge, bend, top), world x-z, m."""
    from granrom.core.scene.geometry import blade_profile

    e = np.asarray(edge, dtype=np.float64)
    return _r([[float(e[0] + p[0]), float(e[2] + p[2])] for p in blade_profile(spec)])


def _spec_of(rt, svc):
    spec = getattr(rt, "spec", None)
    if spec is not None:
        return spec
    try:
        from granrom.server.runtimes.scene import spec_for

        return spec_for(rt.model, svc.settings)[0]
    except Exception:  # a model without a scene spec the service can resolve: no geometry
        return None


def _static_geometry(rt, svc) -> dict | None:
    try:
        return _static[rt]
    except (KeyError, TypeError):
        pass
    spec = _spec_of(rt, svc)
    g: dict | None = None
    if spec is not None and spec.scene == "pile":
        g = {"scene": "pile", **pile_outline(spec)}
    elif spec is not None and spec.scene == "blade":
        init = getattr(getattr(rt, "scene", None), "initial", None)
        surface = float(getattr(init, "bed_surface", 0.0) or spec.bed_thickness)
        g = {"scene": "blade", "walls": [], "spec": spec}
        if getattr(rt, "bodies", None) is not None:  # a scene runtime: the bed is in the world frame
            L = float(spec.bed_length)
            top = round(max(surface, 0.0) + 0.6, 3)  # the end walls are planes; drawn to 0.6 m over the bed
            g["walls"] = [{"name": "bed_box", "pts": _r([[0.0, top], [0.0, 0.0], [L, 0.0], [L, top]])}]
            g["bed"] = {"x0": 0.0, "x1": round(L, 4), "z0": 0.0, "z1": round(surface, 4)}
    try:
        _static[rt] = g
    except TypeError:
        pass
    return g


def geometry(rt, svc) -> dict | None:
    """The scene's geometry in world x-z, m: ``walls`` (named polylines), and for the pile the
    ``outlet`` (opening x0..x1 at z, the sink plane) and ``emitter`` box (x0..x1, z0..z1, rate);
    for the blade the ``blade`` polyline at the body's current position and the ``bed`` extent.
    None when the model's scene spec is unknown."""
    g = _static_geometry(rt, svc)
    if g is None:
        return None
    out = {k: v for k, v in g.items() if k != "spec"}
    if g["scene"] == "pile":
        em = getattr(getattr(rt, "scene", None), "emitter", None)
        e = dict(g["emitter"])
        cx = float(em.centre[0]) if em is not None else 0.0
        e.update(x0=round(cx - 0.5 * e["width"], 4), x1=round(cx + 0.5 * e["width"], 4),
                 rate=float(em.rate) if em is not None else 0.0)
        out["emitter"] = e
        ol = getattr(rt, "outlet", None)
        out["outlet"] = dict(g["outlet"], velocity=float(ol.velocity) if ol is not None else None)
    else:
        bodies = getattr(rt, "bodies", None)
        edge = bodies.position[0] if bodies is not None and bodies.count else np.zeros(3)
        out["blade"] = blade_polyline(g["spec"], edge)
    return out


# -- particles --------------------------------------------------------------------------------
PARTICLE_UNIT = 1e-4
"""The particle sample's x, z and radius are integers in this unit (m): 0.1 mm, and JSON
integers encode about four times faster than floats (1e4 particles at 10 Hz)."""


def particle_sample(rt, cap: int) -> dict | None:
    """Up to ``cap`` particles (every k-th row, so the sample is stable between frames): x, z and
    radius as integers in ``unit`` m (:data:`PARTICLE_UNIT`), and a state per particle (0 reduced,
    1 resolved, 2 in the outlet). None without particles (predict mode)."""
    p = getattr(rt, "particles", None)
    if p is None or cap <= 0:
        return None
    from granrom.core.dem.state import OUTLET, REDUCED

    n = int(min(p.n, len(p.x), len(p.radius), len(p.flags)))
    step = max(1, math.ceil(n / cap))
    idx = np.arange(0, n, step)
    x = np.asarray(p.x)[idx]
    fl = np.asarray(p.flags)[idx]
    state = np.where(fl & OUTLET, 2, np.where(fl & REDUCED, 0, 1))
    q = lambda a: np.rint(np.asarray(a, dtype=np.float64) / PARTICLE_UNIT).astype(np.int64).tolist()  # noqa: E731
    return {"n": n, "shown": int(idx.size), "unit": PARTICLE_UNIT, "x": q(x[:, 0]), "z": q(x[:, 2]),
            "r": q(np.asarray(p.radius)[idx]), "state": state.astype(int).tolist()}


# -- controls and the envelope ----------------------------------------------------------------
def applied_controls(loop, rt) -> dict[str, float]:
    """The controls the runtime steps with: the loop's current values (after the watchdog),
    missing ones 0, clamped into a scene runtime's hard limits."""
    try:
        cur = dict(loop._current_controls())
    except RuntimeError:  # the dict changed size while copied (the loop thread)
        cur = dict(loop._current_controls())
    clamp = getattr(rt, "_clamp", None)
    out = {}
    for n in rt.control_names:
        v = float(cur.get(n, 0.0))
        out[n] = clamp(n, v) if clamp is not None else v
    return out


def _units(rt, svc) -> dict[str, str]:
    try:
        return _units_cache[rt]
    except (KeyError, TypeError):
        pass
    try:
        units = {k: str(v[0]) for k, v in _spec_of(rt, svc).all_controls.items()}
    except Exception:  # no scene spec: no units
        units = {}
    try:
        _units_cache[rt] = units
    except TypeError:
        pass
    return units


def controls_table(rt, svc, values: dict[str, float]) -> list[dict]:
    """Per control: name, value, unit, the training envelope (min, max; model controls only)
    and whether the model takes it."""
    env = envelope_of(rt.model)
    units = _units(rt, svc)
    model_names = set(control_names_of(rt.model))
    rows = []
    for n, v in values.items():
        lo, hi = env.get(n, (None, None))
        rows.append({"name": n, "value": round(v, 6), "unit": units.get(n, ""), "model": n in model_names,
                     "min": None if lo is None or not math.isfinite(lo) else round(lo, 6),
                     "max": None if hi is None or not math.isfinite(hi) else round(hi, 6)})
    return rows


def _unseen_mask(model) -> np.ndarray | None:
    try:
        return _unseen[model]
    except (KeyError, TypeError):
        pass
    env = getattr(model, "envelope", None)
    freq = getattr(env, "occupancy_frequency", None)
    mask = None if freq is None else np.asarray(freq).reshape(-1) <= 0.0
    try:
        _unseen[model] = mask
    except TypeError:
        pass
    return mask


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def envelope_report(rt, table: list[dict], occupancy) -> dict:
    """Whether the inputs are really outside the model's training envelope (module docstring):
    ``{"outside", "at_rest", "controls": [{name, value, min, max, unit}], "unseen_voxels",
    "occupied", "message"}``; ``message`` names the inputs (None when inside)."""
    model_rows = [r for r in table if r["model"]]
    at_rest = bool(getattr(getattr(rt, "sim", None), "static_at_zero_control", False)) and bool(model_rows) \
        and all(r["value"] == 0.0 for r in model_rows)
    occ = np.asarray(occupancy).reshape(-1) != 0 if occupancy is not None else None
    occupied = int(np.count_nonzero(occ)) if occ is not None else 0
    mask = _unseen_mask(rt.model)
    unseen = int(np.count_nonzero(mask & occ)) if mask is not None and occ is not None and mask.size == occ.size else 0
    outside = []
    for r in model_rows:
        lo, hi, v = r["min"], r["max"], r["value"]
        if lo is None or hi is None:
            continue
        tol = CONTROL_TOLERANCE * (hi - lo)
        if v < lo - tol or v > hi + tol:
            outside.append({k: r[k] for k in ("name", "value", "min", "max", "unit")})
    if at_rest:
        outside, unseen_reported = [], 0
    else:
        unseen_reported = unseen
    parts = []
    for c in outside:
        u = f" {c['unit']}" if c["unit"] else ""
        parts.append(f"{c['name']} = {_fmt(c['value'])}{u} is outside the training range "
                     f"[{_fmt(c['min'])}, {_fmt(c['max'])}]{u}")
    if unseen_reported:
        parts.append(f"{unseen_reported} voxel{'s' if unseen_reported != 1 else ''} occupied that training never saw "
                     f"(of {occupied} occupied)")
    return {"outside": bool(parts), "at_rest": at_rest, "controls": outside, "unseen_voxels": unseen,
            "occupied": occupied, "message": "; ".join(parts) or None}
