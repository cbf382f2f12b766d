"""State of a resolved DEM system: particles, material, walls/plates and kinematic bodies.

Plain dataclasses of numpy arrays (structure of arrays), so kernels take the arrays directly.
Shapes use ``cap`` for the allocated capacity; only the first ``n`` particle rows are live.
All quantities in SI units.

Particle rows may be reordered (spatial sorting) or compacted (removal at the outlet); a
particle's identity is its ``ids`` entry, never its row. Every add/remove/reorder bumps
``Particles.version`` so the neighbour list knows it must be rebuilt.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# --- particle flags (bit field in Particles.flags) ----------------------------------------
KINEMATIC = np.uint8(1)
"""Velocity is prescribed (v, w kept as set); position still advances with v. Contacts act on
others but not on it (e.g. particles in the outlet, reduced particles seen by resolved ones)."""
SLEEPING = np.uint8(2)
"""At rest far from activity: not integrated, still a (static) contact partner."""
REDUCED = np.uint8(4)
"""Moved by the reduced-order velocity field (set B of the adaptive reduced DEM)."""
OUTLET = np.uint8(8)
"""Captured by the outlet (kinematic at v = (0, 0, -j))."""


_ROW_ARRAYS = ("x", "v", "w", "f", "tq", "radius", "mass", "inertia", "ids", "flags")
"""The per-particle row arrays of :class:`Particles` (reordered and compacted together)."""


def _grow(a: np.ndarray, cap: int) -> np.ndarray:
    out = np.zeros((cap,) + a.shape[1:], dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


@dataclass
class Particles:
    """Spheres with translation and rotation.

    Attributes:
        x: (cap, 3) positions, m.
        v: (cap, 3) velocities, m/s.
        w: (cap, 3) angular velocities, rad/s.
        f: (cap, 3) total force of the last force evaluation, N.
        tq: (cap, 3) total torque of the last force evaluation, N m.
        radius: (cap,) radii, m.
        mass: (cap,) masses, kg.
        inertia: (cap,) moments of inertia (solid sphere 2/5 m r^2), kg m^2.
        ids: (cap,) unique int64 identities (never reused).
        flags: (cap,) uint8 bit field (KINEMATIC, SLEEPING, REDUCED, OUTLET).
        n: number of live rows.
        next_id: id given to the next particle added.
        version: bumped on every add/remove/reorder.
    """

    x: np.ndarray
    v: np.ndarray
    w: np.ndarray
    f: np.ndarray
    tq: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    ids: np.ndarray
    flags: np.ndarray
    n: int = 0
    next_id: int = 0
    version: int = 0

    @classmethod
    def empty(cls, capacity: int = 1024) -> "Particles":
        c = max(int(capacity), 1)
        z3 = lambda: np.zeros((c, 3))  # noqa: E731
        return cls(x=z3(), v=z3(), w=z3(), f=z3(), tq=z3(), radius=np.zeros(c), mass=np.zeros(c),
                   inertia=np.zeros(c), ids=np.full(c, -1, dtype=np.int64), flags=np.zeros(c, dtype=np.uint8))

    @classmethod
    def from_arrays(cls, x: np.ndarray, radius: np.ndarray, density: float, v: np.ndarray | None = None,
                    capacity: int | None = None) -> "Particles":
        """Spheres of uniform material density (kg/m^3) at positions x (N, 3) with radii (N,)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        p = cls.empty(capacity or max(len(x), 1))
        p.add(x, radius, density, v=v)
        return p

    @property
    def capacity(self) -> int:
        return int(self.x.shape[0])

    def reserve(self, capacity: int) -> None:
        """Grow the arrays to hold at least ``capacity`` rows."""
        if capacity <= self.capacity:
            return
        cap = max(int(capacity), 2 * self.capacity)
        for name in ("x", "v", "w", "f", "tq", "radius", "mass", "inertia", "flags"):
            setattr(self, name, _grow(getattr(self, name), cap))
        ids = np.full(cap, -1, dtype=np.int64)
        ids[: self.n] = self.ids[: self.n]
        self.ids = ids

    def add(self, x: np.ndarray, radius: np.ndarray, density: float, v: np.ndarray | None = None,
            w: np.ndarray | None = None, flags: int = 0) -> np.ndarray:
        """Append spheres; returns their new ids (k,).

        Args:
            x: (k, 3) positions, m. radius: (k,) or scalar, m. density: kg/m^3.
            v, w: optional (k, 3) initial velocities (m/s, rad/s).
        """
        x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        k = len(x)
        r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (k,))
        if k and (not np.all(np.isfinite(x)) or np.any(r <= 0)):
            raise ValueError("particles need finite positions and positive radii")
        self.reserve(self.n + k)
        s = slice(self.n, self.n + k)
        self.x[s] = x
        self.v[s] = 0.0 if v is None else np.asarray(v, dtype=np.float64).reshape(-1, 3)
        self.w[s] = 0.0 if w is None else np.asarray(w, dtype=np.float64).reshape(-1, 3)
        self.f[s] = 0.0
        self.tq[s] = 0.0
        self.radius[s] = r
        self.mass[s] = density * 4.0 / 3.0 * np.pi * r**3
        self.inertia[s] = 0.4 * self.mass[s] * r**2
        new_ids = np.arange(self.next_id, self.next_id + k, dtype=np.int64)
        self.ids[s] = new_ids
        self.flags[s] = flags
        self.n += k
        self.next_id += k
        self.version += 1
        return new_ids

    def remove(self, mask: np.ndarray, keep_order: bool = True) -> np.ndarray:
        """Remove live rows where ``mask`` (n,) is True.

        ``keep_order`` (default) keeps the order of the rest (an in-place pass over all rows);
        ``False`` moves the last kept rows into the holes instead (work proportional to the
        removed count; the rows after the new end keep nothing). Returns the ids (k,) of the
        removed particles.
        """
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n,):
            raise ValueError(f"mask must have shape ({self.n},), got {mask.shape}")
        gone = self.ids[: self.n][mask].copy()
        if len(gone) == 0:
            return gone
        from granrom.core.dem.kernels.compact import compact_1d, compact_2d

        m = self.n - len(gone)
        if not keep_order:
            holes = np.flatnonzero(mask[:m])
            tail = m + np.flatnonzero(~mask[m:])
            for name in _ROW_ARRAYS:
                a = getattr(self, name)
                a[holes] = a[tail]
            self.ids[m:self.n] = -1
            self.n = m
            self.version += 1
            return gone
        keep = ~mask
        for name in _ROW_ARRAYS:
            a = getattr(self, name)
            (compact_2d if a.ndim == 2 else compact_1d)(a, keep, self.n)
        self.ids[m:self.n] = -1
        self.n = m
        self.version += 1
        return gone

    def copy_from(self, other: "Particles") -> None:
        """Make this set a copy of ``other`` (rows, ``n``, ``next_id``) in place, so whoever holds
        this object (an engine, a reduced simulation) sees the new state; ``version`` is bumped
        past both so cached neighbour lists are rebuilt."""
        self.reserve(other.n)
        n = other.n
        for name in _ROW_ARRAYS:
            getattr(self, name)[:n] = getattr(other, name)[:n]
        self.ids[n:] = -1
        self.n = n
        self.next_id = other.next_id
        self.version = max(self.version, other.version) + 1

    def permute(self, order: np.ndarray) -> None:
        """Reorder live rows: new row i holds old row ``order[i]`` (a permutation of range(n))."""
        for name in _ROW_ARRAYS:
            a = getattr(self, name)
            a[: self.n] = a[order]
        self.version += 1

    def view(self, name: str) -> np.ndarray:
        """The live rows of array ``name``."""
        return getattr(self, name)[: self.n]


@dataclass(frozen=True)
class Material:
    """Particle material and the particle-particle contact law parameters.

    Attributes:
        density: kg/m^3. youngs_modulus: E, Pa. poisson_ratio: nu.
        restitution: normal coefficient of restitution e in (0, 1] (see contact docs for e -> 0).
        friction: Coulomb sliding friction coefficient mu (particle-particle).
        rolling_friction: rolling resistance coefficient mu_r (dimensionless).
        shear_modulus: G, Pa (default E / (2 (1 + nu))).
        restitution_model: how ``restitution`` sets the normal damping: ``"calibrated"``
            (granrom's default: the damping constant is calibrated so that a head-on Hertz impact
            rebounds with exactly ``e``) or ``"lammps"`` (LAMMPS ``damping coeff_restitution``:
            the closed form ``sqrt(5) (-ln e) / sqrt(pi^2 + ln^2 e)``, whose measured restitution
            is higher, 0.25 for a set 0.1).
        tangential_damping: gamma_t / gamma_n (LAMMPS ``tangential mindlin NULL x_gammat mu``).
        rolling_model: ``"relative"`` (granrom's default: ``k_r = rolling_stiffness * k_t``,
            ``gamma_r = rolling_damping * gamma_t``, both following the contact size) or ``"sds"``
            (LAMMPS ``rolling sds k_roll gamma_roll mu_roll``: absolute ``k_r = rolling_stiffness``
            N/m and ``gamma_r = rolling_damping`` N s/m).
        rolling_stiffness: k_r / k_t ("relative") or k_r in N/m ("sds").
        rolling_damping: gamma_r / gamma_t ("relative", None = 1) or gamma_r in N s/m ("sds",
            None = 0).
        limit_damping: the total normal force (Hertz + dashpot) is clipped at zero, no attraction
            (granrom's default; LAMMPS keyword ``limit_damping``). False lets the dashpot pull
            (LAMMPS without the keyword); the Coulomb and rolling limits then use ``|F_n|``.
    """

    density: float = 2500.0
    youngs_modulus: float = 1.0e8
    poisson_ratio: float = 0.3
    restitution: float = 0.1
    friction: float = 0.5
    rolling_friction: float = 0.2
    shear_modulus: float | None = None
    restitution_model: str = "calibrated"
    tangential_damping: float = 1.0
    rolling_model: str = "relative"
    rolling_stiffness: float = 1.0
    rolling_damping: float | None = None
    limit_damping: bool = True

    @property
    def G(self) -> float:
        return self.shear_modulus if self.shear_modulus is not None else (
            self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio)))


@dataclass
class Walls:
    """Planes and plates (finite rectangles), static or attached to a kinematic body.

    A wall is a rectangle centred at ``point`` spanned by unit axes ``axis_u`` and ``axis_v``
    with half-extents ``half_u``/``half_v`` (``inf`` for an unbounded plane) and unit normal
    ``normal = axis_u x axis_v``. A one-sided wall keeps particles on its +normal side (no
    tunnelling at any speed); a two-sided plate (the blade) pushes particles out of whichever
    face they touch, with edges and corners contacting as such.

    Attributes:
        point, normal, axis_u, axis_v: (W, 3) world geometry, m.
        half_u, half_v: (W,) half-extents, m.
        friction: (W,) Coulomb coefficient of each wall (0 for frictionless).
        rolling_friction: (W,) rolling resistance coefficient.
        one_sided: (W,) bool.
        body: (W,) int, index into KinematicBodies, or -1 for a static wall.
        local_point: (W, 3) for body walls, ``point`` relative to the body position, m.
        names: W labels.
    """

    point: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    normal: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    axis_u: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    axis_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    half_u: np.ndarray = field(default_factory=lambda: np.zeros(0))
    half_v: np.ndarray = field(default_factory=lambda: np.zeros(0))
    friction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rolling_friction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    one_sided: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.bool_))
    body: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    local_point: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    names: list[str] = field(default_factory=list)

    @property
    def count(self) -> int:
        return len(self.names)

    def add(self, name: str, point, axis_u, axis_v, half_u: float = np.inf, half_v: float = np.inf,
            friction: float = 0.5, rolling_friction: float = 0.0, one_sided: bool = True,
            body: int = -1, body_position=None) -> int:
        """Append a wall; axes are orthonormalised; returns its index.

        For a body wall (``body >= 0``) give ``body_position`` (3,) so the local offset is kept.
        """
        u = np.asarray(axis_u, dtype=np.float64)
        u = u / np.linalg.norm(u)
        v = np.asarray(axis_v, dtype=np.float64)
        v = v - u * (u @ v)
        v = v / np.linalg.norm(v)
        nrm = np.cross(u, v)
        p = np.asarray(point, dtype=np.float64)
        lp = p - (np.asarray(body_position, dtype=np.float64) if body >= 0 else 0.0)
        row = lambda a, b: np.vstack([a, np.asarray(b, dtype=a.dtype).reshape(1, -1)])  # noqa: E731
        cat = lambda a, b: np.concatenate([a, np.asarray([b], dtype=a.dtype)])  # noqa: E731
        self.point, self.normal = row(self.point, p), row(self.normal, nrm)
        self.axis_u, self.axis_v = row(self.axis_u, u), row(self.axis_v, v)
        self.local_point = row(self.local_point, lp)
        self.half_u, self.half_v = cat(self.half_u, half_u), cat(self.half_v, half_v)
        self.friction, self.rolling_friction = cat(self.friction, friction), cat(self.rolling_friction, rolling_friction)
        self.one_sided, self.body = cat(self.one_sided, one_sided), cat(self.body, body)
        self.names.append(name)
        return self.count - 1


@dataclass
class KinematicBodies:
    """Rigid bodies with prescribed translation (the blade's carrier), carrying walls/plates.

    The body translates only (its orientation is fixed); its velocity is set by a controller
    each step. The measured reaction is the constraint force that holds the body to its
    kinematic carrier: ``reaction = mass * (a - g) - F_contact`` (blade weight included, as in
    the paper), with ``F_contact`` the sum of particle contact forces on its plates.

    Attributes:
        names: B labels.
        position: (B, 3) reference point, m.
        velocity: (B, 3) m/s.
        mass: (B,) kg (for the weight and inertia in the reaction).
        contact_force: (B, 3) sum of particle forces on the body in the last step, N.
        contact_torque: (B, 3) their torque about the reference point, N m.
        reaction: (B, 3) constraint force on the body from its carrier, N.
    """

    names: list[str] = field(default_factory=list)
    position: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    mass: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_torque: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    reaction: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def count(self) -> int:
        return len(self.names)

    def add(self, name: str, position, mass: float, velocity=(0.0, 0.0, 0.0)) -> int:
        """Append a body; returns its index."""
        row = lambda a, b: np.vstack([a, np.asarray(b, dtype=np.float64).reshape(1, 3)])  # noqa: E731
        self.position, self.velocity = row(self.position, position), row(self.velocity, velocity)
        self.contact_force = row(self.contact_force, np.zeros(3))
        self.contact_torque = row(self.contact_torque, np.zeros(3))
        self.reaction = row(self.reaction, np.zeros(3))
        self.mass = np.concatenate([self.mass, [float(mass)]])
        self.names.append(name)
        return self.count - 1

    def index(self, name: str) -> int:
        return self.names.index(name)
