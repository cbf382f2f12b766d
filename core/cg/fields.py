"""Coarse-graining of particle states onto a voxel grid (paper section 4.1).

Two coarse-graining functions:

- ``"heaviside"`` (used online by the reduced DEM, 60 Hz): each particle's mass and momentum are
  shared among the voxels by the volume overlap of its bounding box (cube of side ``2 r``) with
  each voxel. The part of a box that lies outside the grid is dropped.
- ``"gaussian"`` (offline analysis): ``phi(x, R) ~ exp(-|x|^2 / 2R^2)`` evaluated at the voxel
  centres, cut off at ``|x| = 3R`` and normalised *discretely* per particle: the weights over all
  lattice centres within 3R (the lattice continued beyond the grid) sum to one. So the
  truncation (a continuous sphere of radius 3R holds 97.07 % of a 3D Gaussian) is accounted for,
  and the share of the kernel outside the grid is dropped as in the Heaviside scheme.

What is conserved (both methods, to float rounding): with ``w_ai`` the weight of particle ``a`` in
voxel ``i`` (its fraction inside voxel ``i``),

    sum_i rho_i V = sum_a m_a sum_i w_ai          sum_i p_i V = sum_a m_a v_a sum_i w_ai

and ``sum_i w_ai = 1`` for a particle whose box (Heaviside) or cut-off sphere (Gaussian) lies
inside the grid, so then its mass and momentum are recovered exactly. ``inside_fraction`` gives
``sum_i w_ai`` per particle.

Fields per voxel (flat C voxel order of :class:`~granrom.core.grid.GridSpec`):

- ``mass_density`` rho_i = sum_a w_ai m_a / V, kg/m^3 (V = voxel volume).
- ``momentum_density`` p_i = sum_a w_ai m_a v_a / V, kg/(m^2 s).
- ``velocity`` u_i = p_i / rho_i, m/s; zero in empty voxels.
- ``temperature`` T_i = sum_a w_ai m_a |v_a - u_i|^2 / sum_a w_ai m_a (mass-weighted granular
  temperature, m^2/s^2); zero in empty voxels. Computed in the same single pass as
  sum w m |v|^2 / sum w m - |u|^2 (clipped at 0; float64 cancellation leaves ~1e-16 |u|^2,
  so uniform motion gives T <~ 1e-15 |u|^2), or, with ``stress=True``, from an exact second pass.
- ``occupancy`` H(P)_i = rho_i > ``occupancy_threshold`` (kg/m^3). The default threshold 0 is
  the paper's "non-vanishing mass density"; :func:`bulk_threshold` gives the usual alternative,
  a fraction of the nominal bulk density.
- ``kinetic_stress`` (optional) sigma_i = sum_a w_ai m_a v'_a v'_a^T / V with v' = v_a - u_i,
  (nv, 3, 3) Pa, positive-definite (compression-positive convention); trace(sigma) = rho T.

Body-frame grids (the blade's co-moving grid): pass the grid's *world* lower corner as
``origin`` at call time (``grid.world_origin(body_position)``); velocities stay in world frame.

For the online loop use a preallocated workspace: ``ws = CGFields.empty(grid)`` once, then
``coarse_grain(..., out=ws)`` fills its arrays in place (no allocation, nogil kernels).

Surface height: :func:`surface_height` (top of the highest occupied voxel per column),
:func:`particle_surface_height` (top of the highest particle per column) and the inverse
:func:`occupancy_from_height` (voxels under a height map; by centre, or by fraction).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from granrom.core.cg import kernels as K
from granrom.core.grid import GridSpec

METHODS = ("heaviside", "gaussian")

TRUNCATED_GAUSSIAN_MASS = 0.9707091134651118
"""Mass fraction of a continuous 3D Gaussian inside the sphere |x| <= 3R
(erf(3/sqrt 2) - 3 sqrt(2/pi) exp(-9/2)); the discrete normalisation divides this out."""


@dataclass
class CGFields:
    """Coarse-grained fields on a grid (flat C voxel order, nv = grid.n_voxels).

    Attributes:
        mass_density: (nv,) kg/m^3.
        momentum_density: (nv, 3) kg/(m^2 s).
        velocity: (nv, 3) m/s, zero where empty.
        temperature: (nv,) m^2/s^2, mass-weighted <|v_a - u|^2>, zero where empty (zero
            everywhere when computed with ``temperature=False``).
        occupancy: (nv,) bool, mass_density > threshold.
        kinetic_stress: (nv, 3, 3) Pa, or None when not requested.
        origin: (3,) world lower corner used, m.
    """

    mass_density: np.ndarray
    momentum_density: np.ndarray
    velocity: np.ndarray
    temperature: np.ndarray
    occupancy: np.ndarray
    kinetic_stress: np.ndarray | None = None
    origin: np.ndarray | None = None
    # scratch sums kept so `out=` calls allocate nothing: _acc (nv, 5) = [sum w m (kg),
    # sum w m v (kg m/s), sum w m |v|^2]; _t (nv,) and _s (nv, 3, 3) for the stress pass
    _acc: np.ndarray | None = None
    _t: np.ndarray | None = None
    _s: np.ndarray | None = None
    # per-chunk sums of the parallel Heaviside deposit, (threads, nv, 5); made on first use
    _part: np.ndarray | None = None

    @classmethod
    def empty(cls, grid: GridSpec, stress: bool = False) -> "CGFields":
        """A zeroed workspace for ``coarse_grain(..., out=...)`` on ``grid``."""
        nv = grid.n_voxels
        return cls(
            mass_density=np.zeros(nv), momentum_density=np.zeros((nv, 3)),
            velocity=np.zeros((nv, 3)), temperature=np.zeros(nv),
            occupancy=np.zeros(nv, dtype=bool),
            kinetic_stress=np.zeros((nv, 3, 3)) if stress else None,
            origin=np.zeros(3), _acc=np.zeros((nv, 5)),
            _t=np.zeros(nv if stress else 1), _s=np.zeros((nv if stress else 1, 3, 3)),
        )

    @property
    def n_voxels(self) -> int:
        return int(self.mass_density.shape[0])

    def total_mass(self, grid: GridSpec) -> float:
        """Mass inside the grid, kg (sum of rho V)."""
        return float(self.mass_density.sum() * grid.voxel_volume)

    def total_momentum(self, grid: GridSpec) -> np.ndarray:
        """(3,) momentum inside the grid, kg m/s."""
        return self.momentum_density.sum(axis=0) * grid.voxel_volume


def bulk_threshold(bulk_density: float, fraction: float = 0.05) -> float:
    """Occupancy threshold ``fraction * bulk_density`` in kg/m^3 (e.g. 0.05 * 1500)."""
    if not (bulk_density > 0 and 0 <= fraction < 1):
        raise ValueError(f"need bulk_density > 0 and 0 <= fraction < 1, got {bulk_density}, {fraction}")
    return float(fraction * bulk_density)


def occupancy(mass_density: np.ndarray, threshold: float = 0.0) -> np.ndarray:
    """H(P): bool array, ``mass_density > threshold`` (kg/m^3); works on (nv,) or (n, nv)."""
    if threshold < 0:
        raise ValueError(f"occupancy threshold must be >= 0 kg/m^3, got {threshold}")
    return np.asarray(mass_density) > threshold


def _as_particles(x, v, mass, radius, need_radius: bool = True, check: bool = True):
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        if x.size == 0:
            x = x.reshape(0, 3)
        else:
            raise ValueError(f"x must have shape (n, 3), got {x.shape}")
    n = x.shape[0]
    v = np.ascontiguousarray(v, dtype=np.float64)
    if v.size == 0 and n == 0:
        v = v.reshape(0, 3)
    if v.shape != (n, 3):
        raise ValueError(f"v must have shape ({n}, 3) like x, got {v.shape}")
    mass = np.ascontiguousarray(mass, dtype=np.float64).reshape(-1) if np.ndim(mass) else \
        np.full(n, float(mass))
    if mass.shape != (n,):
        raise ValueError(f"mass must have shape ({n},), got {mass.shape}")
    if radius is None:
        if need_radius:
            raise ValueError("radius is required for Heaviside coarse-graining")
        radius = np.zeros(n)
    radius = np.ascontiguousarray(radius, dtype=np.float64).reshape(-1) if np.ndim(radius) else \
        np.full(n, float(radius))
    if radius.shape != (n,):
        raise ValueError(f"radius must have shape ({n},), got {radius.shape}")
    if n and check:
        code = K.check_particles(x, v, mass, radius)
        if code:
            raise ValueError({1: "particle positions and velocities must be finite",
                              2: "particle masses must be finite and >= 0",
                              3: "particle radii must be finite and >= 0"}[code])
    return x, v, mass, radius


PARALLEL_MIN_PARTICLES = 20_000
"""Heaviside deposits of at least this many particles run in parallel over numba's threads
(the calling thread's ``numba.get_num_threads()``): 95,000 particles 2.0 -> 1.6 ms on this VM's two
cores (waking the second thread costs about 0.5 ms of that).
Below it the serial kernel is as fast and the sums keep one order for any thread count."""


def _deposit_threads(n: int) -> int:
    """Chunks for the Heaviside deposit of n particles (1 = serial kernel)."""
    if n < PARALLEL_MIN_PARTICLES:
        return 1
    import numba

    return max(1, int(numba.get_num_threads()))


def _origin(grid: GridSpec, origin) -> np.ndarray:
    if origin is None:
        if grid.body is not None:
            raise ValueError(f"grid in frame {grid.frame!r} needs origin= (its world lower corner, "
                             "grid.world_origin(body_position))")
        return np.asarray(grid.origin, dtype=np.float64)
    o = np.asarray(origin, dtype=np.float64).reshape(-1)
    if o.shape != (3,) or not np.isfinite(o).all():
        raise ValueError(f"origin must be 3 finite numbers (m), got {origin!r}")
    return o


def default_R(grid: GridSpec) -> float:
    """Default Gaussian smoothing length: the shortest voxel side L_min, m."""
    return float(np.min(grid.voxel_size))


def coarse_grain(x: np.ndarray, v: np.ndarray, mass: np.ndarray, radius: np.ndarray | None,
                 grid: GridSpec, origin: np.ndarray | None = None, method: str = "heaviside",
                 R: float | None = None, *, occupancy_threshold: float = 0.0,
                 temperature: bool = True, stress: bool = False,
                 out: CGFields | None = None, check: bool = True) -> CGFields:
    """Coarse-grain particles onto ``grid``.

    Args:
        x: (n, 3) positions, m (world frame).
        v: (n, 3) velocities, m/s (world frame).
        mass: (n,) masses, kg (or a scalar for all).
        radius: (n,) radii, m (or a scalar); used by Heaviside only (None allowed for Gaussian).
        grid: the voxel grid.
        origin: (3,) world lower corner of the grid at this instant, m; default ``grid.origin``
            (required for a body-frame grid).
        method: ``"heaviside"`` (box overlap) or ``"gaussian"`` (3R cut-off).
        R: Gaussian smoothing length, m (default: shortest voxel side).
        occupancy_threshold: kg/m^3; occupied where mass density is strictly above it.
        temperature: compute the granular temperature (from the same single pass, as
            sum w m |v|^2 / sum w m - |u|^2, clipped at 0); False leaves it zero.
        stress: also compute the kinetic stress tensor with an exact second pass (the
            temperature then comes from that pass, sum w m |v - u|^2 / sum w m).
        out: workspace from :meth:`CGFields.empty`; filled in place and returned.
        check: validate finiteness and signs of the particle arrays (shapes are always
            checked); the online loop may pass False for arrays it owns.

    Returns:
        CGFields (``out`` when given; its arrays are overwritten by the next call with it).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if occupancy_threshold < 0:
        raise ValueError(f"occupancy_threshold must be >= 0 kg/m^3, got {occupancy_threshold}")
    x, v, mass, radius = _as_particles(x, v, mass, radius, need_radius=(method == "heaviside"),
                                       check=check)
    o = _origin(grid, origin)
    nx, ny, nz = grid.shape
    h = grid.voxel_size
    if out is None:
        out = CGFields.empty(grid, stress=stress)
    else:
        if out.n_voxels != grid.n_voxels or out._acc is None:
            raise ValueError("out= must be CGFields.empty(grid) for this grid")
        if stress and out.kinetic_stress is None:
            raise ValueError("out= was made without stress; use CGFields.empty(grid, stress=True)")
    out.origin[:] = o
    acc = out._acc
    if method == "heaviside":
        nt = _deposit_threads(x.shape[0])
        if nt > 1:
            if out._part is None or out._part.shape[0] != nt or out._part.shape[1] != acc.shape[0]:
                out._part = np.zeros((nt,) + acc.shape)
            K.heaviside_deposit_parallel(x, v, mass, radius, o, h, nx, ny, nz, acc, out._part)
        else:
            K.heaviside_deposit(x, v, mass, radius, o, h, nx, ny, nz, acc)
    else:
        R = default_R(grid) if R is None else float(R)
        if not (R > 0 and np.isfinite(R)):
            raise ValueError(f"Gaussian smoothing length R must be > 0 m, got {R}")
        K.gaussian_pass(x, v, mass, o, h, nx, ny, nz, R, out.velocity, acc, out._t, out._s, False)
    K.finish_fields(acc[:, 0], acc[:, 1:4], 1.0 / grid.voxel_volume, out.mass_density,
                    out.momentum_density, out.velocity)
    if stress:
        if method == "heaviside":
            K.heaviside_fluctuation(x, v, mass, radius, o, h, nx, ny, nz, out.velocity, out._t,
                                    out._s)
        else:
            K.gaussian_pass(x, v, mass, o, h, nx, ny, nz, R, out.velocity, acc, out._t, out._s,
                            True)
        K.finish_temperature(acc[:, 0], out._t, out.temperature)
        np.multiply(out._s, 1.0 / grid.voxel_volume, out=out.kinetic_stress)
    elif temperature:
        K.finish_temperature_onepass(acc, out.velocity, out.temperature)
    else:
        out.temperature[:] = 0.0
    np.greater(out.mass_density, occupancy_threshold, out=out.occupancy)
    return out


def inside_fraction(x: np.ndarray, radius: np.ndarray | None, grid: GridSpec,
                    origin: np.ndarray | None = None, method: str = "heaviside",
                    R: float | None = None) -> np.ndarray:
    """(n,) share of each particle's weight that lands inside the grid (1 = fully inside).

    Computed per particle with the same kernels (one particle at a time; for tests and
    diagnostics, not the hot path).
    """
    x, _, _, radius = _as_particles(x, np.zeros_like(np.asarray(x, dtype=float)),
                                    np.ones(len(x)), radius, need_radius=(method == "heaviside"))
    ws = CGFields.empty(grid)
    res = np.empty(x.shape[0])
    for a in range(x.shape[0]):
        f = coarse_grain(x[a:a + 1], np.zeros((1, 3)), [1.0], radius[a:a + 1], grid, origin,
                         method, R, temperature=False, out=ws)
        res[a] = f._acc[:, 0].sum()
    return res


# -- surface height ----------------------------------------------------------------------

def _column_view(a: np.ndarray, grid: GridSpec) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != (grid.n_voxels,):
        raise ValueError(f"expected a flat (nv,) = ({grid.n_voxels},) voxel array, got {a.shape}")
    return a.reshape(grid.shape)


def surface_height(occ: np.ndarray, grid: GridSpec, origin: np.ndarray | None = None,
                   empty: float | None = None) -> np.ndarray:
    """Surface height from occupancy: the top face of the highest occupied voxel per column.

    Args:
        occ: (nv,) bool occupancy (flat C order).
        grid, origin: as :func:`coarse_grain`.
        empty: value for columns with no occupied voxel (default: the grid's bottom z).

    Returns:
        (nx, ny) world z of the surface, m.
    """
    o = _origin(grid, origin)
    occ3 = _column_view(occ, grid).astype(bool)
    nz = grid.shape[2]
    hz = grid.voxel_size[2]
    any_ = occ3.any(axis=2)
    top = nz - np.argmax(occ3[:, :, ::-1], axis=2)  # index of highest occupied + 1
    hgt = o[2] + top * hz
    hgt[~any_] = o[2] if empty is None else empty
    return hgt


def particle_surface_height(x: np.ndarray, radius: np.ndarray, grid: GridSpec,
                            origin: np.ndarray | None = None) -> np.ndarray:
    """Surface height from particles: per column, max of ``z_a + r_a`` over particles whose
    centre lies in the column; clipped to [grid bottom, grid top]; empty columns get the bottom.

    Args:
        x: (n, 3) m. radius: (n,) m.

    Returns:
        (nx, ny) world z, m.
    """
    x, _, _, radius = _as_particles(x, np.zeros_like(np.asarray(x, dtype=float)),
                                    np.zeros(len(x)), radius)
    o = _origin(grid, origin)
    nx, ny, _ = grid.shape
    out = np.full((nx, ny), o[2])
    K.particle_top(x, radius, o, grid.voxel_size, nx, ny, o[2] + grid.extent[2], out)
    return out


def occupancy_from_height(height: np.ndarray, grid: GridSpec, origin: np.ndarray | None = None,
                          mode: str = "centre") -> np.ndarray:
    """Occupancy under a height map (the sensor input of the service).

    Args:
        height: (nx, ny) world z of the surface per column, m (NaN = no reading: empty column).
        mode: ``"centre"``: a voxel is occupied when its centre lies strictly below the surface
            (bool (nv,)); ``"fraction"``: the fraction of each voxel's height below the surface,
            float (nv,) in [0, 1].

    Returns:
        (nv,) flat C order occupancy (bool) or fill fraction (float64).

    Round trip: for ``"centre"``, ``surface_height(occupancy_from_height(h))`` is ``h`` rounded
    to the nearest voxel face (exact when ``h`` lies on faces); for ``"fraction"``,
    :func:`fill_height` returns ``h`` clipped to the grid.
    """
    o = _origin(grid, origin)
    hm = np.asarray(height, dtype=np.float64)
    nx, ny, nz = grid.shape
    if hm.shape != (nx, ny):
        raise ValueError(f"height map must have shape (nx, ny) = ({nx}, {ny}), got {hm.shape}")
    hm = np.where(np.isnan(hm), -np.inf, hm)
    hz = grid.voxel_size[2]
    if mode == "centre":
        zc = o[2] + (np.arange(nz) + 0.5) * hz
        return (zc[None, None, :] < hm[:, :, None]).reshape(-1)
    if mode == "fraction":
        zlo = o[2] + np.arange(nz) * hz
        frac = np.clip((hm[:, :, None] - zlo[None, None, :]) / hz, 0.0, 1.0)
        return frac.reshape(-1)
    raise ValueError(f"mode must be 'centre' or 'fraction', got {mode!r}")


def fill_height(fraction: np.ndarray, grid: GridSpec, origin: np.ndarray | None = None) -> np.ndarray:
    """(nx, ny) height of the material if each column's voxels were stacked: bottom z +
    voxel height * sum of fill fractions (inverse of ``occupancy_from_height(mode="fraction")``), m."""
    o = _origin(grid, origin)
    f3 = _column_view(fraction, grid).astype(np.float64)
    return o[2] + grid.voxel_size[2] * f3.sum(axis=2)
