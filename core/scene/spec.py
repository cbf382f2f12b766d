"""Scene specifications as plain data (dataclasses), loadable from JSON or TOML.

A spec holds the scene's numbers *at scale 1* (the paper's section 5) plus a ``scale``; the
derived (effective) geometry is computed by the spec's properties, and :meth:`scaling` records
exactly what was scaled (name -> base value, effective value), so a model file can say it.

What ``scale`` does (see docs/scenes.md):

- pile: multiplies the hopper's lengths (outlet width, plateau width, depth, plateau margin,
  emitter width and height, grid extent); particle sizes are kept. Floors keep the outlet at
  least ``min_outlet_diameters`` and the depth at least ``min_depth_diameters`` largest particle
  diameters wide. The grid keeps its voxel size (voxel counts in x and z scale with the extent;
  the depth keeps its 3 voxels).
- blade: multiplies the widths (blade width, bed width, grid y extent) and the push length
  (push duration at the paper's 1 m/s, bed length); depths, plate heights, speeds, particle size
  and the grid's x/z extent (set by the cutting physics at 0-0.2 m depth) are kept. The blade
  width has a floor of ``min_blade_diameters`` particle diameters.

Coordinates: pile: x across the hopper (0 = centre line), y the thin depth (0 = mid-plane),
z up with z = 0 at the outlet plane. blade: bed on the floor z = 0 from x = 0 to
``bed_length``, y in [-bed_width/2, bed_width/2], blade pushing towards +x; the blade body's
reference point is the middle of its cutting edge.
"""
from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from granrom.core.grid import GridSpec
from granrom.core.scene.sizes import SizeDistribution

SCENES = ("pile", "blade")


@dataclass(frozen=True)
class MaterialSpec:
    """Particle material (paper: 2500 kg/m^3, E 1e8 Pa, friction 0.5, rolling 0.2).

    The paper uses restitution 0.0 with an implicit solver; a penalty (Hertz) contact needs
    e > 0, so the default is the low value 0.1. The contact-law options (restitution convention,
    tangential damping, rolling law, limit_damping) are those of
    :class:`granrom.core.dem.state.Material`; their defaults are granrom's own conventions
    (docs/lammps.md maps each to LAMMPS ``pair_style granular``).
    """

    density: float = 2500.0
    youngs_modulus: float = 1.0e8
    poisson_ratio: float = 0.3
    restitution: float = 0.1
    friction: float = 0.5
    rolling_friction: float = 0.2
    restitution_model: str = "calibrated"
    tangential_damping: float = 1.0
    rolling_model: str = "relative"
    rolling_stiffness: float = 1.0
    rolling_damping: float | None = None
    limit_damping: bool = True

    def to_material(self):
        """The engine's :class:`granrom.core.dem.state.Material` with these values (same field names)."""
        from dataclasses import fields

        from granrom.core.dem.state import Material

        return Material(**{f.name: getattr(self, f.name) for f in fields(self)})


def _material_value(name: str, value: Any) -> Any:
    """A material field from plain data: strings for the model names, bool for limit_damping,
    None or float for rolling_damping, float otherwise."""
    if name in ("restitution_model", "rolling_model"):
        return str(value)
    if name == "limit_damping":
        if isinstance(value, str):
            return value.strip().lower() in ("1", "true", "yes", "on")
        return bool(value)
    if name == "rolling_damping" and value is None:
        return None
    return float(value)


def _scale_shape(base_extent: float, base_n: int, extent: float) -> int:
    """Voxel count keeping the base voxel size, at least 1."""
    return max(1, int(round(base_n * extent / base_extent)))


@dataclass(frozen=True)
class PileSpec:
    """The quasi-2D hopper with an emitter above and a controlled outlet (paper 5.1).

    Lengths in m at scale 1; see module docstring for what ``scale`` changes.
    """

    scene: str = "pile"
    scale: float = 1.0
    # geometry
    outlet_width: float = 1.9
    plateau_width: float = 19.9
    depth: float = 1.9
    wall_angle_deg: float = 48.0
    plateau_margin: float = 2.05
    min_outlet_diameters: float = 4.0
    min_depth_diameters: float = 3.0
    # particles and walls
    diameters: tuple[float, ...] = (0.1, 0.16, 0.22, 0.3)
    mass_fractions: tuple[float, ...] = (0.3, 0.5, 0.15, 0.05)
    material: MaterialSpec = field(default_factory=MaterialSpec)
    sidewall_friction: float = 0.5
    sidewall_rolling_friction: float = 0.2
    frontrear_friction: float = 0.0
    # grid (world frame), at scale 1: 24 x 1.9 x 15 m, 40 x 3 x 25 voxels, from the outlet plane up
    grid_height: float = 15.0
    grid_shape: tuple[int, int, int] = (40, 3, 25)
    # emitter: a box of width emitter_width (x), the full depth (y), emitter_height (z), whose
    # bottom is emitter_z above the outlet plane; it inserts every emitter_every seconds
    emitter_width: float = 1.9
    emitter_height: float = 0.6
    emitter_z: float = 13.8
    emitter_every: float = 0.02
    emitter_speed: float = 1.0
    emitter_rate_max: float = 3000.0
    # outlet: particles whose centre is below z = 0 inside the opening turn kinematic at
    # v = (0, 0, -j); they are removed (exit time recorded) below z = -sink_depth_diameters * d_max
    outlet_velocity_max: float = 0.5
    outlet_every_steps: int = 5
    sink_depth_diameters: float = 1.0
    # engine (threads: numba threads of the force loop; 1 by default, as 2 threads on a shared
    # 2-core machine can be far slower than 1)
    dt: float | None = None
    skin: float | None = None
    threads: int | None = 1
    sleeping: bool = False

    # -- derived -------------------------------------------------------------------------
    @property
    def sizes(self) -> SizeDistribution:
        return SizeDistribution(self.diameters, self.mass_fractions)

    @property
    def outlet_width_eff(self) -> float:
        return max(self.scale * self.outlet_width, self.min_outlet_diameters * self.sizes.d_max)

    @property
    def depth_eff(self) -> float:
        return max(self.scale * self.depth, self.min_depth_diameters * self.sizes.d_max)

    @property
    def plateau_width_eff(self) -> float:
        return max(self.scale * self.plateau_width, self.outlet_width_eff + 2 * self.sizes.d_max)

    @property
    def plateau_margin_eff(self) -> float:
        return self.scale * self.plateau_margin

    @property
    def hopper_height(self) -> float:
        """Height of the plateau above the outlet plane, m."""
        return 0.5 * (self.plateau_width_eff - self.outlet_width_eff) * math.tan(math.radians(self.wall_angle_deg))

    @property
    def half_span(self) -> float:
        """Half the inner width between the end walls of the plateau, m."""
        return 0.5 * self.plateau_width_eff + self.plateau_margin_eff

    @property
    def emitter_box_size(self) -> tuple[float, float, float]:
        w = max(self.scale * self.emitter_width, 2 * self.sizes.d_max)
        return (min(w, self.plateau_width_eff), self.depth_eff, max(self.scale * self.emitter_height, 2 * self.sizes.d_max))

    @property
    def emitter_bottom(self) -> float:
        return max(self.scale * self.emitter_z, self.hopper_height + self.sizes.d_max)

    @property
    def sink_z(self) -> float:
        return -self.sink_depth_diameters * self.sizes.d_max

    @property
    def emitter_x_range(self) -> tuple[float, float]:
        """Range of the emitter's centre x inside the hopper, m."""
        h = 0.5 * (self.plateau_width_eff - self.emitter_box_size[0])
        return (-h, h)

    @property
    def emitter_rate_max_eff(self) -> float:
        """kg/s; scales with the hopper cross-section area times depth."""
        return self.emitter_rate_max * (self.plateau_width_eff / self.plateau_width) * (self.depth_eff / self.depth)

    def grid(self) -> GridSpec:
        ex = 2.0 * self.half_span
        ez = max(self.scale * self.grid_height, self.emitter_bottom)
        base = (2 * (0.5 * self.plateau_width + self.plateau_margin), self.depth, self.grid_height)
        shape = (_scale_shape(base[0], self.grid_shape[0], ex), self.grid_shape[1],
                 _scale_shape(base[2], self.grid_shape[2], ez))
        return GridSpec(origin=(-0.5 * ex, -0.5 * self.depth_eff, 0.0), extent=(ex, self.depth_eff, ez),
                        shape=shape, frame="world")

    @property
    def control_names(self) -> tuple[str, ...]:
        return ("outlet_velocity",)

    @property
    def all_controls(self) -> dict[str, tuple[str, float, float, float]]:
        """name -> (unit, min, max, default); min/max is the training range where there is one."""
        x0, x1 = self.emitter_x_range
        return {"outlet_velocity": ("m/s", 0.0, self.outlet_velocity_max, 0.0),
                "emitter_rate": ("kg/s", 0.0, self.emitter_rate_max_eff, 0.0),
                "emitter_x": ("m", x0, x1, 0.0)}

    def scaling(self) -> dict[str, dict[str, Any]]:
        g = self.grid()
        return {
            "outlet_width": {"base": self.outlet_width, "effective": self.outlet_width_eff},
            "plateau_width": {"base": self.plateau_width, "effective": self.plateau_width_eff},
            "depth": {"base": self.depth, "effective": self.depth_eff},
            "plateau_margin": {"base": self.plateau_margin, "effective": self.plateau_margin_eff},
            "hopper_height": {"base": 0.5 * (self.plateau_width - self.outlet_width) * math.tan(math.radians(self.wall_angle_deg)),
                              "effective": self.hopper_height},
            "emitter_box_size": {"base": [self.emitter_width, self.depth, self.emitter_height], "effective": list(self.emitter_box_size)},
            "emitter_rate_max": {"base": self.emitter_rate_max, "effective": self.emitter_rate_max_eff},
            "grid_extent": {"base": [2 * (0.5 * self.plateau_width + self.plateau_margin), self.depth, self.grid_height],
                            "effective": list(g.extent)},
            "grid_shape": {"base": list(self.grid_shape), "effective": list(g.shape)},
            "kept": ["diameters", "mass_fractions", "material", "wall_angle_deg", "outlet_velocity_max"],
        }


@dataclass(frozen=True)
class BladeSpec:
    """A bulldozer blade cutting a bed of 0.1 m particles (paper 5.2).

    The blade: two plates of width ``blade_width`` joined along their long (y) edge. The lower
    (cutting) plate rises from the cutting edge leaning back at ``lower_plate_angle_deg`` from
    the horizontal; the upper plate continues from its top edge, bent forward by
    ``bend_angle_deg`` (the paper's 35 degrees between the plates). ``blade_mass`` (kg) enters
    the measured reaction as weight. Lengths in m at scale 1.
    """

    scene: str = "blade"
    scale: float = 1.0
    diameters: tuple[float, ...] = (0.1,)
    mass_fractions: tuple[float, ...] = (1.0,)
    material: MaterialSpec = field(default_factory=MaterialSpec)
    # blade
    blade_width: float = 1.6
    lower_plate_height: float = 0.5
    upper_plate_height: float = 0.4
    lower_plate_angle_deg: float = 60.0
    bend_angle_deg: float = 35.0
    blade_mass: float = 200.0
    blade_friction: float = 0.5
    blade_rolling_friction: float = 0.2
    min_blade_diameters: float = 4.0
    # bed: floor at z = 0, side walls at y = +-bed_width/2, end walls at x = 0 and bed_length
    bed_width: float = 3.0
    bed_thickness: float = 0.5
    bed_front_margin: float = 1.5
    wall_friction: float = 0.5
    wall_rolling_friction: float = 0.2
    # the standard trajectory (paper Fig. 13a), phases of (duration s, vx m/s, vz m/s):
    # lower into the bed while moving, push at 1 m/s and 0.15 m depth, raise, reverse.
    start_x: float = 0.6
    start_height: float = 0.1
    lower_duration: float = 1.0
    push_depth: float = 0.15
    push_speed: float = 1.0
    push_duration: float = 5.0
    raise_duration: float = 1.0
    raise_speed: float = 0.5
    reverse_duration: float = 2.0
    reverse_speed: float = 1.0
    # co-moving grid 1.0 x 2.5 x 1.0 m with 8 x 5 x 8 voxels, origin relative to the cutting edge
    grid_origin: tuple[float, float, float] = (0.0, -1.25, -0.2)
    grid_extent: tuple[float, float, float] = (1.0, 2.5, 1.0)
    grid_shape: tuple[int, int, int] = (8, 5, 8)
    # controls
    blade_velocity_max: float = 1.5
    depth_max: float = 0.2
    # engine (threads: numba threads of the force loop; 1 by default, as 2 threads on a shared
    # 2-core machine can be far slower than 1)
    dt: float | None = None
    skin: float | None = None
    threads: int | None = 1
    # particles at rest far from the blade sleep (the engine's SleepPolicy)
    sleeping: bool = True

    @property
    def sizes(self) -> SizeDistribution:
        return SizeDistribution(self.diameters, self.mass_fractions)

    @property
    def yscale(self) -> float:
        return self.scale

    @property
    def blade_width_eff(self) -> float:
        return max(self.scale * self.blade_width, self.min_blade_diameters * self.sizes.d_max)

    @property
    def bed_width_eff(self) -> float:
        return max(self.scale * self.bed_width, self.blade_width_eff + 4 * self.sizes.d_max)

    @property
    def push_duration_eff(self) -> float:
        return self.scale * self.push_duration

    @property
    def reverse_duration_eff(self) -> float:
        return self.scale * self.reverse_duration

    @property
    def bed_length(self) -> float:
        """Bed length so the blade's whole forward travel plus the pushed pile fits, m."""
        travel = self.push_speed * (self.lower_duration + self.push_duration_eff)
        return self.start_x + travel + self.bed_front_margin

    def trajectory_phases(self) -> list[tuple[float, float, float]]:
        """The standard trajectory as phases (duration s, vx m/s, vz m/s)."""
        vz_lower = -(self.start_height + self.push_depth) / self.lower_duration
        return [(self.lower_duration, self.push_speed, vz_lower),
                (self.push_duration_eff, self.push_speed, 0.0),
                (self.raise_duration, 0.0, self.raise_speed),
                (self.reverse_duration_eff, -self.reverse_speed, 0.0)]

    def grid(self) -> GridSpec:
        gy = self.grid_extent[1] * self.blade_width_eff / self.blade_width
        oy = self.grid_origin[1] * gy / self.grid_extent[1]
        shape = (self.grid_shape[0], _scale_shape(self.grid_extent[1], self.grid_shape[1], gy), self.grid_shape[2])
        return GridSpec(origin=(self.grid_origin[0], oy, self.grid_origin[2]),
                        extent=(self.grid_extent[0], gy, self.grid_extent[2]), shape=shape, frame="body:blade")

    @property
    def control_names(self) -> tuple[str, ...]:
        return ("blade_velocity",)

    @property
    def all_controls(self) -> dict[str, tuple[str, float, float, float]]:
        return {"blade_velocity": ("m/s", 0.0, self.blade_velocity_max, 0.0),
                "blade_vertical_velocity": ("m/s", -1.0, 1.0, 0.0)}

    def scaling(self) -> dict[str, dict[str, Any]]:
        g = self.grid()
        return {
            "blade_width": {"base": self.blade_width, "effective": self.blade_width_eff},
            "bed_width": {"base": self.bed_width, "effective": self.bed_width_eff},
            "push_duration": {"base": self.push_duration, "effective": self.push_duration_eff},
            "reverse_duration": {"base": self.reverse_duration, "effective": self.reverse_duration_eff},
            "bed_length": {"base": replace(self, scale=1.0).bed_length, "effective": self.bed_length},
            "grid_extent": {"base": list(self.grid_extent), "effective": list(g.extent)},
            "grid_shape": {"base": list(self.grid_shape), "effective": list(g.shape)},
            "kept": ["diameters", "material", "plate heights and angles", "bed_thickness", "push_depth",
                     "speeds", "grid x/z extent"],
        }


SceneSpec = PileSpec | BladeSpec
_CLASSES = {"pile": PileSpec, "blade": BladeSpec}


def spec_to_dict(spec: SceneSpec) -> dict[str, Any]:
    """Plain-data dict (JSON-able) of the spec, with the ``scaled`` record added."""
    d = asdict(spec)
    d["scaled"] = spec.scaling()
    return d


def spec_to_json(spec: SceneSpec) -> str:
    return json.dumps(spec_to_dict(spec), sort_keys=True)


def _coerce(cls, data: dict[str, Any]) -> dict[str, Any]:
    known = {f.name: f for f in fields(cls)}
    out: dict[str, Any] = {}
    for k, v in data.items():
        if k == "scaled":
            continue  # derived record, recomputed
        if k not in known:
            raise ValueError(f"unknown {cls.__name__} field {k!r}; known: {sorted(known)}")
        if k == "material":
            if isinstance(v, MaterialSpec):
                out[k] = v
            else:
                mk = {f.name for f in fields(MaterialSpec)}
                bad = set(v) - mk
                if bad:
                    raise ValueError(f"unknown material field(s) {sorted(bad)}; known: {sorted(mk)}")
                out[k] = MaterialSpec(**{kk: _material_value(kk, vv) for kk, vv in v.items()})
        elif isinstance(v, list):
            out[k] = tuple(v)
        else:
            out[k] = v
    return out


def spec_from_dict(data: dict[str, Any]) -> SceneSpec:
    """Build a spec from plain data; ``data['scene']`` names the scene."""
    name = data.get("scene")
    if name not in _CLASSES:
        raise ValueError(f"scene spec needs 'scene' in {SCENES}, got {name!r}")
    cls = _CLASSES[name]
    spec = cls(**_coerce(cls, data))
    validate_spec(spec)
    return spec


def validate_spec(spec: SceneSpec) -> None:
    """Raise ValueError for inconsistent numbers."""
    if not (spec.scale > 0 and math.isfinite(spec.scale)):
        raise ValueError(f"scale must be a positive number, got {spec.scale}")
    spec.sizes  # validates the distribution
    if isinstance(spec, PileSpec):
        if not 10.0 <= spec.wall_angle_deg < 90.0:
            raise ValueError(f"wall_angle_deg must be in [10, 90), got {spec.wall_angle_deg}")
        if spec.outlet_every_steps < 1:
            raise ValueError("outlet_every_steps must be >= 1")
    else:
        if not 0.0 <= spec.push_depth <= spec.bed_thickness:
            raise ValueError(f"push_depth must be in [0, bed_thickness], got {spec.push_depth}")
        if spec.blade_mass <= 0:
            raise ValueError(f"blade_mass must be positive, got {spec.blade_mass}")


def load_scene_spec(name_or_path: str | Path, scale: float | None = None, **overrides: Any) -> SceneSpec:
    """The spec of a built-in scene (``"pile"``, ``"blade"``) or one read from a .json/.toml file.

    ``scale`` (if given) and ``overrides`` (field=value, e.g. ``bed_thickness=0.3`` or
    ``material={"restitution": 0.2}``) replace the loaded values.
    """
    s = str(name_or_path)
    if s in _CLASSES:
        data: dict[str, Any] = {"scene": s}
    else:
        p = Path(s)
        if not p.exists():
            raise FileNotFoundError(f"scene spec {s!r} is neither a built-in scene {SCENES} nor a file")
        if p.suffix.lower() == ".toml":
            data = tomllib.loads(p.read_text())
        elif p.suffix.lower() == ".json":
            data = json.loads(p.read_text())
        else:
            raise ValueError(f"scene spec file must be .json or .toml, got {p.name}")
    if "material" in overrides and isinstance(overrides["material"], dict):
        overrides["material"] = {**data.get("material", {}), **overrides["material"]}
    data.update(overrides)
    if scale is not None:
        data["scale"] = float(scale)
    return spec_from_dict(data)
