"""`granrom bench dem`: particle-steps per second of granrom and LAMMPS on the same scene.

Two cases from one settled polydisperse bed (diameters uniform 0.1-0.3 m, 2500 kg/m^3, E 1e8 Pa,
nu 0.3, e 0.1, mu 0.5, rolling 0.2, a box of five frictional walls):

- ``settled``: the bed at rest in its box.
- ``collapse``: the same state with the wall at x = L removed at t = 0: the column collapses and
  flows out over the open floor (a flowing scene: neighbour lists rebuilt every few steps).

Same physics in both engines: the material uses the LAMMPS conventions (``restitution_model
"lammps"`` = ``damping coeff_restitution``, ``rolling_model "sds"`` with the absolute stiffness and
damping written in the result, ``limit_damping``), and every ``pair_style granular`` /
``fix wall/gran`` keyword is written in the JSON (``lammps_keywords``). The step is granrom's
automatic step for that material (the largest it accepts is ``stable_dt``); LAMMPS runs the same
step. The bed is poured and settled once per N at that step until it is at rest (every speed
below 1e-3 m/s) and cached as a state file (contact history is not stored: each timed run first
re-runs ``rest_steps`` steps to rebuild it, untimed, in both engines). Each case (engine x
threads x case) is then timed for K steps from that state after a warm-up, followed (granrom) by
a shorter step-by-step run for the per-phase profile. Both engines report CPU time, contacts per
particle, neighbour builds and the time share of the neighbour builds (granrom: its timer;
LAMMPS: the ``Neigh`` row of its timing breakdown). Each case records the 1-minute load average
when it started (the machine may be shared: read the speeds with it).

Each granrom case runs in its own process (``python -m granrom.core.dem.bench CASE.json``) with
``NUMBA_NUM_THREADS`` set to the case's thread count, so no idle worker thread exists, and with
the OpenMP wait policy of ``wait_policy``. The default for the benchmark is ``ACTIVE``: the
benchmark times a batch job on dedicated cores, where waiting threads may spin between the three
parallel regions of a step. granrom's own default (``granrom.core.jitflags``) stays ``PASSIVE``,
which is what a shared machine and the service need; both can be measured (``--wait-policy``).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from granrom.core.dem.contact_law import lammps_damping_constant
from granrom.core.dem.simulation import SKIN_STEPS, Simulation
from granrom.core.dem.snapshot import load_state, save_state
from granrom.core.dem.state import Material, Walls

_BASE = Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.5,
                 rolling_friction=0.2)


def _typical_rolling() -> tuple[float, float]:
    """SDS rolling stiffness (N/m) and damping (N s/m) of the bench: granrom's relative law
    (k_r = k_t, gamma_r = gamma_t) evaluated at a typical contact, two 0.2 m spheres (R* 0.05 m,
    m* = m/2) at an overlap of 1e-4 m."""
    m = _BASE
    nu = m.poisson_ratio
    e_star = m.youngs_modulus / (2 * (1 - nu * nu))
    g_star = m.G / (2 * (2 - nu))
    a = np.sqrt(0.05 * 1e-4)
    m_eff = 0.5 * m.density * 4.0 / 3.0 * np.pi * 0.1**3
    gamma = lammps_damping_constant(m.restitution) * np.sqrt(4.0 / 3.0 * e_star) * np.sqrt(m_eff * a)
    return float(8.0 * g_star * a), float(gamma)


KR, GR = _typical_rolling()
MATERIAL = Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.5,
                    rolling_friction=0.2, restitution_model="lammps", rolling_model="sds", rolling_stiffness=KR,
                    rolling_damping=GR, limit_damping=True)
R_MIN = 0.05
CASES = ("settled", "collapse", "flowing")
FLOW_LEAD = 3500
"""Untimed collapse steps before the ``flowing`` case is timed (0.5 s at the bench step: the
column is then spreading over the open floor; ``collapse`` times its first 0.3 s)."""
SKIN = 0.02
"""Verlet skin of both engines, m (granrom's default 0.4 r_min; ``--skin`` changes both)."""


def bench_dt() -> float:
    """The step of the benchmark, s: granrom's automatic step for MATERIAL at r 0.05 m."""
    from granrom.core.dem.state import Particles

    return Simulation(Particles.empty(1), MATERIAL, min_radius=R_MIN).dt


DT = bench_dt()


def lammps_keywords(skin: float = SKIN) -> dict:
    """The LAMMPS settings of the benchmark (same physics as granrom with MATERIAL)."""
    m = MATERIAL
    model = (f"hertz/material {m.youngs_modulus:.17g} {m.restitution:.17g} {m.poisson_ratio:.17g} "
             f"tangential mindlin NULL {m.tangential_damping:.17g} {m.friction:.17g} "
             f"rolling sds {KR:.17g} {GR:.17g} {m.rolling_friction:.17g} damping coeff_restitution limit_damping")
    return {"pair_style": "granular", "pair_coeff": f"* * {model}", "wall_gran": f"granular {model}",
            "neighbor": f"{skin:.17g} bin", "neigh_modify": "delay 0 every 1 check yes", "newton": "off",
            "comm_modify": "vel yes", "fix_integrate": "nve/sphere", "timestep": DT, "units": "si"}


def box_side(n: int) -> float:
    """Side (m) of the square box for n spheres (about 12 loose lattice layers)."""
    return float(np.ceil(np.sqrt(n / 12.0))) * 0.33


def box_walls(side: float, case: str = "settled") -> Walls:
    """The box of the bed: floor, x0, x1 (not in the ``collapse`` case), y0, y1."""
    if case not in CASES:
        raise ValueError(f"case must be one of {CASES}, got {case!r}")
    w = Walls()
    kw = dict(friction=MATERIAL.friction, rolling_friction=MATERIAL.rolling_friction)
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0), **kw)
    w.add("x0", (0, 0, 0), (0, 1, 0), (0, 0, 1), **kw)
    if case == "settled":  # collapse and flowing: no x1 wall
        w.add("x1", (side, 0, 0), (0, 0, 1), (0, 1, 0), **kw)
    w.add("y0", (0, 0, 0), (0, 0, 1), (1, 0, 0), **kw)
    w.add("y1", (0, side, 0), (1, 0, 0), (0, 0, 1), **kw)
    return w


def settled_bed(n: int, cache: str, seed: int = 0, max_settle: float = 12.0, threads: int | None = None,
                v_rest: float = 1e-3) -> str:
    """Path of the cached settled state of n spheres (poured and settled when missing): poured
    at the bench step and run until every sphere moves slower than ``v_rest`` (m/s; the largest
    speed, not the mean), at most ``max_settle`` s (the state records ``v_max`` and ``w_max``)."""
    os.makedirs(cache, exist_ok=True)
    path = os.path.join(cache, f"bed_{n}_seed{seed}_v2.h5")
    if os.path.exists(path):
        return path
    from granrom.core.dem.state import Particles

    rng = np.random.default_rng(seed)
    side = box_side(n)
    k = int(round(side / 0.33))
    layers = int(np.ceil(n / (k * k)))
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k), np.arange(layers), indexing="ij"), -1).reshape(-1, 3)[:n]
    x = (g + 0.5) * 0.33 + rng.uniform(-0.01, 0.01, g.shape)
    r = 0.5 * rng.uniform(0.1, 0.3, n)
    p = Particles.from_arrays(x, r, MATERIAL.density)
    sim = Simulation(p, MATERIAL, box_walls(side), dt=DT, threads=threads)
    print(f"pouring and settling a bed of {n} spheres (cached in {path}) ...", file=sys.stderr, flush=True)
    while sim.t < max_settle:
        sim.run(0.25)
        if np.linalg.norm(p.v[: p.n], axis=1).max() < v_rest:
            break
    v_max = float(np.linalg.norm(p.v[: p.n], axis=1).max())
    w_max = float(np.abs(p.w[: p.n]).max())
    if v_max >= v_rest:
        print(f"warning: bed of {n} not at rest after {max_settle} s (v_max {v_max:.3g} m/s)", file=sys.stderr)
    save_state(sim, path, side=side, seed=seed, v_max=v_max, w_max=w_max, settle_time=sim.t)
    return path


REST_STEPS = 200
"""Untimed steps after loading a state (both engines): the contact history, which state files do
not store, builds up again."""


def time_granrom(path: str, threads: int, steps: int, profile_steps: int | None = None, case: str = "settled",
                 skin: float = SKIN, skin_steps: int | None = SKIN_STEPS) -> dict:
    """Time ``steps`` steps of the state (``case`` "settled" or "collapse") as the engine runs
    them (whole steps between neighbour rebuilds inside one kernel call), after ``REST_STEPS``
    untimed ones, then ``profile_steps`` (default min(steps, 500)) more driven step by step from
    Python with the per-phase timers, for the profile fractions (``profile_fraction``, of that
    run's wall time; its speed is ``profiled_particle_steps_per_s``). ``neighbour_builds`` and
    ``neighbour_share`` (time share of the builds) are those of the timed steps. ``skin_steps``:
    granrom's speed-scaled skins (:class:`~granrom.core.dem.simulation.Simulation`, default its
    default; None: one skin, as LAMMPS).
    """
    p, _, info = load_state(path)
    sim = Simulation(p, MATERIAL, box_walls(float(info["side"]), case), dt=DT, threads=threads, skin=skin,
                     skin_steps=skin_steps)
    sim.step(1)
    # rows in the engine's cell order from the start (it reorders every ``sort_every`` builds;
    # the state file keeps the order of the pour)
    p.permute(np.argsort(sim.nlist.cell_of, kind="stable"))
    sim.step(REST_STEPS - 1 + (FLOW_LEAD if case == "flowing" else 0))
    builds0 = sim.nlist.builds
    nb0 = sim.timers["neighbours"]
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    c0 = time.process_time()
    sim.step(steps)
    el = time.perf_counter() - t0
    cpu = time.process_time() - c0
    builds = sim.nlist.builds - builds0
    nshare = (sim.timers["neighbours"] - nb0) / el
    cpp = sim.contacts_per_particle()
    pairs, walls = sim.n_contacts
    # per-phase profile: the same kernels driven one step at a time from Python
    ps = int(profile_steps) if profile_steps is not None else min(steps, 500)
    sim.fused_steps = False
    sim.step(10)
    for k in sim.timers:
        sim.timers[k] = 0.0
    t1 = time.perf_counter()
    sim.step(ps)
    el1 = time.perf_counter() - t1
    prof = {k: round(v / el1, 3) for k, v in sim.timers.items() if k != "fused_steps"}
    prof["python_overhead"] = round(max(0.0, 1.0 - sum(prof.values())), 3)
    return {"engine": "granrom", "case": case, "n": p.n, "threads": threads, "steps": steps, "dt": DT, "skin": skin,
            "skin_steps": skin_steps, "seconds": el, "cpu_seconds": cpu, "particle_steps_per_s": p.n * steps / el,
            "simulated_s_per_s": steps * DT / el, "contacts_per_particle": cpp,
            "pair_contacts_per_particle": 2.0 * pairs / p.n, "neighbour_builds": builds,
            "neighbour_share": nshare, "profile_fraction": prof,
            "profiled_particle_steps_per_s": p.n * ps / el1 if el1 > 0 else None, "load_average": load}


LAMMPS_INPUT = """\
units si
atom_style sphere
atom_modify map array
boundary f f f
newton off
comm_modify vel yes
read_data {data}
pair_style granular
pair_coeff {pair_coeff}
neighbor {neighbor}
neigh_modify {neigh_modify}
fix grav all gravity 9.81 vector 0 0 -1
fix int all nve/sphere
fix w1 all wall/gran {wall} zplane 0.0 NULL
fix w2 all wall/gran {wall} xplane {xplane}
fix w3 all wall/gran {wall} yplane 0.0 {L}
compute cn all contact/atom
timestep {dt}
thermo 0
run {rest}
run {steps}
"""


def _lammps_env() -> dict:
    env = dict(os.environ)
    lib = os.path.join(sys.prefix, "lib")
    env["LD_LIBRARY_PATH"] = lib + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    env["OMP_NUM_THREADS"] = "1"
    return env


_LAMMPS_RUNNER = r"""
import re, sys, time
from lammps import lammps, LMP_STYLE_ATOM, LMP_TYPE_VECTOR
screen = sys.argv[2]
lmp = lammps(cmdargs=["-log", "none", "-screen", screen, "-nocite"])
lines = open(sys.argv[1]).read().splitlines()
for ln in lines[:-1]:
    lmp.command(ln)
t0 = time.perf_counter()
c0 = time.process_time()
lmp.command(lines[-1])
print("SECONDS", time.perf_counter() - t0)
print("CPU", time.process_time() - c0)
print("NATOMS", lmp.get_natoms())
cn = lmp.numpy.extract_compute("cn", LMP_STYLE_ATOM, LMP_TYPE_VECTOR)
print("CONTACTS", float(cn.mean()))
lmp.close()
txt = open(screen).read().split("Loop time")[-1]
m = re.search(r"^Neigh\s*\|.*\|\s*([0-9.]+)\s*$", txt, re.M)
print("NEIGH_SHARE", float(m.group(1)) / 100.0 if m else -1.0)
m = re.search(r"Neighbor list builds = (\d+)", txt)
print("BUILDS", int(m.group(1)) if m else -1)
"""


def _write_data(path: str, p, side: float) -> None:
    n = p.n
    lo = p.x[:n].min(0) - 1.0
    hi = p.x[:n].max(0) + 1.0
    lo = np.minimum(lo, [-0.5, -0.5, -0.5])
    hi = np.maximum(hi, [3 * side + 0.5, side + 0.5, 1.0])  # room for the collapse to flow out
    with open(path, "w") as f:
        f.write(f"granrom settled bed\n\n{n} atoms\n1 atom types\n\n")
        f.write(f"{lo[0]} {hi[0]} xlo xhi\n{lo[1]} {hi[1]} ylo yhi\n{lo[2]} {hi[2]} zlo zhi\n\nAtoms # sphere\n\n")
        for i in range(n):
            f.write(f"{i + 1} 1 {2 * p.radius[i]:.17g} {MATERIAL.density:.17g} "
                    f"{p.x[i, 0]:.17g} {p.x[i, 1]:.17g} {p.x[i, 2]:.17g}\n")
        f.write("\nVelocities\n\n")
        for i in range(n):
            f.write(f"{i + 1} {p.v[i, 0]:.17g} {p.v[i, 1]:.17g} {p.v[i, 2]:.17g} "
                    f"{p.w[i, 0]:.17g} {p.w[i, 1]:.17g} {p.w[i, 2]:.17g}\n")


def lammps_input(data: str, side: float, steps: int, case: str = "settled", skin: float = SKIN,
                 rest: int = REST_STEPS) -> str:
    """The LAMMPS input of a case (the keywords of :func:`lammps_keywords`)."""
    kw = lammps_keywords(skin)
    return LAMMPS_INPUT.format(data=data, pair_coeff=kw["pair_coeff"], neighbor=kw["neighbor"],
                               neigh_modify=kw["neigh_modify"], wall=kw["wall_gran"],
                               xplane=f"0.0 {side}" if case == "settled" else "0.0 NULL", L=side, dt=DT,
                               rest=rest + (FLOW_LEAD if case == "flowing" else 0), steps=steps)


def time_lammps(path: str, steps: int, case: str = "settled", skin: float = SKIN) -> dict:
    """Run the state in LAMMPS GRANULAR (1 rank) and time ``steps`` steps after ``REST_STEPS``."""
    p, _, info = load_state(path)
    n = p.n
    side = float(info["side"])
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "bed.data")
        _write_data(data, p, side)
        inp = os.path.join(tmp, "in.bed")
        with open(inp, "w") as f:
            f.write(lammps_input(data, side, steps, case, skin))
        runner = os.path.join(tmp, "run.py")
        with open(runner, "w") as f:
            f.write(_LAMMPS_RUNNER)
        out = subprocess.run([sys.executable, runner, inp, os.path.join(tmp, "screen.txt")], capture_output=True,
                             text=True, env=_lammps_env(), timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"LAMMPS failed:\n{out.stderr[-3000:]}")
    vals = {ln.split()[0]: float(ln.split()[1]) for ln in out.stdout.splitlines() if len(ln.split()) == 2}
    secs = vals["SECONDS"]
    return {"engine": "lammps", "case": case, "n": n, "threads": 1, "steps": steps, "dt": DT, "skin": skin,
            "seconds": secs, "cpu_seconds": vals["CPU"], "particle_steps_per_s": n * steps / secs,
            "simulated_s_per_s": steps * DT / secs, "contacts_per_particle": None,
            "pair_contacts_per_particle": vals["CONTACTS"], "neighbour_builds": int(vals["BUILDS"]),
            "neighbour_share": vals["NEIGH_SHARE"], "load_average": load}


WAIT_POLICIES = ("active", "passive")


def time_granrom_isolated(path: str, threads: int, steps: int, wait_policy: str = "active", case: str = "settled",
                          skin: float = SKIN, skin_steps: int | None = SKIN_STEPS) -> dict:
    """:func:`time_granrom` in a fresh process with exactly ``threads`` numba threads and
    ``OMP_WAIT_POLICY=wait_policy``; the result carries ``wait_policy``."""
    if wait_policy not in WAIT_POLICIES:
        raise ValueError(f"wait_policy must be one of {WAIT_POLICIES}, got {wait_policy!r}")
    env = dict(os.environ, NUMBA_NUM_THREADS=str(int(threads)), OMP_WAIT_POLICY=wait_policy.upper())
    with tempfile.TemporaryDirectory() as tmp:
        spec = os.path.join(tmp, "case.json")
        with open(spec, "w") as f:
            json.dump({"path": os.path.abspath(path), "threads": int(threads), "steps": int(steps), "case": case,
                       "skin": float(skin), "skin_steps": skin_steps}, f)
        out = subprocess.run([sys.executable, "-m", "granrom.core.dem.bench", spec], capture_output=True,
                             text=True, env=env, timeout=3600)
        if out.returncode != 0:
            raise RuntimeError(f"granrom bench case failed (threads={threads}):\n{out.stderr[-3000:]}")
        with open(spec) as f:
            res = json.load(f)
    res["wait_policy"] = wait_policy
    return res


def _best(runs: list[dict]) -> dict:
    """The fastest of repeated runs of one case, with every run's rate in ``repeats``."""
    best = dict(max(runs, key=lambda c: c["particle_steps_per_s"]))
    if len(runs) > 1:
        best["repeats"] = [c["particle_steps_per_s"] for c in runs]
    return best


def run(ns: list[int], threads: list[int], steps: int, vs_lammps: bool = False,
        cache: str = ".cache/bench_dem", repeat: int = 1, wait_policy: str = "active",
        cases: tuple[str, ...] = CASES, skin: float = SKIN, skin_steps: int | None = SKIN_STEPS) -> dict:
    """All cases; returns {"cases": [...], "ratio_vs_lammps_1thread": {case: float}|None, ...}.

    ``repeat`` > 1 times every case that many times, the engines interleaved (granrom, LAMMPS,
    granrom, ...), and keeps the fastest run of each (the one least disturbed by other load on
    a shared machine; both engines get the same treatment); all rates are in ``repeats``.
    Every granrom case runs in its own process with ``wait_policy`` (see the module docstring).
    Both engines run the same step (``dt``, granrom's automatic step for the material), so the
    ratio per simulated second equals the ratio per step. ``skin_steps``: granrom's speed-scaled
    skins (LAMMPS keeps ``skin`` for every atom: it has no per-atom skin)."""
    if steps < 1:
        raise ValueError("steps must be >= 1")
    if repeat < 1:
        raise ValueError("repeat must be >= 1")
    for c in cases:
        if c not in CASES:
            raise ValueError(f"case must be one of {CASES}, got {c!r}")
    out = []
    beds = {}
    for n in ns:
        path = settled_bed(n, cache)
        p, _, info = load_state(path)
        beds[n] = {"v_max": info.get("v_max"), "w_max": info.get("w_max"), "settle_time": info.get("settle_time")}
        for case in cases:
            runs: dict[tuple, list[dict]] = {}
            for _ in range(repeat):
                for th in threads:
                    runs.setdefault(("granrom", th), []).append(
                        time_granrom_isolated(path, th, steps, wait_policy, case, skin, skin_steps))
                if vs_lammps:
                    runs.setdefault(("lammps", 1), []).append(time_lammps(path, steps, case, skin))
            out.extend(_best(r) for r in runs.values())
    ratio = _ratios(out) if vs_lammps else None
    return {"cases": out, "ratio_vs_lammps_1thread": ratio, "ratio_vs_lammps": _ratio_table(out) if vs_lammps else None,
            "ratio_vs_lammps_cpu_1thread": _cpu_ratio_table(out) if vs_lammps else None,
            "wait_policy": wait_policy, "skin_steps": skin_steps, "dt": DT, "stable_dt": _stable(), "material": _material_dict(),
            "lammps_keywords": lammps_keywords(skin), "beds": beds}


def _ratio_table(cases: list[dict]) -> dict:
    """{case: {n: {threads: granrom / LAMMPS(1 core)}}} of particle-steps/s (= per simulated
    second: both engines run the same step)."""
    tab: dict = {}
    for g in cases:
        if g["engine"] != "granrom":
            continue
        lm = [c for c in cases if c["engine"] == "lammps" and c["n"] == g["n"] and c["case"] == g["case"]]
        if lm:
            tab.setdefault(g["case"], {}).setdefault(str(g["n"]), {})[str(g["threads"])] = (
                g["particle_steps_per_s"] / lm[0]["particle_steps_per_s"])
    return tab


def _cpu_ratio_table(cases: list[dict]) -> dict:
    """{case: {n: LAMMPS CPU time / granrom(1 thread) CPU time}} per particle-step: the ratio
    that a shared machine disturbs least (a run that waits for a core loses wall time, not CPU
    time)."""
    tab: dict = {}
    for g in cases:
        if g["engine"] != "granrom" or g["threads"] != 1:
            continue
        lm = [c for c in cases if c["engine"] == "lammps" and c["n"] == g["n"] and c["case"] == g["case"]]
        if lm and g.get("cpu_seconds"):
            tab.setdefault(g["case"], {})[str(g["n"])] = (
                (lm[0]["cpu_seconds"] / lm[0]["steps"]) / (g["cpu_seconds"] / g["steps"]))
    return tab


def _ratios(cases: list[dict]) -> dict:
    """{case: smallest granrom(1 thread) / LAMMPS ratio over n}."""
    tab = _ratio_table(cases)
    return {case: (min(v["1"] for v in tab[case].values() if "1" in v) if case in tab else None)
            for case in sorted({c["case"] for c in cases})}


def merge(parts: list[dict]) -> dict:
    """One result from runs of :func:`run` (e.g. one per quiet window on a shared machine): per
    (engine, case, n, threads) the fastest run of all parts (every run's rate in ``repeats``),
    ratios recomputed, beds joined; the other fields must agree (dt, material, keywords) and are
    taken from the first part."""
    if not parts:
        raise ValueError("nothing to merge")
    for q in parts[1:]:
        for k in ("dt", "material", "lammps_keywords"):
            if q.get(k) != parts[0].get(k):
                raise ValueError(f"parts differ in {k!r}")
    res = dict(parts[0])
    groups: dict[tuple, list[dict]] = {}
    for q in parts:
        for c in q["cases"]:
            groups.setdefault((c["engine"], c["case"], c["n"], c["threads"]), []).append(c)
    res["cases"] = []
    for runs in groups.values():
        best = dict(max(runs, key=lambda c: c["particle_steps_per_s"]))
        rates = [r for c in runs for r in c.get("repeats", [c["particle_steps_per_s"]])]
        if len(rates) > 1:
            best["repeats"] = rates
        res["cases"].append(best)
    res["beds"] = {k: v for q in parts for k, v in q.get("beds", {}).items()}
    res["wait_policy"] = sorted({q.get("wait_policy") for q in parts})[0] if len(
        {q.get("wait_policy") for q in parts}) == 1 else [q.get("wait_policy") for q in parts]
    res["ratio_vs_lammps_1thread"] = _ratios(res["cases"])
    res["ratio_vs_lammps"] = _ratio_table(res["cases"])
    res["ratio_vs_lammps_cpu_1thread"] = _cpu_ratio_table(res["cases"])
    return res


def _stable() -> float:
    from granrom.core.dem.state import Particles

    return Simulation(Particles.empty(1), MATERIAL, min_radius=R_MIN).stable_dt()


def _material_dict() -> dict:
    from dataclasses import asdict

    return asdict(MATERIAL)


def format_table(res: dict) -> str:
    out = [f"dt {res.get('dt', DT):.4g} s (granrom's automatic step; stable limit {res.get('stable_dt', 0):.4g} s), "
           f"same step in both engines",
           f"{'engine':<8} {'case':<9} {'n':>6} {'th':>3} {'Mpart-st/s':>10} {'sim s/s':>8} {'cpu s':>7} "
           f"{'pair c/p':>8} {'builds':>6} {'neigh':>6} {'load':>5}  profile"]
    for c in res["cases"]:
        prof = " ".join(f"{k}={v:.0%}" for k, v in c.get("profile_fraction", {}).items())
        load = c.get("load_average")
        load = "-" if load is None else f"{load:.1f}"
        out.append(f"{c['engine']:<8} {c.get('case', 'settled'):<9} {c['n']:>6} {c['threads']:>3} "
                   f"{c['particle_steps_per_s'] / 1e6:>10.2f} {c.get('simulated_s_per_s', 0):>8.3f} "
                   f"{c.get('cpu_seconds', 0):>7.2f} {c.get('pair_contacts_per_particle', 0):>8.2f} "
                   f"{c.get('neighbour_builds', -1):>6} {c.get('neighbour_share', 0):>6.1%} {load:>5}  {prof}")
    r = res.get("ratio_vs_lammps_1thread")
    if r:
        out.append("ratio granrom(1 thread) / LAMMPS: " + ", ".join(f"{k} {v:.2f}" for k, v in r.items() if v))
    return "\n".join(out)


def _main(spec_path: str) -> None:
    """Run one case described by the JSON file ``spec_path`` and write the result over it."""
    with open(spec_path) as f:
        spec = json.load(f)
    res = time_granrom(spec["path"], spec["threads"], spec["steps"], case=spec.get("case", "settled"),
                       skin=spec.get("skin", SKIN), skin_steps=spec.get("skin_steps", SKIN_STEPS))
    with open(spec_path, "w") as f:
        json.dump(res, f)


if __name__ == "__main__":
    _main(sys.argv[1])
