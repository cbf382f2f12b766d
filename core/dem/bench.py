"""`granrom bench dem`: particle-steps per second on a settled polydisperse bed (and LAMMPS).

The bed: diameters uniform 0.1-0.3 m, 2500 kg/m^3, E 1e8 Pa, nu 0.3, e 0.1, mu 0.5, rolling 0.2,
a box of five frictional walls, dt 2e-4 s. It is poured and settled once per N and cached as a
state file; every case (engine x threads) is then timed for K steps from that same state (one
warm-up run of 50 steps first, so JIT compilation and the first neighbour build are excluded),
followed by a shorter step-by-step run for the per-phase profile.
With ``vs_lammps`` the same state runs in LAMMPS GRANULAR (one MPI rank, one thread) in a
subprocess; the ratio is granrom(1 thread) / LAMMPS particle-steps/s. Each case records the
1-minute load average when it started (the machine may be shared: read the speeds with it).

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

from granrom.core.dem.simulation import Simulation
from granrom.core.dem.snapshot import load_state, save_state
from granrom.core.dem.state import Material, Walls

MATERIAL = Material(density=2500.0, youngs_modulus=1e8, poisson_ratio=0.3, restitution=0.1, friction=0.5,
                    rolling_friction=0.2)
DT = 2e-4


def box_side(n: int) -> float:
    """Side (m) of the square box for n spheres (about 12 loose lattice layers)."""
    return float(np.ceil(np.sqrt(n / 12.0))) * 0.33


def box_walls(side: float) -> Walls:
    w = Walls()
    kw = dict(friction=MATERIAL.friction, rolling_friction=MATERIAL.rolling_friction)
    w.add("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0), **kw)
    w.add("x0", (0, 0, 0), (0, 1, 0), (0, 0, 1), **kw)
    w.add("x1", (side, 0, 0), (0, 0, 1), (0, 1, 0), **kw)
    w.add("y0", (0, 0, 0), (0, 0, 1), (1, 0, 0), **kw)
    w.add("y1", (0, side, 0), (1, 0, 0), (0, 0, 1), **kw)
    return w


def settled_bed(n: int, cache: str, seed: int = 0, max_settle: float = 6.0, threads: int | None = None) -> str:
    """Path of the cached settled state of n spheres (poured and settled when missing)."""
    os.makedirs(cache, exist_ok=True)
    path = os.path.join(cache, f"bed_{n}_seed{seed}.h5")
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
        if np.linalg.norm(p.v[: p.n], axis=1).mean() < 1e-3:
            break
    save_state(sim, path, side=side, seed=seed)
    return path


def time_granrom(path: str, threads: int, steps: int, profile_steps: int | None = None) -> dict:
    """Time ``steps`` steps of the settled state as the engine runs them (whole steps between
    neighbour rebuilds inside one kernel call), then ``profile_steps`` (default min(steps, 500))
    more driven step by step from Python with the per-phase timers, for the profile fractions
    (``profile_fraction``, of that run's wall time; its speed is ``profiled_particle_steps_per_s``).
    ``neighbour_builds`` counts the builds during the timed steps.
    """
    p, _, info = load_state(path)
    sim = Simulation(p, MATERIAL, box_walls(float(info["side"])), dt=DT, threads=threads)
    sim.step(1)
    # rows in the engine's cell order from the start (it reorders every ``sort_every`` builds,
    # i.e. only every ~2000 steps in this bed; the state file keeps the order of the pour)
    p.permute(np.argsort(sim.nlist.cell_of, kind="stable"))
    sim.step(49)
    builds0 = sim.nlist.builds
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    c0 = time.process_time()
    sim.step(steps)
    el = time.perf_counter() - t0
    cpu = time.process_time() - c0
    builds = sim.nlist.builds - builds0
    cpp = sim.contacts_per_particle()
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
    return {"engine": "granrom", "n": p.n, "threads": threads, "steps": steps, "seconds": el, "cpu_seconds": cpu,
            "particle_steps_per_s": p.n * steps / el, "contacts_per_particle": cpp, "neighbour_builds": builds,
            "profile_fraction": prof, "profiled_particle_steps_per_s": p.n * ps / el1 if el1 > 0 else None,
            "load_average": load}


LAMMPS_INPUT = """\
units si
atom_style sphere
atom_modify map array
boundary f f f
newton off
comm_modify vel yes
read_data {data}
pair_style granular
pair_coeff * * hertz/material {E} {e} {nu} tangential mindlin NULL 1.0 {mu} rolling sds {kr} {gr} {mur} damping coeff_restitution
neighbor {skin} bin
neigh_modify delay 0 every 1 check yes
fix grav all gravity 9.81 vector 0 0 -1
fix int all nve/sphere
fix w1 all wall/gran granular hertz/material {E} {e} {nu} tangential mindlin NULL 1.0 {mu} rolling sds {kr} {gr} {mur} damping coeff_restitution zplane 0.0 NULL
fix w2 all wall/gran granular hertz/material {E} {e} {nu} tangential mindlin NULL 1.0 {mu} rolling sds {kr} {gr} {mur} damping coeff_restitution xplane 0.0 {L}
fix w3 all wall/gran granular hertz/material {E} {e} {nu} tangential mindlin NULL 1.0 {mu} rolling sds {kr} {gr} {mur} damping coeff_restitution yplane 0.0 {L}
timestep {dt}
thermo 0
run 50
run {steps}
"""


def _lammps_env() -> dict:
    env = dict(os.environ)
    lib = os.path.join(sys.prefix, "lib")
    env["LD_LIBRARY_PATH"] = lib + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    env["OMP_NUM_THREADS"] = "1"
    return env


_LAMMPS_RUNNER = """
import sys, time
from lammps import lammps
lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
lines = open(sys.argv[1]).read().splitlines()
for ln in lines[:-1]:
    lmp.command(ln)
t0 = time.perf_counter()
lmp.command(lines[-1])
print("SECONDS", time.perf_counter() - t0)
print("NATOMS", lmp.get_natoms())
"""


def time_lammps(path: str, steps: int) -> dict:
    """Run the settled state in LAMMPS GRANULAR (1 rank) and time ``steps`` steps."""
    p, _, info = load_state(path)
    n = p.n
    side = float(info["side"])
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "bed.data")
        lo = p.x[:n].min(0) - 1.0
        hi = p.x[:n].max(0) + 1.0
        lo = np.minimum(lo, [-0.5, -0.5, -0.5])
        hi = np.maximum(hi, [side + 0.5, side + 0.5, 1.0])
        with open(data, "w") as f:
            f.write(f"granrom settled bed\n\n{n} atoms\n1 atom types\n\n")
            f.write(f"{lo[0]} {hi[0]} xlo xhi\n{lo[1]} {hi[1]} ylo yhi\n{lo[2]} {hi[2]} zlo zhi\n\nAtoms # sphere\n\n")
            for i in range(n):
                f.write(f"{i + 1} 1 {2 * p.radius[i]:.17g} {MATERIAL.density:.17g} "
                        f"{p.x[i, 0]:.17g} {p.x[i, 1]:.17g} {p.x[i, 2]:.17g}\n")
            f.write("\nVelocities\n\n")
            for i in range(n):
                f.write(f"{i + 1} {p.v[i, 0]:.17g} {p.v[i, 1]:.17g} {p.v[i, 2]:.17g} "
                        f"{p.w[i, 0]:.17g} {p.w[i, 1]:.17g} {p.w[i, 2]:.17g}\n")
        # rolling stiffness ~ our k_r = k_t at a typical contact; damping from the same scale
        kr = 8.0 * MATERIAL.G / (2 * (2 - MATERIAL.poisson_ratio)) * np.sqrt(0.05 * 1e-4)
        inp = os.path.join(tmp, "in.bed")
        with open(inp, "w") as f:
            f.write(LAMMPS_INPUT.format(data=data, E=MATERIAL.youngs_modulus, e=MATERIAL.restitution,
                                        nu=MATERIAL.poisson_ratio, mu=MATERIAL.friction, kr=kr, gr=0.0,
                                        mur=MATERIAL.rolling_friction, skin=0.02, dt=DT, L=side, steps=steps))
        runner = os.path.join(tmp, "run.py")
        with open(runner, "w") as f:
            f.write(_LAMMPS_RUNNER)
        out = subprocess.run([sys.executable, runner, inp], capture_output=True, text=True, env=_lammps_env(),
                             timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"LAMMPS failed:\n{out.stderr[-3000:]}")
    secs = float([ln for ln in out.stdout.splitlines() if ln.startswith("SECONDS")][0].split()[1])
    return {"engine": "lammps", "n": n, "threads": 1, "steps": steps, "seconds": secs,
            "particle_steps_per_s": n * steps / secs, "contacts_per_particle": None, "load_average": load}


WAIT_POLICIES = ("active", "passive")


def time_granrom_isolated(path: str, threads: int, steps: int, wait_policy: str = "active") -> dict:
    """:func:`time_granrom` in a fresh process with exactly ``threads`` numba threads and
    ``OMP_WAIT_POLICY=wait_policy``; the result carries ``wait_policy``."""
    if wait_policy not in WAIT_POLICIES:
        raise ValueError(f"wait_policy must be one of {WAIT_POLICIES}, got {wait_policy!r}")
    env = dict(os.environ, NUMBA_NUM_THREADS=str(int(threads)), OMP_WAIT_POLICY=wait_policy.upper())
    with tempfile.TemporaryDirectory() as tmp:
        spec = os.path.join(tmp, "case.json")
        with open(spec, "w") as f:
            json.dump({"path": os.path.abspath(path), "threads": int(threads), "steps": int(steps)}, f)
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
        cache: str = ".cache/bench_dem", repeat: int = 1, wait_policy: str = "active") -> dict:
    """All cases; returns {"cases": [...], "ratio_vs_lammps_1thread": float|None}.

    ``repeat`` > 1 times every case that many times, the engines interleaved (granrom, LAMMPS,
    granrom, ...), and keeps the fastest run of each (the one least disturbed by other load on
    a shared machine; both engines get the same treatment); all rates are in ``repeats``.
    Every granrom case runs in its own process with ``wait_policy`` (see the module docstring)."""
    if steps < 1:
        raise ValueError("steps must be >= 1")
    if repeat < 1:
        raise ValueError("repeat must be >= 1")
    cases = []
    for n in ns:
        path = settled_bed(n, cache)
        runs: dict[tuple, list[dict]] = {}
        for _ in range(repeat):
            for th in threads:
                runs.setdefault(("granrom", th), []).append(time_granrom_isolated(path, th, steps, wait_policy))
            if vs_lammps:
                runs.setdefault(("lammps", 1), []).append(time_lammps(path, steps))
        cases.extend(_best(r) for r in runs.values())
    ratio = None
    if vs_lammps:
        ratios = []
        for n in ns:
            g = [c for c in cases if c["engine"] == "granrom" and c["n"] == n and c["threads"] == 1]
            lm = [c for c in cases if c["engine"] == "lammps" and c["n"] == n]
            if g and lm:
                ratios.append(g[0]["particle_steps_per_s"] / lm[0]["particle_steps_per_s"])
        ratio = float(min(ratios)) if ratios else None
    return {"cases": cases, "ratio_vs_lammps_1thread": ratio, "wait_policy": wait_policy}


def format_table(res: dict) -> str:
    out = [f"{'engine':<8} {'n':>7} {'threads':>7} {'Mpart-steps/s':>14} {'contacts/part':>14} {'load':>5}  profile"]
    for c in res["cases"]:
        cpp = "-" if c["contacts_per_particle"] is None else f"{c['contacts_per_particle']:.2f}"
        prof = " ".join(f"{k}={v:.0%}" for k, v in c.get("profile_fraction", {}).items())
        load = c.get("load_average")
        load = "-" if load is None else f"{load:.1f}"
        out.append(f"{c['engine']:<8} {c['n']:>7} {c['threads']:>7} {c['particle_steps_per_s'] / 1e6:>14.2f} "
                   f"{cpp:>14} {load:>5}  {prof}")
    if res.get("ratio_vs_lammps_1thread") is not None:
        out.append(f"ratio granrom(1 thread) / LAMMPS: {res['ratio_vs_lammps_1thread']:.2f}")
    return "\n".join(out)


def _main(spec_path: str) -> None:
    """Run one case described by the JSON file ``spec_path`` and write the result over it."""
    with open(spec_path) as f:
        spec = json.load(f)
    res = time_granrom(spec["path"], spec["threads"], spec["steps"])
    with open(spec_path, "w") as f:
        json.dump(res, f)


if __name__ == "__main__":
    _main(sys.argv[1])
