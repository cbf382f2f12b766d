"""``granrom bench cg``: time coarse-graining on the pile and blade grids (one core).

Prints a table and, with ``--json FILE``, writes
``{"cases": [{"n_particles", "grid", "method", "ms_per_call", ...}], "meta": {...}}``.

Particles are placed uniformly in the grid's box enlarged by 10 % per side (so some boxes
cross the faces and some particles fall outside, as in a running simulation) with random
velocities; pile radii are uniform in [0.05, 0.15] m, blade radii 0.05 m (10 cm particles).
Methods: ``heaviside`` is the default call (density, momentum, velocity, temperature,
occupancy); ``heaviside-noT`` skips the temperature; ``heaviside+stress`` adds the exact second
pass for the kinetic stress; ``gaussian`` uses R = shortest voxel side with the 3R cut-off.
Each case is warmed up (numba compiles/loads its cache) and then timed ``--repeats`` times
through a preallocated workspace (``coarse_grain(..., out=ws)``, the online path); the
median is reported. The kernels are serial, so this is one core.
"""
from __future__ import annotations

import argparse

from granrom.core.cli import CommandTree

TARGET_MS = 5.0  # issue 3: Heaviside, 1e5 particles, pile grid, one core


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int, default=100_000, help="number of particles (default 1e5)")
    p.add_argument("--repeats", type=int, default=20, help="timed calls per case (median)")
    p.add_argument("--gaussian-repeats", type=int, default=3, help="timed calls per Gaussian case")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")


def _grids():
    """The paper's grids (the scene specs at scale 1) and the particle radius range on each, m."""
    from granrom.core.scene.spec import load_scene_spec

    pile, blade = load_scene_spec("pile").grid(), load_scene_spec("blade").grid()
    return {"pile 40x3x25": (pile, (0.05, 0.15)), "blade 8x5x8": (blade, (0.05, 0.05))}


def run_bench(n: int, repeats: int, gaussian_repeats: int, seed: int = 0) -> list[dict]:
    """Time every case; returns the list of case dicts."""
    import time

    import numpy as np

    from granrom.core.cg.fields import CGFields, coarse_grain, default_R

    if n < 1 or repeats < 1 or gaussian_repeats < 1:
        raise ValueError("--n, --repeats and --gaussian-repeats must be >= 1")
    rng = np.random.default_rng(seed)
    cases = []
    for name, (grid, (rmin, rmax)) in _grids().items():
        o = grid.world_origin(np.zeros(3))
        ext = np.asarray(grid.extent)
        x = o - 0.1 * ext + rng.uniform(0, 1, (n, 3)) * 1.2 * ext
        v = rng.normal(0, 0.5, (n, 3))
        r = rng.uniform(rmin, rmax, n)
        m = 2500.0 * 4.0 / 3.0 * np.pi * r ** 3
        variants = [
            ("heaviside", dict(method="heaviside"), repeats),  # default call: fields + T
            ("heaviside-noT", dict(method="heaviside", temperature=False), repeats),
            ("heaviside+stress", dict(method="heaviside", stress=True), repeats),
            ("gaussian", dict(method="gaussian"), gaussian_repeats),
        ]
        for label, kw, reps in variants:
            ws = CGFields.empty(grid, stress=kw.get("stress", False))
            coarse_grain(x, v, m, r, grid, origin=o, out=ws, **kw)  # warm-up / compile
            times = []
            for _ in range(reps):
                t0 = time.perf_counter()
                coarse_grain(x, v, m, r, grid, origin=o, out=ws, **kw)
                times.append(time.perf_counter() - t0)
            case = {"n_particles": n, "grid": name, "method": label,
                    "ms_per_call": 1e3 * float(np.median(times)),
                    "ms_min": 1e3 * float(np.min(times)), "repeats": reps,
                    "mass_inside_fraction": float(ws.total_mass(grid) / m.sum())}
            if kw["method"] == "gaussian":
                case["R_m"] = default_R(grid)
            cases.append(case)
    return cases


def _handler(args: argparse.Namespace) -> int:
    import json
    import platform

    import numba

    from granrom.core import __version__

    import os

    load0 = os.getloadavg()[0]
    cases = run_bench(args.n, args.repeats, args.gaussian_repeats, args.seed)
    load1 = os.getloadavg()[0]
    print(f"{'grid':<14} {'method':<22} {'n':>8} {'ms/call':>9} {'min':>8}")
    for c in cases:
        print(f"{c['grid']:<14} {c['method']:<22} {c['n_particles']:>8} "
              f"{c['ms_per_call']:>9.3f} {c['ms_min']:>8.3f}")
    pile = next(c for c in cases if c["grid"].startswith("pile") and c["method"] == "heaviside")
    ok = pile["ms_per_call"] < TARGET_MS
    print(f"target: Heaviside, pile grid, {args.n} particles < {TARGET_MS} ms per call: "
          f"median {pile['ms_per_call']:.3f} ms (min {pile['ms_min']:.3f}) -> {'met' if ok else 'NOT met'}")
    ncpu = os.cpu_count() or 1
    if max(load0, load1) > 0.75 * ncpu:
        print(f"note: load average {load0:.1f} -> {load1:.1f} on {ncpu} cores: the machine is busy, "
              "medians are inflated; 'min' is the least-disturbed call")
    if args.json:
        meta = {"granrom_version": __version__, "numba": numba.__version__,
                "python": platform.python_version(), "machine": platform.machine(),
                "threads": 1, "target_ms": TARGET_MS, "target_met": ok,
                "loadavg_before": load0, "loadavg_after": load1, "cpu_count": os.cpu_count()}
        with open(args.json, "w") as fh:
            json.dump({"cases": cases, "meta": meta}, fh, indent=2)
        print(f"wrote {args.json}")
    return 0


def register(tree: CommandTree) -> None:
    tree.add("bench", "cg", help="time Heaviside/Gaussian coarse-graining on the pile and blade grids",
             configure=_configure, handler=_handler)
