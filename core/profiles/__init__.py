"""Control profiles as data: control values as functions of time, built in or read from a file.

One loader for every command that takes ``--profile`` (``granrom simulate``, ``granrom bench
rom``, ``granrom client drive``); the file format is in docs/profiles.md.

A :class:`Profile` is a set of knots: strictly increasing times ``t`` (s) and, per control, one
value per knot (SI units, names as the scene's controls). Between knots the values are
interpolated linearly (``interp="linear"``) or held from the previous knot
(``interp="previous"``, a step profile); before the first knot the first value holds, after
the last knot the last.

Files (:func:`read_profile`):

* CSV: a header naming a time column (``t`` or ``time``, s) and one column per control, one row
  per knot; ``#`` lines are comments, and a comment ``# interp: previous`` (or ``linear``,
  ``step``) states the interpolation.
* JSON: ``{"interp": "previous", "t": [...], "controls": {"outlet_velocity": [...], ...}}`` (the
  columns), or ``{"interp": ..., "knots": [{"t": 0, "outlet_velocity": 0.1}, ...]}`` (the rows);
  optional ``"name"`` and ``"description"``.

The interpolation given by the caller (e.g. ``--interp``) overrides the file's; neither: linear.

Built in (:func:`profile_by_name`, list in :data:`BUILTIN`):

* ``pile-fill-discharge`` -- the inflow/outflow signals of the paper's adaptive pile test
  (Wallin & Servin, Fig. 8b): from an empty container the emitter builds up a pile while the
  outlet is closed or slow, then feed and discharge alternate with the outlet velocity inside the
  training range (0 to 0.5 m/s), and at the end the outlet is opened to 1 m/s, well outside it.
  120 s in total (the simulated time of the paper's Table 2 row "Pile Fig. 8"). The paper shows
  the signals only as a plot; the knot times and levels here reproduce its phases, not digitised
  values. Controls: ``outlet_velocity`` (m/s), ``emitter_rate`` (kg/s), ``emitter_x`` (m).
* ``blade-standard`` -- the blade's standard trajectory (paper Fig. 13a) from
  ``granrom.core.scene`` (``BladeSpec.trajectory_phases``, at the given scene scale): lower into
  the bed while moving, push at constant depth, raise, reverse. Controls: ``blade_velocity``
  (m/s, horizontal) and ``blade_vertical_velocity`` (m/s).
* ``heldout-pile-S-K`` / ``heldout-blade-S-K`` -- profile K of the held-out generator with seed
  S (:mod:`granrom.core.profiles.heldout`), at the given scale.
"""
from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

INTERP = ("linear", "previous")
INTERP_ALIASES = {"linear": "linear", "piecewise-linear": "linear", "lin": "linear",
                  "previous": "previous", "step": "previous", "steps": "previous", "hold": "previous",
                  "zoh": "previous", "piecewise-constant": "previous", "constant": "previous"}
TIME_COLUMNS = ("t", "time", "t_s", "time_s")

__all__ = ["INTERP", "Profile", "BUILTIN", "ALIASES", "blade_standard", "pile_fill_discharge", "constant_profile",
           "read_csv", "read_json", "read_profile", "profile_by_name", "load_profile", "default_profile",
           "write_profile", "normalise_interp", "scene_control_names", "check_scene_controls"]


def normalise_interp(interp: str | None, where: str = "interp") -> str | None:
    """``linear`` / ``previous`` from a name or alias (``step``, ``hold``...); None stays None."""
    if interp is None:
        return None
    key = str(interp).strip().lower()
    if key not in INTERP_ALIASES:
        raise ValueError(f"{where}: interpolation must be one of {INTERP} (or 'step'), got {interp!r}")
    return INTERP_ALIASES[key]


@dataclass
class Profile:
    """Controls as a function of time.

    Attributes:
        name: label (built-in name or file path).
        t: (k,) knot times, s, strictly increasing.
        values: control name -> (k,) values at the knots (SI units).
        interp: ``"linear"`` or ``"previous"`` (piecewise constant).
        meta: free-form JSON-able description (the held-out generator's parameters).
    """

    name: str
    t: np.ndarray
    values: dict[str, np.ndarray]
    interp: str = "linear"
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        if self.t.size == 0:
            raise ValueError(f"profile {self.name!r} has no knots")
        if not np.all(np.isfinite(self.t)):
            raise ValueError(f"profile {self.name!r}: knot times must be finite")
        if np.any(np.diff(self.t) <= 0):
            i = int(np.flatnonzero(np.diff(self.t) <= 0)[0])
            raise ValueError(f"profile {self.name!r}: knot times must be strictly increasing "
                             f"(knot {i + 1} at {self.t[i + 1]:g} s follows {self.t[i]:g} s)")
        self.interp = normalise_interp(self.interp, f"profile {self.name!r}")
        if not self.values:
            raise ValueError(f"profile {self.name!r} has no control columns")
        vals = {}
        for k, v in self.values.items():
            a = np.asarray(v, dtype=np.float64).reshape(-1)
            if a.shape != self.t.shape:
                raise ValueError(f"profile {self.name!r}: column {k!r} has {a.size} values for {self.t.size} knots")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"profile {self.name!r}: column {k!r} has non-finite values")
            vals[str(k)] = a
        self.values = vals

    @property
    def names(self) -> list[str]:
        return list(self.values)

    @property
    def duration(self) -> float:
        """Time of the last knot, s."""
        return float(self.t[-1])

    def at(self, t: float) -> dict[str, float]:
        """Control values at time ``t`` (s)."""
        if self.interp == "linear":
            return {k: float(np.interp(t, self.t, v)) for k, v in self.values.items()}
        i = max(0, int(np.searchsorted(self.t, t, side="right")) - 1)
        return {k: float(v[i]) for k, v in self.values.items()}

    def mean(self, t0: float, t1: float) -> dict[str, float]:
        """Mean values over [t0, t1] (s; exact for both interpolations); ``at(t0)`` if t1 <= t0."""
        if t1 <= t0:
            return self.at(t0)
        inner = self.t[(self.t > t0) & (self.t < t1)]
        edges = np.concatenate([[t0], inner, [t1]])
        out = {}
        for k, v in self.values.items():
            if self.interp == "linear":
                y = np.interp(edges, self.t, v)
                area = float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(edges)))
            else:
                area = sum(self.at(float(a))[k] * (b - a) for a, b in zip(edges[:-1], edges[1:]))
            out[k] = area / (t1 - t0)
        return out

    def sample(self, times) -> dict[str, np.ndarray]:
        """Values at many times: name -> (len(times),)."""
        ts = np.asarray(times, dtype=np.float64).reshape(-1)
        if self.interp == "linear":
            return {k: np.interp(ts, self.t, v) for k, v in self.values.items()}
        i = np.maximum(0, np.searchsorted(self.t, ts, side="right") - 1)
        return {k: v[i].copy() for k, v in self.values.items()}

    def select(self, names) -> "Profile":
        """Only the columns in ``names`` (those the service accepts); raises if none remain."""
        keep = {k: v for k, v in self.values.items() if k in set(names)}
        if not keep:
            raise ValueError(f"profile {self.name!r} has columns {self.names} but the service accepts "
                             f"{sorted(names)}: nothing to send")
        return Profile(self.name, self.t, keep, self.interp, dict(self.meta))

    def check_names(self, known: Iterable[str], scene: str | None = None) -> "Profile":
        """Raise ValueError if a column is not in ``known`` (the scene's controls); returns self."""
        known = list(known)
        bad = [k for k in self.names if k not in known]
        if bad:
            where = f" for scene {scene!r}" if scene else ""
            raise ValueError(f"profile {self.name!r}: unknown control(s) {bad}{where}; known: {sorted(known)}")
        return self

    def range(self, name: str) -> tuple[float, float]:
        """(min, max) of a column over the knots (both interpolations stay inside it)."""
        v = self.values[name]
        return float(v.min()), float(v.max())

    # -- writing --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "interp": self.interp, "t": self.t.tolist(),
                             "controls": {k: v.tolist() for k, v in self.values.items()}}
        if self.meta:
            d["meta"] = self.meta
        return d

    def to_csv_text(self) -> str:
        lines = [f"# granrom control profile {self.name}", f"# interp: {self.interp}"]
        if self.meta:
            lines.append("# meta: " + json.dumps(self.meta, sort_keys=True, default=float))
        lines.append(",".join(["t"] + self.names))
        for i, t in enumerate(self.t):
            lines.append(",".join([repr(float(t))] + [repr(float(self.values[k][i])) for k in self.names]))
        return "\n".join(lines) + "\n"


def constant_profile(values: dict[str, float], name: str = "constant") -> Profile:
    """Constant controls (one knot)."""
    return Profile(name, [0.0], {k: [float(v)] for k, v in values.items()}, interp="previous")


def pile_fill_discharge(scale: float | None = None) -> Profile:
    """The pile's fill-and-discharge signals (after paper Fig. 8b), 120 s, piecewise constant.
    (The levels are scale 1's; ``scale`` is accepted for a uniform call and ignored.)"""
    # (start s, emitter_rate kg/s, outlet_velocity m/s, emitter_x m)
    phases = [
        (0.0, 3000.0, 0.0, 0.0),     # build up the pile from empty, outlet closed
        (25.0, 2000.0, 0.1, -3.0),   # keep feeding off-centre, slow discharge
        (40.0, 0.0, 0.3, 0.0),       # discharge only
        (55.0, 2500.0, 0.2, 3.0),    # refill while discharging
        (70.0, 0.0, 0.5, 0.0),       # discharge at the top of the training range
        (90.0, 1500.0, 0.4, 0.0),    # short feed
        (100.0, 0.0, 1.0, 0.0),      # open well outside the training range (1 m/s)
        (120.0, 0.0, 1.0, 0.0),      # end
    ]
    a = np.asarray(phases)
    return Profile("pile-fill-discharge", a[:, 0], {"outlet_velocity": a[:, 2], "emitter_rate": a[:, 1],
                                                     "emitter_x": a[:, 3]}, interp="previous")


def phases_profile(phases, name: str, meta: dict | None = None) -> Profile:
    """A step profile of the blade from phases (duration s, vx m/s, vz m/s), at rest after the last."""
    t, vx, vz = [0.0], [], []
    for dur, px, pz in phases:
        if dur <= 0:
            continue
        t.append(t[-1] + float(dur))
        vx.append(float(px))
        vz.append(float(pz))
    vx.append(0.0)   # at rest after the last phase
    vz.append(0.0)
    return Profile(name, np.asarray(t), {"blade_velocity": np.asarray(vx), "blade_vertical_velocity": np.asarray(vz)},
                   interp="previous", meta=dict(meta or {}))


def blade_standard(scale: float | None = None) -> Profile:
    """The blade's standard trajectory (paper Fig. 13a) from the blade scene spec at ``scale``
    (default 1), piecewise constant."""
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("blade", scale=1.0 if scale is None else float(scale))
    return phases_profile(spec.trajectory_phases(), "blade-standard")


BUILTIN = {"pile-fill-discharge": pile_fill_discharge, "blade-standard": blade_standard}
ALIASES = {"pile": "pile-fill-discharge", "fill-discharge": "pile-fill-discharge", "fig8b": "pile-fill-discharge",
           "blade": "blade-standard", "standard": "blade-standard", "fig13a": "blade-standard"}
_HELDOUT = re.compile(r"^heldout-(pile|blade)-(\d+)-(\d+)$")


def _file_interp(comment: str) -> str | None:
    m = re.match(r"^#\s*interp(?:olation)?\s*[:=]\s*(\S+)\s*$", comment.strip(), re.IGNORECASE)
    return m.group(1) if m else None


def read_csv(path: str | Path, interp: str | None = None) -> Profile:
    """A profile from a CSV file with a ``t``/``time`` column (s) and one column per control."""
    p = Path(path)
    stated = None
    meta: dict = {}
    rows = []
    with p.open(newline="") as fh:
        for r in csv.reader(fh):
            if not r or not "".join(r).strip():
                continue
            if r[0].lstrip().startswith("#"):
                line = ",".join(r)
                stated = _file_interp(line) or stated
                m = re.match(r"^#\s*meta\s*:\s*(\{.*\})\s*$", line.strip())
                if m:
                    try:
                        meta = json.loads(m.group(1))
                    except json.JSONDecodeError:
                        pass
                continue
            rows.append(r)
    if len(rows) < 2:
        raise ValueError(f"{p}: empty profile; need a header row and at least one data row")
    head = [h.strip() for h in rows[0]]
    tcol = next((i for i, h in enumerate(head) if h.lower() in TIME_COLUMNS), None)
    if tcol is None:
        raise ValueError(f"{p}: no time column; name one 't' or 'time' (s), got header {head}")
    if len(set(head)) != len(head):
        raise ValueError(f"{p}: duplicate column names in {head}")
    if len(head) < 2:
        raise ValueError(f"{p}: no control columns besides the time column")
    data = []
    for n, r in enumerate(rows[1:], start=2):
        if len(r) != len(head):
            raise ValueError(f"{p}:{n}: {len(r)} fields, header has {len(head)}")
        try:
            vals = [float(x) for x in r]
        except ValueError:
            raise ValueError(f"{p}:{n}: non-numeric field in {r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"{p}:{n}: non-finite value (NaN or inf) in {r}")
        data.append(vals)
    a = np.asarray(data)
    cols = {h: a[:, i] for i, h in enumerate(head) if i != tcol}
    it = normalise_interp(interp, str(p)) or normalise_interp(stated, f"{p}: '# interp:' comment") or "linear"
    return Profile(str(p), a[:, tcol], cols, interp=it, meta=meta if isinstance(meta, dict) else {})


def read_json(path: str | Path, interp: str | None = None) -> Profile:
    """A profile from a JSON file (columns ``t`` + ``controls``, or rows ``knots``; see module doc)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{p}: a profile is a JSON object with 't' and 'controls' (or 'knots')")
    stated = doc.get("interp", doc.get("interpolation"))
    it = normalise_interp(interp, str(p)) or normalise_interp(stated, f"{p}: 'interp'") or "linear"
    name = str(p)

    def num(x, where):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            if x is None or (isinstance(x, str) and x.strip().lower() in ("nan", "inf", "-inf", "infinity")):
                raise ValueError(f"{p}: {where}: non-finite value {x!r}")
            raise ValueError(f"{p}: {where}: non-numeric value {x!r}")
        if not math.isfinite(float(x)):
            raise ValueError(f"{p}: {where}: non-finite value {x!r}")
        return float(x)

    if "knots" in doc:
        knots = doc["knots"]
        if not isinstance(knots, list) or not knots:
            raise ValueError(f"{p}: empty profile ('knots' must be a non-empty list)")
        keys = None
        t, cols = [], {}
        for i, k in enumerate(knots):
            if not isinstance(k, dict):
                raise ValueError(f"{p}: knot {i} must be an object with 't' and the controls")
            tk = next((c for c in TIME_COLUMNS if c in k), None)
            if tk is None:
                raise ValueError(f"{p}: knot {i} has no 't'")
            names = [c for c in k if c != tk]
            if keys is None:
                keys = names
                if not keys:
                    raise ValueError(f"{p}: no control columns besides 't'")
                cols = {c: [] for c in keys}
            elif set(names) != set(keys):
                raise ValueError(f"{p}: knot {i} has controls {sorted(names)}, knot 0 has {sorted(keys)}")
            t.append(num(k[tk], f"knot {i} t"))
            for c in keys:
                cols[c].append(num(k[c], f"knot {i} {c}"))
    else:
        tk = next((c for c in TIME_COLUMNS if c in doc), None)
        ck = next((c for c in ("controls", "values") if c in doc), None)
        if tk is None or ck is None:
            raise ValueError(f"{p}: a profile needs 't' (s) and 'controls' ({{name: [values]}}), or 'knots'")
        if not isinstance(doc[tk], list) or not doc[tk]:
            raise ValueError(f"{p}: empty profile ('{tk}' must be a non-empty list)")
        if not isinstance(doc[ck], dict) or not doc[ck]:
            raise ValueError(f"{p}: '{ck}' must map control names to value lists")
        t = [num(x, f"t[{i}]") for i, x in enumerate(doc[tk])]
        cols = {}
        for c, v in doc[ck].items():
            if not isinstance(v, list):
                raise ValueError(f"{p}: control {c!r} must be a list of values")
            cols[c] = [num(x, f"{c}[{i}]") for i, x in enumerate(v)]
    meta = doc.get("meta") if isinstance(doc.get("meta"), dict) else {}
    return Profile(name, t, cols, interp=it, meta=meta)


def read_profile(path: str | Path, interp: str | None = None) -> Profile:
    """A profile from a ``.csv`` or ``.json`` file (by suffix; another suffix: JSON if it parses)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"profile file {p} does not exist")
    if p.is_dir():
        raise ValueError(f"profile file {p} is a directory")
    suf = p.suffix.lower()
    if suf == ".csv":
        return read_csv(p, interp)
    if suf == ".json":
        return read_json(p, interp)
    text = p.read_text().lstrip()
    return read_json(p, interp) if text.startswith("{") else read_csv(p, interp)


def write_profile(profile: Profile, path: str | Path) -> Path:
    """Write ``profile`` as CSV (``.csv``) or JSON (otherwise); :func:`read_profile` reads it back."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        p.write_text(profile.to_csv_text())
    else:
        p.write_text(json.dumps(profile.to_dict(), indent=1, default=float) + "\n")
    return p


def builtin_names() -> list[str]:
    return sorted(BUILTIN) + ["heldout-pile-S-K", "heldout-blade-S-K"]


def profile_by_name(name_or_file: str, interp: str | None = None, scale: float | None = None) -> Profile:
    """A built-in profile (see module docstring; aliases pile, blade, fig8b, fig13a), a held-out
    one (``heldout-pile-S-K``) or a CSV/JSON file. ``scale``: the scene scale of the built-in
    blade and held-out profiles. ``interp`` overrides a file's (not a built-in's) interpolation."""
    key = ALIASES.get(name_or_file, name_or_file)
    if key in BUILTIN:
        return BUILTIN[key](scale)
    m = _HELDOUT.match(key)
    if m:
        from granrom.core.profiles.heldout import heldout_profile

        return heldout_profile(m.group(1), seed=int(m.group(2)), index=int(m.group(3)),
                               scale=0.25 if scale is None else scale)
    p = Path(name_or_file)
    if p.suffix.lower() in (".csv", ".json") or p.exists():
        return read_profile(p, interp=interp)
    raise ValueError(f"unknown profile {name_or_file!r}: use one of {builtin_names()} or a .csv/.json file")


def scene_control_names(spec_or_scene) -> list[str]:
    """Every control of a scene (a spec, or ``"pile"`` / ``"blade"``)."""
    if isinstance(spec_or_scene, str):
        from granrom.core.scene.spec import load_scene_spec

        spec_or_scene = load_scene_spec(spec_or_scene)
    return list(spec_or_scene.all_controls)


def check_scene_controls(profile: Profile, spec_or_scene) -> Profile:
    """Raise ValueError when the profile has a column the scene has no control for."""
    scene = spec_or_scene if isinstance(spec_or_scene, str) else spec_or_scene.scene
    return profile.check_names(scene_control_names(spec_or_scene), scene)


def load_profile(name_or_file: str, scene=None, interp: str | None = None, scale: float | None = None) -> Profile:
    """:func:`profile_by_name`, checked against ``scene``'s controls (a spec or scene name) if given."""
    prof = profile_by_name(name_or_file, interp=interp, scale=scale)
    if scene is not None:
        check_scene_controls(prof, scene)
    return prof


def default_profile(scene: str) -> str:
    """The built-in profile of a scene."""
    return {"pile": "pile-fill-discharge", "blade": "blade-standard"}.get(scene, "pile-fill-discharge")
