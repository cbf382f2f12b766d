"""Control profiles: control values as functions of time, built in or read from CSV.

Built in (``profile_by_name``):

* ``pile-fill-discharge`` -- the inflow/outflow signals of the paper's adaptive pile test
  (Wallin & Servin, Fig. 8b): from an empty container the emitter builds up a pile while the
  outlet is closed or slow, then feed and discharge alternate with the outlet velocity inside the
  training range (0 to 0.5 m/s), and at the end the outlet is opened to 1 m/s, well outside it.
  120 s in total (the simulated time of the paper's Table 2 row "Pile Fig. 8"). The paper shows
  the signals only as a plot; the knot times and levels here reproduce its phases, not digitised
  values. Controls: ``outlet_velocity`` (m/s), ``emitter_rate`` (kg/s), ``emitter_x`` (m).
* ``blade-standard`` -- the blade's standard trajectory (paper Fig. 13a) from
  ``granrom.core.scene`` (``BladeSpec.trajectory_phases``): lower into the bed while moving,
  push at constant depth, raise, reverse. Controls: ``blade_velocity`` (m/s, horizontal) and
  ``blade_vertical_velocity`` (m/s).

CSV files: a header row naming a time column (``t`` or ``time``, s) and one column per control
(SI units, names as the service's model), one row per knot; values between knots are linear
(``interp="linear"``) or held from the previous knot (``interp="previous"``). Before the first
knot the first row holds, after the last the last row holds.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

INTERP = ("linear", "previous")


@dataclass
class Profile:
    """Controls as a function of time.

    Attributes:
        name: label (built-in name or file path).
        t: (k,) knot times, s, strictly increasing.
        values: control name -> (k,) values at the knots (SI units).
        interp: ``"linear"`` or ``"previous"`` (piecewise constant).
    """

    name: str
    t: np.ndarray
    values: dict[str, np.ndarray]
    interp: str = "linear"

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        if self.t.size == 0:
            raise ValueError(f"profile {self.name!r} has no knots")
        if not np.all(np.isfinite(self.t)) or np.any(np.diff(self.t) <= 0):
            raise ValueError(f"profile {self.name!r}: knot times must be finite and strictly increasing")
        if self.interp not in INTERP:
            raise ValueError(f"interp must be one of {INTERP}, got {self.interp!r}")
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

    def sample(self, times: np.ndarray) -> dict[str, np.ndarray]:
        """Values at many times: name -> (len(times),)."""
        ts = np.asarray(times, dtype=np.float64)
        return {k: np.array([self.at(float(x))[k] for x in ts]) for k in self.values}

    def select(self, names) -> "Profile":
        """Only the columns in ``names`` (those the service accepts); raises if none remain."""
        keep = {k: v for k, v in self.values.items() if k in set(names)}
        if not keep:
            raise ValueError(f"profile {self.name!r} has columns {self.names} but the service accepts "
                             f"{sorted(names)}: nothing to send")
        return Profile(self.name, self.t, keep, self.interp)


def pile_fill_discharge() -> Profile:
    """The pile's fill-and-discharge signals (after paper Fig. 8b), 120 s, piecewise constant."""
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


def blade_standard(scale: float = 1.0) -> Profile:
    """The blade's standard trajectory (paper Fig. 13a) from the blade scene spec, piecewise constant."""
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("blade", scale=scale)
    phases = spec.trajectory_phases()
    t, vx, vz = [0.0], [], []
    for dur, px, pz in phases:
        t.append(t[-1] + float(dur))
        vx.append(float(px))
        vz.append(float(pz))
    vx.append(0.0)   # at rest after the last phase
    vz.append(0.0)
    return Profile("blade-standard", np.asarray(t), {"blade_velocity": np.asarray(vx),
                                                      "blade_vertical_velocity": np.asarray(vz)}, interp="previous")


BUILTIN = {"pile-fill-discharge": pile_fill_discharge, "blade-standard": blade_standard}
ALIASES = {"pile": "pile-fill-discharge", "fill-discharge": "pile-fill-discharge", "fig8b": "pile-fill-discharge",
           "blade": "blade-standard", "standard": "blade-standard", "fig13a": "blade-standard"}


def read_csv(path: str | Path, interp: str = "linear") -> Profile:
    """A profile from a CSV file with a ``t``/``time`` column (s) and one column per control."""
    p = Path(path)
    with p.open(newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    if len(rows) < 2:
        raise ValueError(f"{p}: need a header row and at least one data row")
    head = [h.strip() for h in rows[0]]
    tcol = next((i for i, h in enumerate(head) if h.lower() in ("t", "time", "t_s", "time_s")), None)
    if tcol is None:
        raise ValueError(f"{p}: no time column; name one 't' or 'time' (s), got header {head}")
    if len(set(head)) != len(head):
        raise ValueError(f"{p}: duplicate column names in {head}")
    data = []
    for n, r in enumerate(rows[1:], start=2):
        if len(r) != len(head):
            raise ValueError(f"{p}:{n}: {len(r)} fields, header has {len(head)}")
        try:
            vals = [float(x) for x in r]
        except ValueError:
            raise ValueError(f"{p}:{n}: non-numeric field in {r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"{p}:{n}: non-finite value in {r}")
        data.append(vals)
    a = np.asarray(data)
    cols = {h: a[:, i] for i, h in enumerate(head) if i != tcol}
    return Profile(str(p), a[:, tcol], cols, interp=interp)


def profile_by_name(name_or_file: str, interp: str = "linear") -> Profile:
    """A built-in profile (see module docstring; aliases pile, blade, fig8b, fig13a) or a CSV file."""
    key = ALIASES.get(name_or_file, name_or_file)
    if key in BUILTIN:
        return BUILTIN[key]()
    p = Path(name_or_file)
    if p.suffix.lower() == ".csv" or p.exists():
        if not p.exists():
            raise ValueError(f"profile file {p} does not exist")
        return read_csv(p, interp=interp)
    raise ValueError(f"unknown profile {name_or_file!r}: use one of {sorted(BUILTIN)} or a CSV file")


def default_profile(scene: str) -> str:
    """The built-in profile of a scene."""
    return {"pile": "pile-fill-discharge", "blade": "blade-standard"}.get(scene, "pile-fill-discharge")
