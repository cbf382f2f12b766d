"""Read what the service needs from a loaded model (granrom.core.rom.modelfile), in one place."""
from __future__ import annotations

import math

import numpy as np

from granrom.core.grid import grid_of

__all__ = ["grid_of", "control_names_of", "force_names_of", "envelope_of", "allowed_ranges", "describe",
           "scores_of"]


def control_names_of(model) -> list[str]:
    return [str(n) for n in getattr(model, "control_names", ())]


def force_names_of(model) -> list[str]:
    return [str(n) for n in (getattr(model, "force_names", None) or ())]


def envelope_of(model) -> dict[str, tuple[float, float]]:
    """Training envelope: control name -> (min, max) in SI units."""
    env = getattr(model, "envelope", None)
    names = control_names_of(model)
    if env is not None and hasattr(env, "control_min"):  # granrom.core.rom.modelfile.Envelope
        return {n: (float(a), float(b)) for n, a, b in zip(names, env.control_min, env.control_max)}
    if isinstance(env, dict):
        return {str(k): (float(v[0]), float(v[1])) for k, v in env.items()}
    lo = getattr(model, "control_min", None)
    hi = getattr(model, "control_max", None)
    if lo is not None and hi is not None:
        return {n: (float(a), float(b)) for n, a, b in zip(names, lo, hi)}
    if env is not None:  # (nj, 2) array-like
        return {n: (float(r[0]), float(r[1])) for n, r in zip(names, env)}
    return {}


def allowed_ranges(model, margin: float, overrides: dict[str, tuple[float, float]],
                   limits: dict[str, tuple[float, float]] | None = None) -> dict[str, tuple[float, float]]:
    """Allowed control range: overrides, else the envelope widened by ``margin`` x span per side;
    then cut to the runtime's hard ``limits`` (every control of the scene has one, also those the
    model does not take: ``emitter_rate``, ``emitter_x``, ...)."""
    out: dict[str, tuple[float, float]] = {}
    for n, (lo, hi) in envelope_of(model).items():
        span = hi - lo if hi > lo else max(abs(hi), 1.0)
        out[n] = (lo - margin * span, hi + margin * span)
    for n in control_names_of(model):
        out.setdefault(n, (-math.inf, math.inf))
    out.update({k: (float(a), float(b)) for k, (a, b) in overrides.items()})
    for k, (lo, hi) in (limits or {}).items():
        a, b = out.get(k, (-math.inf, math.inf))
        a, b = max(a, float(lo)), min(b, float(hi))
        out[k] = (a, b) if a <= b else (float(lo), float(hi))
    return out


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def scores_of(model) -> dict:
    """Velocity (and force) head scores, e.g. ``{"velocity": {"train_r2", "test_r2", ...}}``."""
    out = {}
    for head in ("velocity", "force"):
        h = getattr(model, head, None)
        if h is not None and getattr(h, "scores", None) is not None:
            out[head] = _plain(dict(h.scores))
            out[head]["alpha"] = float(getattr(h, "alpha", float("nan")))
    return out


INDEX_VALUE_BYTES = 4096
"""Largest provenance value (as JSON) the registry index copies; longer ones are summarised."""
INDEX_PROVENANCE_KEYS = 48
"""Most provenance entries the index copies (a granrom model has about 25)."""


def _bounded_provenance(prov: dict) -> dict:
    import json

    out: dict = {}
    for i, (k, v) in enumerate(sorted(prov.items())):
        if i >= INDEX_PROVENANCE_KEYS:
            out["_omitted"] = f"{len(prov) - INDEX_PROVENANCE_KEYS} more provenance entries (in the file)"
            break
        v = _plain(v)
        try:
            text = json.dumps(v)
        except (TypeError, ValueError):
            text, v = repr(v), repr(v)
        out[str(k)[:128]] = v if len(text) <= INDEX_VALUE_BYTES else f"<{len(text)} bytes, not indexed; read the file>"
    return out


def describe(model) -> dict:
    """JSON-ready summary: scene, grid, control names/units, envelope, scores, provenance."""
    d = {
        "scene": getattr(model, "scene", None) or (getattr(model, "provenance", None) or {}).get("scene"),
        "grid": grid_of(model).to_dict(),
        "control_names": control_names_of(model),
        "control_units": [str(u) for u in (getattr(model, "control_units", None) or ())],
        "force_names": force_names_of(model),
        "envelope": {k: list(v) for k, v in envelope_of(model).items()},
        "scores": scores_of(model),
        "provenance": _bounded_provenance(getattr(model, "provenance", None) or {}),
    }
    return d
