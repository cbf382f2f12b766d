"""A short side-by-side with the pip ``lammps`` package (issue 19.3): the same pour of 150 spheres
into the benchmark's box, the same contact model (docs/lammps.md), 0.5 s; the centre-of-mass
height and the kinetic energy agree within the engines' run-to-run scatter (granrom runs from
initial states perturbed by 1e-9 m). Skipped when lammps is not importable."""
import ctypes
import os
import subprocess
import sys
import tempfile

import numpy as np
import pytest

from granrom.core.dem import bench
from granrom.core.dem.simulation import Simulation
from granrom.core.dem.snapshot import load_state, save_state
from granrom.core.dem.state import Particles


def _lammps_available() -> bool:
    try:
        lib = os.path.join(sys.prefix, "lib", "libmpi.so.12")
        if os.path.exists(lib):
            ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)
        import lammps  # noqa: F401

        return True
    except Exception:  # pragma: no cover - depends on the environment
        return False


pytestmark = pytest.mark.skipif(not _lammps_available(), reason="pip lammps (+ mpich) not installed")

N = 150
STEPS = 3500  # 0.5 s at the bench step (1.42e-4 s)

_RUNNER = r"""
import sys
import numpy as np
from lammps import lammps
lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
for ln in open(sys.argv[1]).read().splitlines():
    lmp.command(ln)
x = lmp.numpy.extract_atom("x")
v = lmp.numpy.extract_atom("v")
w = lmp.numpy.extract_atom("omega")
m = lmp.numpy.extract_atom("rmass")
r = lmp.numpy.extract_atom("radius")
ke = 0.5 * (m * (v * v).sum(1)).sum() + 0.5 * (0.4 * m * r * r * (w * w).sum(1)).sum()
print("COMZ", (m * x[:, 2]).sum() / m.sum())
print("KE", ke)
lmp.close()
"""


def _pour_state(path: str) -> float:
    rng = np.random.default_rng(4)
    side = bench.box_side(N)
    k = int(round(side / 0.33))
    layers = int(np.ceil(N / (k * k)))
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k), np.arange(layers), indexing="ij"), -1).reshape(-1, 3)[:N]
    x = (g + 0.5) * 0.33 + rng.uniform(-0.01, 0.01, g.shape)
    r = 0.5 * rng.uniform(0.1, 0.3, N)
    sim = Simulation(Particles.from_arrays(x, r, bench.MATERIAL.density), bench.MATERIAL, bench.box_walls(side),
                     dt=bench.DT, threads=1)
    save_state(sim, path, side=side)
    return side


def _granrom(path: str, side: float, jitter: float, seed: int) -> tuple[float, float]:
    p, _, _ = load_state(path)
    p.x[: p.n] += np.random.default_rng(seed).uniform(-jitter, jitter, (p.n, 3))
    sim = Simulation(p, bench.MATERIAL, bench.box_walls(side), dt=bench.DT, threads=1, skin=bench.SKIN)
    sim.step(STEPS)
    m = p.mass[: p.n]
    return float((m * p.x[: p.n, 2]).sum() / m.sum()), sim.kinetic_energy()


def _lammps(path: str, side: float) -> tuple[float, float]:
    p, _, _ = load_state(path)
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "bed.data")
        bench._write_data(data, p, side)
        inp = os.path.join(tmp, "in.pour")
        body = bench.lammps_input(data, side, STEPS, "settled", bench.SKIN, rest=0)
        body = "\n".join(ln for ln in body.splitlines() if not ln.startswith("run 0")) + "\n"
        with open(inp, "w") as f:
            f.write(body)
        runner = os.path.join(tmp, "run.py")
        with open(runner, "w") as f:
            f.write(_RUNNER)
        out = subprocess.run([sys.executable, runner, inp], capture_output=True, text=True, env=bench._lammps_env(),
                             timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    vals = {ln.split()[0]: float(ln.split()[1]) for ln in out.stdout.splitlines() if len(ln.split()) == 2}
    return vals["COMZ"], vals["KE"]


def test_pour_matches_lammps_within_scatter(tmp_path):
    path = str(tmp_path / "pour.h5")
    side = _pour_state(path)
    runs = np.array([_granrom(path, side, 0.0 if s == 0 else 1e-9, s) for s in range(3)])
    lz, lke = _lammps(path, side)
    gz, gke = runs.mean(0)
    sz, ske = runs.std(0)
    # centre of mass: within 3 scatters or 0.5 % of the height
    assert abs(gz - lz) <= max(3 * sz, 5e-3 * gz), (runs, lz)
    # kinetic energy of the settling pour: within 3 scatters or 25 % (it decays fast, chaotic)
    assert abs(gke - lke) <= max(3 * ske, 0.25 * max(gke, lke)), (runs, lke)
