"""Validation of the DEM engine against theory (Chung & Ooi 2011 tests 1-4 and more).

Every check returns rows ``{"name", "expected", "measured", "rel_error", "passed"}``; the
``granrom validate dem`` command prints them as a table and writes ``{"tests": rows}`` as JSON.
The same functions run on small cases in ``tests/dem``.

Notes on the reference values:
- Hertz elastic impact: ``delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)``,
  ``F_max = 4/3 E* sqrt(R*) delta_max^(3/2)``, ``t_c = 2.9432 delta_max / v``. The wall is
  taken as the particle's own material (``R* = r``, ``m* = m``), as in LAMMPS ``wall/gran``.
- Oblique impact above the gross-sliding limit (``tan theta > 7/2 mu (1+e)``): rigid-body
  impulse theory, ``v_t' = v_t - mu (1+e) v_n``, ``w' r = 5/2 mu (1+e) v_n``. Below the limit
  the Mindlin micro-slip response has no closed form (Maw et al. computed it numerically); there
  the reference is the same law integrated with a 10x smaller step (a convergence check).
- Sliding sphere: deceleration ``mu g`` until it rolls at ``5/7 v0``. Rolling resistance
  (rolling torque ``mu_r F_n r``): deceleration ``5/7 mu_r g``, stopping distance ``v0^2/(2a)``.
"""
from __future__ import annotations

import numpy as np

from granrom.core.dem.simulation import Simulation
from granrom.core.dem.state import Material, Particles, Walls
from granrom.core.dem.timestep import hertz_contact_time, hertz_overlap, hertz_peak_force

TOL = 0.02
ALUMINA = dict(density=4000.0, youngs_modulus=3.8e11, poisson_ratio=0.23)


def _row(name: str, expected: float, measured: float, tol: float = TOL, absolute: bool = False) -> dict:
    err = abs(measured - expected) if absolute else abs(measured - expected) / max(abs(expected), 1e-300)
    return {"name": name, "expected": float(expected), "measured": float(measured), "rel_error": float(err),
            "passed": bool(err <= tol)}


def _floor(friction=0.0, rolling=0.0) -> Walls:
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0), friction=friction, rolling_friction=rolling)
    return w


def _impact(material: Material, r: float, v: float, wall: bool, steps_per_contact: int = 400):
    """Head-on impact (pair or on a floor); returns (peak force N, max overlap m, contact time s, e)."""
    m = material.density * 4.0 / 3.0 * np.pi * r**3
    e_star = material.youngs_modulus / (2 * (1 - material.poisson_ratio**2))
    m_eff, r_eff = (m, r) if wall else (0.5 * m, 0.5 * r)
    tc = hertz_contact_time(m_eff, r_eff, e_star, v)
    dt = tc / steps_per_contact
    gap = 2 * v * dt
    if wall:
        p = Particles.from_arrays(np.array([[0, 0, r + gap]]), np.array([r]), material.density,
                                  v=np.array([[0, 0, -v]]))
        walls = _floor(material.friction)
    else:
        p = Particles.from_arrays(np.array([[0, 0, 0], [2 * r + gap, 0, 0]]), np.array([r, r]), material.density,
                                  v=np.array([[0.5 * v, 0, 0], [-0.5 * v, 0, 0]]))
        walls = None
    sim = Simulation(p, material, walls, gravity=(0, 0, 0), dt=dt, skin=0.5 * r, threads=1,
                     impact_velocity=v)
    fmax = dmax = 0.0
    touching = 0
    for _ in range(3 * steps_per_contact):
        sim.step()
        if wall:
            d = r - p.x[0, 2]
        else:
            d = 2 * r - (p.x[1, 0] - p.x[0, 0])
        if d > 0:
            touching += 1
            fmax = max(fmax, float(np.linalg.norm(p.f[0])))
            dmax = max(dmax, d)
        elif touching:
            break
    if wall:
        e = p.v[0, 2] / v
    else:
        e = (p.v[1, 0] - p.v[0, 0]) / v
    return fmax, dmax, touching * dt, float(e)


def hertz_impacts(r: float = 0.1, v: float = 10.0) -> list[dict]:
    """Chung & Ooi tests 1-2: elastic normal impact sphere-sphere and sphere-wall (alumina)."""
    mat = Material(restitution=1.0, friction=0.0, rolling_friction=0.0, **ALUMINA)
    e_star = mat.youngs_modulus / (2 * (1 - mat.poisson_ratio**2))
    m = mat.density * 4.0 / 3.0 * np.pi * r**3
    rows = []
    for wall, (m_eff, r_eff), tag in ((False, (0.5 * m, 0.5 * r), "sphere-sphere"), (True, (m, r), "sphere-wall")):
        f, d, tc, _ = _impact(mat, r, v, wall)
        rows.append(_row(f"C&O 1-2 {tag}: peak force (N)", hertz_peak_force(m_eff, r_eff, e_star, v), f))
        rows.append(_row(f"C&O 1-2 {tag}: max overlap (m)", hertz_overlap(m_eff, r_eff, e_star, v), d))
        rows.append(_row(f"C&O 1-2 {tag}: contact time (s)", hertz_contact_time(m_eff, r_eff, e_star, v), tc))
    return rows


def restitution(values=(0.2, 0.4, 0.6, 0.8, 1.0), r: float = 0.05, v: float = 2.0) -> list[dict]:
    """Chung & Ooi test 3: normal impact with set restitution (E 1e8 spheres, pair and wall)."""
    rows = []
    for e in values:
        mat = Material(restitution=e, friction=0.0, rolling_friction=0.0)
        for wall in (False, True):
            _, _, _, em = _impact(mat, r, v, wall, steps_per_contact=200)
            rows.append(_row(f"C&O 3 restitution e={e:g} ({'wall' if wall else 'pair'})", e, em))
    return rows


def _oblique(theta_deg: float, dt_factor: float = 1.0, r: float = 0.0025, vn: float = 3.9, mu: float = 0.092):
    mat = Material(restitution=1.0, friction=mu, rolling_friction=0.0, **ALUMINA)
    m = mat.density * 4.0 / 3.0 * np.pi * r**3
    e_star = mat.youngs_modulus / (2 * (1 - mat.poisson_ratio**2))
    vt = vn * np.tan(np.radians(theta_deg))
    tc = hertz_contact_time(m, r, e_star, vn)
    dt = tc / 400 * dt_factor
    p = Particles.from_arrays(np.array([[0, 0, r + 2 * vn * dt]]), np.array([r]), mat.density,
                              v=np.array([[vt, 0, -vn]]))
    sim = Simulation(p, mat, _floor(mu), gravity=(0, 0, 0), dt=dt, skin=0.5 * r, threads=1, impact_velocity=vn)
    touched = False
    for _ in range(int(3 * tc / dt)):
        sim.step()
        if p.x[0, 2] < r:
            touched = True
        elif touched:
            break
    return float(p.v[0, 0]), float(p.v[0, 2]), float(p.w[0, 1]), vt, r


def oblique(angles_above=(45.0, 60.0, 75.0), angles_below=(10.0, 20.0), mu: float = 0.092) -> list[dict]:
    """Chung & Ooi test 4: oblique impact of an elastic alumina sphere on a wall (mu = 0.092)."""
    rows = []
    for th in angles_above:
        vtp, vnp, w, vt, r = _oblique(th, mu=mu)
        vn = 3.9
        jt = mu * (1.0 + 1.0) * vn
        rows.append(_row(f"C&O 4 theta={th:g}: tangential restitution", (vt - jt) / vt, vtp / vt))
        rows.append(_row(f"C&O 4 theta={th:g}: rebound spin w r (m/s)", 2.5 * jt, w * r))
        rows.append(_row(f"C&O 4 theta={th:g}: rebound angle (deg)", np.degrees(np.arctan2(vt - jt, vn)),
                         np.degrees(np.arctan2(vtp, vnp))))
    for th in angles_below:
        vtp, vnp, w, vt, r = _oblique(th, mu=mu)
        vtr, vnr, wr, _, _ = _oblique(th, dt_factor=0.1, mu=mu)
        rows.append(_row(f"C&O 4 theta={th:g} (below sliding; ref dt/10): tangential restitution", vtr / vt,
                         vtp / vt))
        rows.append(_row(f"C&O 4 theta={th:g} (below sliding; ref dt/10): rebound spin w r (m/s)", wr * r, w * r))
    return rows


def sliding(v0: float = 2.0, mu: float = 0.5, nx: int = 3) -> list[dict]:
    """A layer of nx*nx separate spheres sliding on a floor: deceleration mu g, then rolling at 5/7 v0."""
    r = 0.05
    mat = Material(restitution=0.5, friction=mu, rolling_friction=0.0)
    g = 9.81
    xy = (np.stack(np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij"), -1).reshape(-1, 2) * 3 * r)
    m = Particles.empty(nx * nx)
    # start resting at the static overlap so the normal force is settled
    z = r - (0.75 * mat.density * 4 / 3 * np.pi * r**3 * g * 2 * (1 - mat.poisson_ratio**2)
             / mat.youngs_modulus / np.sqrt(r)) ** (2 / 3)
    m.add(np.column_stack([xy, np.full(len(xy), z)]), r, mat.density, v=np.tile([v0, 0, 0], (len(xy), 1)))
    sim = Simulation(m, mat, _floor(mu), dt=5e-5, threads=1)
    ts = 2 * v0 / (7 * mu * g)
    t_a, t_b = 0.2 * ts, 0.7 * ts
    sim.run(t_a)
    va, ta = m.v[: m.n, 0].mean(), sim.t
    sim.run(t_b - t_a)
    vb, tb = m.v[: m.n, 0].mean(), sim.t
    sim.run(ts)
    return [_row("sliding layer: deceleration (m/s^2)", mu * g, (va - vb) / (tb - ta)),
            _row("sliding layer: rolling speed after slip (m/s)", 5.0 / 7.0 * v0, m.v[: m.n, 0].mean())]


def rolling(v0: float = 1.0, mu_r: float = 0.2) -> list[dict]:
    """A sphere rolling on a floor with rolling friction mu_r stops after v0^2 / (2 * 5/7 mu_r g)."""
    r = 0.05
    g = 9.81
    mat = Material(restitution=0.5, friction=0.5, rolling_friction=mu_r)
    z = r - (0.75 * mat.density * 4 / 3 * np.pi * r**3 * g * 2 * (1 - mat.poisson_ratio**2)
             / mat.youngs_modulus / np.sqrt(r)) ** (2 / 3)
    p = Particles.from_arrays(np.array([[0, 0, z]]), np.array([r]), mat.density, v=np.array([[v0, 0, 0]]))
    p.w[0] = (0, v0 / r, 0)
    sim = Simulation(p, mat, _floor(0.5, mu_r), dt=5e-5, threads=1)
    a = 5.0 / 7.0 * mu_r * g
    t_stop = v0 / a
    stopped_at = None
    while sim.t < 2 * t_stop:
        sim.run(0.002)
        if stopped_at is None and p.v[0, 0] <= 1e-3 * v0:
            stopped_at = sim.t
    return [_row("rolling resistance: stopping distance (m)", v0**2 / (2 * a), p.x[0, 0]),
            _row("rolling resistance: stopping time (s)", t_stop, stopped_at if stopped_at else np.inf)]


def momentum(n: int = 60, seed: int = 1) -> list[dict]:
    """Random collisions in free space (no gravity, no walls): linear momentum is conserved."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(n ** (1 / 3)))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n] * 0.25
    r = rng.uniform(0.05, 0.1, n)
    p = Particles.from_arrays(grid, r, 2500.0, v=rng.normal(0, 1.0, (n, 3)))
    p.w[:n] = rng.normal(0, 5.0, (n, 3))
    sim = Simulation(p, Material(restitution=0.3), None, gravity=(0, 0, 0), threads=1)
    p0 = (p.mass[:n, None] * p.v[:n]).sum(0)
    scale = (p.mass[:n, None] * np.abs(p.v[:n])).sum()
    hits = 0
    for _ in range(10):
        sim.run(0.02)
        hits += sim.n_contacts[0]
    p1 = (p.mass[:n, None] * p.v[:n]).sum(0)
    return [_row("momentum conservation: |dP| / sum m|v|", 0.0, float(np.abs(p1 - p0).max() / scale), tol=1e-12,
                 absolute=True),
            _row("momentum test had collisions (contacts seen)", 1.0, float(hits > 0), absolute=True, tol=0.0)]


def no_tunnelling(speed: float = 20.0, n: int = 20, seed: int = 2) -> list[dict]:
    """Spheres shot at a one-sided wall and a two-sided plate at ``speed`` never end up behind them."""
    rng = np.random.default_rng(seed)
    mat = Material(restitution=0.1)
    r = rng.uniform(0.05, 0.15, n)
    x = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), np.full(n, 0.5)]) * [1, 1, 1]
    x[:, 0] = np.arange(n) * 0.35
    dirs = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), -np.ones(n)])
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    p = Particles.from_arrays(x, r, mat.density, v=speed * dirs)
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0), friction=0.5)
    # a two-sided plate above the floor, hit from below by a second group
    q = Particles.from_arrays(x + [0, 3.0, 0], r, mat.density, v=-speed * dirs)
    p.add(q.x[:n], r, mat.density, v=q.v[:n])
    w.add("plate", (3.5, 3.0, 1.2), (1, 0, 0), (0, 1, 0), half_u=6.0, half_v=3.0, one_sided=False)
    sim = Simulation(p, mat, w, gravity=(0, 0, 0), threads=1, impact_velocity=speed)
    worst_floor = np.inf
    worst_plate = np.inf
    for _ in range(200):
        sim.step(5)
        worst_floor = min(worst_floor, float(p.x[:n, 2].min()))
        worst_plate = min(worst_plate, float((1.2 - p.x[n:2 * n, 2]).min()))
    return [_row(f"no tunnelling at {speed:g} m/s: min centre height above wall (m, must be > 0)", 1.0,
                 float(worst_floor > 0), absolute=True, tol=0.0),
            _row(f"no tunnelling at {speed:g} m/s: min centre distance below plate (m, must be > 0)", 1.0,
                 float(worst_plate > 0), absolute=True, tol=0.0)]


def settled_bed(n_side: int = 6, layers: int = 6, settle: float = 10.0, hold: float = 5.0,
                seed: int = 3) -> list[dict]:
    """Pour a small polydisperse bed into a box, settle it (until every speed < 1e-3 m/s, at most
    ``settle`` s), then the mean speed over the next ``hold`` s stays < 1e-3 m/s."""
    sim = make_bed(n_side, layers, seed=seed)
    p = sim.particles
    while sim.t < settle:  # settle until every sphere is (nearly) still, at most ``settle`` s
        sim.run(0.25)
        if np.linalg.norm(p.v[: p.n], axis=1).max() < 1e-3:
            break
    speeds = []
    steps = max(1, int(round(hold / sim.dt / 50)))
    for _ in range(50):
        sim.step(steps)
        p = sim.particles
        speeds.append(float(np.linalg.norm(p.v[: p.n], axis=1).mean()))
    return [_row(f"settled bed ({sim.particles.n} spheres) stays at rest: mean speed over {hold:g} s (m/s)",
                 0.0, float(np.mean(speeds)), tol=1e-3, absolute=True)]


def floor_force(sim: Simulation, wall: int = 0) -> float:
    """Normal force, N, of the spheres on the plane ``wall`` (a one-sided unbounded wall, static),
    from the law of the kernels (Hertz + dashpot at the velocity of the last step, clipped at
    zero with ``limit_damping``; the tangential forces lie in the plane)."""
    p, w, prm = sim.particles, sim.walls, sim.params
    n = p.n
    nrm = w.normal[wall]
    gap = (p.x[:n] - w.point[wall]) @ nrm - p.radius[:n]
    m = (gap < 0.0) & ((p.flags[:n] & 15) == 0)
    d = -gap[m]
    a = np.sqrt(p.radius[:n][m] * d)
    vn = p.v[:n][m] @ nrm
    fn = 4.0 / 3.0 * prm.e_star * a * d - prm.damp * np.sqrt(p.mass[:n][m] * a) * vn
    if prm.limit_damping:
        fn = np.maximum(fn, 0.0)
    return float(fn.sum())


def watch_bed(sim: Simulation, steps: int, samples: int = 20) -> dict:
    """Run ``steps`` steps in ``samples`` chunks and record, at the start and after each chunk:
    ``step``, ``e_rot`` and ``e_trans`` (J), ``w_max`` (rad/s), ``floor_ratio`` (floor normal
    force / weight of the live spheres) and ``dz`` (mean height minus the one at the start, m).
    Returns a dict of lists."""
    p = sim.particles
    weight = float(p.mass[: p.n].sum() * np.linalg.norm(sim.gravity))
    z0 = float(p.x[: p.n, 2].mean())
    out: dict[str, list] = {k: [] for k in ("step", "e_rot", "e_trans", "w_max", "floor_ratio", "dz")}
    chunk = max(1, int(steps) // int(samples))
    for k in range(samples + 1):
        if k:
            sim.step(chunk)
        n = p.n
        out["step"].append(sim.step_count)
        out["e_rot"].append(float(0.5 * (p.inertia[:n] * (p.w[:n] ** 2).sum(1)).sum()))
        out["e_trans"].append(float(0.5 * (p.mass[:n] * (p.v[:n] ** 2).sum(1)).sum()))
        out["w_max"].append(float(np.abs(p.w[:n]).max()))
        out["floor_ratio"].append(floor_force(sim) / weight)
        out["dz"].append(float(p.x[:n, 2].mean()) - z0)
    return out


def settle(sim: Simulation, max_time: float = 10.0, v_rest: float = 1e-3, w_rest: float = 0.05,
           chunk: float = 0.25) -> float:
    """Run in chunks of ``chunk`` s until the largest speed is below ``v_rest`` (m/s) and the
    largest spin below ``w_rest`` (rad/s), at most ``max_time`` s. Returns the time simulated, s."""
    p = sim.particles
    t0 = sim.t
    while sim.t - t0 < max_time:
        sim.run(chunk)
        n = p.n
        if np.linalg.norm(p.v[:n], axis=1).max() < v_rest and np.abs(p.w[:n]).max() < w_rest:
            break
    return sim.t - t0


def settled_small_bed(n_side: int = 6, layers: int = 6, seed: int = 3, settle_time: float = 10.0,
                      material: Material | None = None) -> Simulation:
    """:func:`make_bed` poured and settled at the automatic step (:func:`settle`)."""
    sim = make_bed(n_side, layers, seed=seed, dt=None, material=material)
    settle(sim, settle_time)
    return sim


def resting_bed(n_side: int = 6, layers: int = 6, seed: int = 3, hold_steps: int = 4000, dt: float | None = None,
                settle_time: float = 10.0, material: Material | None = None, tag: str = "",
                settled: Simulation | None = None) -> list[dict]:
    """A settled polydisperse bed held at rest for ``hold_steps`` steps of ``dt`` (None: the
    largest step the engine accepts for its material, ``sim.stable_dt()``): no energy gain.

    The bed is poured and settled at the automatic step (until it is truly at rest: every speed
    < 1e-3 m/s, every spin < 0.05 rad/s), then run at ``dt`` (set directly, bypassing the engine's check when a
    larger one is asked for: that is how a rejected step is shown to fail). Rows: rotational and
    total kinetic energy at the end and at their largest over the second half not above their
    start (+ 1e-3 J per 1,000 spheres), the floor carrying the weight as at the start (within
    1 %), and the bed not sinking (mean height change within 0.05 mm). ``settled``: a bed of
    :func:`settled_small_bed` to start from (copied; the other bed arguments are then unused).
    """
    if settled is not None:
        import copy

        sim = copy.deepcopy(settled)
    else:
        sim = settled_small_bed(n_side, layers, seed, settle_time, material)
    limit = sim.stable_dt()
    hdt = float(dt) if dt is not None else limit
    sim.dt = hdt
    w = watch_bed(sim, hold_steps)
    n = sim.particles.n
    tol = 1e-3 * max(1.0, n / 1000.0)
    half = len(w["step"]) // 2
    e0 = w["e_rot"][0]
    k0 = w["e_rot"][0] + w["e_trans"][0]
    kin = [a + b for a, b in zip(w["e_rot"], w["e_trans"])]
    what = f"resting bed{tag} ({n} spheres) at dt {hdt:.3g} s ({hdt / limit:.2f} x the accepted limit), {hold_steps} steps"
    return [
        _row(f"{what}: rotational energy gain, max over 2nd half (J)", 0.0, max(0.0, max(w["e_rot"][half:]) - e0),
             tol=tol, absolute=True),
        _row(f"{what}: kinetic energy gain, max over 2nd half (J)", 0.0, max(0.0, max(kin[half:]) - k0), tol=tol,
             absolute=True),
        _row(f"{what}: floor force / weight, end vs start", w["floor_ratio"][0], w["floor_ratio"][-1], tol=0.01),
        _row(f"{what}: mean height change (mm)", 0.0, 1e3 * w["dz"][-1], tol=0.05, absolute=True),
    ]


def resting_bench_bed(path: str | None = None, n: int = 5000, hold_steps: int = 6000, dt: float | None = None,
                      cache: str = ".cache/bench_dem") -> list[dict]:
    """:func:`resting_bed` on the benchmark's settled bed (``granrom bench dem``'s state of n
    spheres, settled at rest), held ``hold_steps`` steps at ``dt`` (None: the accepted limit)."""
    from granrom.core.dem import bench
    from granrom.core.dem.snapshot import load_state

    path = path or bench.settled_bed(n, cache)
    p, _, info = load_state(path)
    sim = Simulation(p, bench.MATERIAL, bench.box_walls(float(info["side"])), threads=1)
    # the state file has no contact history: rebuild it at rest at a small step first
    sim.dt = 0.5 * sim.dt
    settle(sim, 3.0)
    limit = sim.stable_dt()
    hdt = float(dt) if dt is not None else limit
    sim.dt = hdt
    w = watch_bed(sim, hold_steps)
    tol = 1e-3 * max(1.0, p.n / 1000.0)
    half = len(w["step"]) // 2
    kin = [a + b for a, b in zip(w["e_rot"], w["e_trans"])]
    what = f"bench bed ({p.n} spheres) at dt {hdt:.3g} s ({hdt / limit:.2f} x the accepted limit), {hold_steps} steps"
    return [
        _row(f"{what}: rotational energy gain, max over 2nd half (J)", 0.0,
             max(0.0, max(w["e_rot"][half:]) - w["e_rot"][0]), tol=tol, absolute=True),
        _row(f"{what}: kinetic energy gain, max over 2nd half (J)", 0.0, max(0.0, max(kin[half:]) - kin[0]), tol=tol,
             absolute=True),
        _row(f"{what}: floor force / weight, end vs start", w["floor_ratio"][0], w["floor_ratio"][-1], tol=0.01),
        _row(f"{what}: mean height change (mm)", 0.0, 1e3 * w["dz"][-1], tol=0.05, absolute=True),
    ]


def make_bed(n_side: int, layers: int, seed: int = 0, dmin: float = 0.1, dmax: float = 0.3, dt: float | None = None,
             threads: int | None = 1, material: Material | None = None) -> Simulation:
    """A box of five frictional walls with a loose lattice of spheres (diameters uniform dmin-dmax);
    ``dt`` None: the engine's automatic step."""
    rng = np.random.default_rng(seed)
    pitch = dmax * 1.1
    g = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side), np.arange(layers), indexing="ij"), -1)
    x = g.reshape(-1, 3) * pitch + 0.5 * pitch + rng.uniform(-0.02, 0.02, (g.size // 3, 3)) * pitch
    r = 0.5 * rng.uniform(dmin, dmax, len(x))
    mat = material or Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.5,
                               rolling_friction=0.2)
    L = n_side * pitch
    w = Walls()
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0), friction=0.5, rolling_friction=0.2)
    w.add("x0", (0, 0, 0), (0, 1, 0), (0, 0, 1), friction=0.5, rolling_friction=0.2)
    w.add("x1", (L, 0, 0), (0, 0, 1), (0, 1, 0), friction=0.5, rolling_friction=0.2)
    w.add("y0", (0, 0, 0), (0, 0, 1), (1, 0, 0), friction=0.5, rolling_friction=0.2)
    w.add("y1", (0, L, 0), (1, 0, 0), (0, 0, 1), friction=0.5, rolling_friction=0.2)
    p = Particles.from_arrays(x, r, mat.density)
    return Simulation(p, mat, w, dt=dt, threads=threads)


def rejected_step(dt: float = 2e-4) -> list[dict]:
    """The engine refuses ``dt`` (issue 19's 2e-4 s) for the benchmark bed's material at its
    smallest sphere (r 0.05 m): above the damped rotational limit, where a resting bed gains
    energy (:func:`resting_bed` at that step fails)."""
    from granrom.core.dem.timestep import UnstableTimeStepError

    p = Particles.from_arrays(np.array([[0.0, 0.0, 0.2]]), np.array([0.05]), 2500.0)
    try:
        Simulation(p, Material(), _floor(0.5, 0.2), dt=dt)
        refused = 0.0
    except UnstableTimeStepError:
        refused = 1.0
    return [_row(f"dt {dt:g} s refused for E 1e8, e 0.1, r 0.05 m (1 = refused)", 1.0, refused, tol=0.0,
                 absolute=True)]


SUITE = {
    "hertz": hertz_impacts,
    "restitution": restitution,
    "oblique": oblique,
    "sliding": sliding,
    "rolling": rolling,
    "momentum": momentum,
    "tunnelling": no_tunnelling,
    "settled": settled_bed,
    "resting": resting_bed,
    "rejected": rejected_step,
    "resting_bench": resting_bench_bed,
}


def run_all(names=None) -> list[dict]:
    rows = []
    for name, fn in SUITE.items():
        if names and name not in names:
            continue
        rows.extend(fn())
    return rows


def format_table(rows: list[dict]) -> str:
    w = max(len(r["name"]) for r in rows)
    out = [f"{'test':<{w}}  {'expected':>12}  {'measured':>12}  {'error':>9}  ok"]
    for r in rows:
        out.append(f"{r['name']:<{w}}  {r['expected']:>12.5g}  {r['measured']:>12.5g}  {r['rel_error']:>9.2e}  "
                   f"{'PASS' if r['passed'] else 'FAIL'}")
    return "\n".join(out)
