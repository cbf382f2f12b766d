"""Pinned numbers: what today's code computes, kept through refactoring (issue 17).

Each case below runs a small, deterministic piece of the pipeline and returns named arrays; the
expected arrays live in ``pinned.npz`` beside this file, computed by the code at the commit that
added them. Integers, booleans and id lists must be equal; floats agree to round-off
(``rtol = 1e-7``, ``atol = 1e-9`` in SI units).

Cases: the neighbour pair list (and wall candidates) of a packed pile; a short resolved pile
discharge; the service's reduced and adaptive pile runtime (emitter and outlet on) and its
reduced blade runtime; the ``bench rom`` experiments (pile discharge, pile fill, blade) on tiny
durations. Models are synthetic ones trained in the test on each scene's grid.

Regenerate (only when a change is *meant* to change the numbers, and say so in the commit)::

    python tests/regression/test_pinned_numbers.py --write              # pinned.npz
    python tests/regression/test_pinned_numbers.py --write --platform   # pinned_platforms/<this platform>.npz

Platforms. numba compiles for the host CPU with its own LLVM, so another CPU or numba release
rounds some sums differently. Most cases stay within round-off anyway; the flows in
:data:`CHAOTIC` amplify it (a pile discharging through its outlet, the adaptive split switching
particles): there the same code gives other trajectories on another platform (on an AMD Zen 5
with numba 0.68.1, ``E_T_mean`` 0.578 against 0.525 and N_A counts off by one). So: a fixture for
this platform (``pinned_platforms/<cpu>-numba<version>-llvmlite<version>.npz``) is used for every
case when there is one; else ``pinned.npz``, whose chaotic cases are compared only on the
platform it was written on (its ``_platform`` entry) and skipped, saying so, elsewhere.
"""
from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

FIXTURE = Path(__file__).with_name("pinned.npz")
PLATFORM_DIR = Path(__file__).with_name("pinned_platforms")
RTOL, ATOL = 1e-7, 1e-9
PILE_SCALE, BLADE_SCALE = 0.25, 0.5


# ------------------------------------------------------------------------------ helpers
def _model(tmp: Path, scene: str, scale: float) -> Path:
    from granrom.core.rom.train import train_synthetic_model
    from granrom.core.scene.spec import load_scene_spec

    grid = load_scene_spec(scene, scale=scale).grid()
    return Path(train_synthetic_model(tmp / f"{scene}-{scale:g}.h5", scene=scene, grid=grid, seed=0))


def _packed_pile_scene(n: int = 400):
    from granrom.core.scene.packing import pack_pile
    from granrom.core.scene.scene import build_pile
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("pile", scale=PILE_SCALE)
    return build_pile(spec, seed=0, particles=pack_pile(spec, n=n, seed=0))


def _by_id(p, *names) -> dict[str, np.ndarray]:
    """Live rows sorted by particle id: ``ids`` and the named per-row arrays."""
    n = p.n
    order = np.argsort(p.ids[:n], kind="stable")
    out = {"ids": p.ids[:n][order].astype(np.int64)}
    for k in names:
        out[k] = np.asarray(getattr(p, k)[:n][order])
    return out


def _flatten(prefix: str, obj, out: dict) -> None:
    """Numbers of a JSON-like result as arrays; wall/CPU times (``*_s``, ``cpu*``) left out."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            k = str(k)
            if k.endswith("_s") or k.startswith("cpu") or k.startswith("speedup") or k in ("model",):
                continue
            _flatten(f"{prefix}.{k}" if prefix else k, v, out)
    elif isinstance(obj, (list, tuple)):
        try:
            a = np.asarray(obj, dtype=np.float64)
        except (TypeError, ValueError):
            for i, v in enumerate(obj):
                _flatten(f"{prefix}.{i}", v, out)
            return
        out[prefix] = a
    elif isinstance(obj, (bool, np.bool_)):
        out[prefix] = np.asarray(obj)
    elif isinstance(obj, (int, float, np.integer, np.floating)):
        out[prefix] = np.asarray(obj, dtype=np.float64)
    elif obj is None:
        out[prefix] = np.asarray(np.nan)


def _experiment(r) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    _flatten("", {"error": r.error, "reduction": r.reduction, "n_particles": r.n_particles,
                  "t_real": r.t_real, "extra": r.extra, "series": r.series}, out)
    return out


# ------------------------------------------------------------------------------ cases
def case_pairs(tmp: Path) -> dict[str, np.ndarray]:
    """Half pair list and wall candidates (as particle-id pairs, sorted) after one DEM step."""
    scene = _packed_pile_scene()
    sim = scene.sim
    sim.step(1)
    nl, p = sim.nlist, sim.particles
    ids = p.ids[: p.n]
    rows = np.repeat(np.arange(p.n), np.diff(nl.start[: p.n + 1]))
    a, b = ids[rows], ids[nl.nbr]
    pairs = np.stack([np.minimum(a, b), np.maximum(a, b)], 1)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    wrows = np.repeat(np.arange(p.n), np.diff(nl.wstart[: p.n + 1]))
    walls = np.stack([ids[wrows], nl.widx], 1)
    walls = walls[np.lexsort((walls[:, 1], walls[:, 0]))]
    return {"pairs": pairs.astype(np.int64), "walls": walls.astype(np.int64), "dt": np.asarray(sim.dt)}


def case_resolved(tmp: Path) -> dict[str, np.ndarray]:
    """2,000 DEM steps of a packed pile with the outlet open at 0.5 m/s."""
    scene = _packed_pile_scene()
    scene.set_controls({"outlet_velocity": 0.5})
    scene.sim.step(2000)
    out = _by_id(scene.sim.particles, "x", "v", "w", "flags")
    ex = sorted(scene.exit_times.items())
    out.update(t=np.asarray(scene.sim.t), exit_ids=np.asarray([k for k, _ in ex], np.int64),
               exit_t=np.asarray([v for _, v in ex], np.float64))
    return out


def _runtime(tmp: Path, scene: str, mode: str, **kw):
    from granrom.server.service import load_predictor
    from granrom.server.runtimes.scene import SceneRuntime

    scale = PILE_SCALE if scene == "pile" else BLADE_SCALE
    model, pred = load_predictor(_model(tmp, scene, scale))
    return SceneRuntime(model, pred, SimpleNamespace(scene=scene, scene_scale=scale, seed=0), mode=mode, **kw)


def _run_runtime(rt, schedule, ticks: int) -> dict[str, np.ndarray]:
    vel, force, counts, surf = [], [], [], []
    for k in range(ticks):
        o = rt.step(1 / 60, schedule(k), None)
        vel.append(np.asarray(o.velocity, np.float64))
        surf.append(np.asarray(o.surface, np.float64))
        counts.append((o.n_resolved, o.n_reduced, rt.particles.n))
        if o.blade_force is not None:
            force.append(np.asarray(o.blade_force, np.float64))
    out = _by_id(rt.particles, "x", "v", "flags")
    out.update(velocity=np.stack(vel), surface=np.stack(surf), counts=np.asarray(counts, np.int64),
               t=np.asarray(rt.sim.t), exit_ids=np.asarray(sorted(rt.exit_times), np.int64),
               exit_t=np.asarray([rt.exit_times[i] for i in sorted(rt.exit_times)], np.float64))
    if force:
        out["force"] = np.stack(force)
    st = rt.status()
    for k in ("exited_count", "exited_mass", "emitted_count", "emitted_mass", "blade_position", "substeps"):
        if k in st:
            out[f"status.{k}"] = np.asarray(st[k], np.float64)
    return out


def _pile_schedule(k: int) -> dict[str, float]:
    return {"outlet_velocity": 0.5 if k >= 10 else 0.0, "emitter_rate": 150.0 if 20 <= k < 50 else 0.0,
            "emitter_x": 0.3}


def case_runtime_reduced_pile(tmp: Path) -> dict[str, np.ndarray]:
    """The service's fully reduced pile (300 packed particles): outlet, then the emitter."""
    return _run_runtime(_runtime(tmp, "pile", "reduced", n_particles=300), _pile_schedule, 90)


def case_runtime_adaptive_pile(tmp: Path) -> dict[str, np.ndarray]:
    """The service's adaptive pile (300 packed particles): outlet, then the emitter."""
    return _run_runtime(_runtime(tmp, "pile", "adaptive", n_particles=300), _pile_schedule, 40)


def case_runtime_reduced_blade(tmp: Path) -> dict[str, np.ndarray]:
    """The service's fully reduced blade on the packed bed: push, lift."""
    rt = _runtime(tmp, "blade", "reduced")
    return _run_runtime(rt, lambda k: {"blade_velocity": 0.8, "blade_vertical_velocity": 0.2 if k >= 20 else 0.0},
                        30)


def case_experiment_pile_discharge(tmp: Path) -> dict[str, np.ndarray]:
    """``bench rom`` pile discharge for 1 s from a packed (unsettled) pile of 400 particles."""
    from granrom.core import experiments as X
    from granrom.core.scene.statefile import save_state

    scene = _packed_pile_scene()
    state = save_state(tmp / "pile-state.h5", scene.sim, {"scene": "pile"})
    r = X.pile_discharge(_model(tmp, "pile", PILE_SCALE), scale=PILE_SCALE, j=0.5, duration=1.0, sample_dt=0.5,
                         state=state)
    return _experiment(r)


def case_experiment_pile_fill(tmp: Path) -> dict[str, np.ndarray]:
    """``bench rom`` pile fill (adaptive) for 0.6 s from the empty hopper."""
    from granrom.core import experiments as X

    return _experiment(X.pile_fill(_model(tmp, "pile", PILE_SCALE), scale=PILE_SCALE, duration=0.6, sample_dt=0.2))


def case_experiment_blade(tmp: Path) -> dict[str, np.ndarray]:
    """``bench rom`` blade for 0.2 s of the standard trajectory on the settled bed."""
    from granrom.core import experiments as X

    return _experiment(X.blade(_model(tmp, "blade", BLADE_SCALE), scale=BLADE_SCALE, duration=0.2))


CASES = {name[5:]: fn for name, fn in sorted(globals().items()) if name.startswith("case_")}
SLOW = {"experiment_pile_fill", "experiment_blade", "runtime_adaptive_pile"}
CHAOTIC = {"experiment_pile_discharge", "runtime_adaptive_pile"}
"""Cases whose numbers another platform's rounding changes beyond round-off (module doc)."""


def platform_signature() -> str:
    """``<host cpu>-numba<version>-llvmlite<version>``: what decides numba's generated code."""
    import llvmlite
    import llvmlite.binding as ll
    import numba

    return f"{ll.get_host_cpu_name()}-numba{numba.__version__}-llvmlite{llvmlite.__version__}"


def _fixture() -> tuple[Path, bool]:
    """The fixture to compare with and whether it was written on this platform."""
    own = PLATFORM_DIR / f"{platform_signature()}.npz"
    if own.exists():
        return own, True
    if not FIXTURE.exists():
        pytest.fail(f"{FIXTURE} is missing: run python {Path(__file__).name} --write")
    with np.load(FIXTURE) as f:
        written_on = str(f["_platform"]) if "_platform" in f.files else None
    return FIXTURE, written_on == platform_signature()


# ------------------------------------------------------------------------------ the tests
def _expected(case: str) -> dict[str, np.ndarray]:
    path, same_platform = _fixture()
    if case in CHAOTIC and not same_platform:
        pytest.skip(f"{case} is pinned for another platform than {platform_signature()} (a chaotic flow: "
                    f"other rounding, other trajectory); write {PLATFORM_DIR.name}/<platform>.npz with "
                    f"python {Path(__file__).name} --write --platform")
    with np.load(path) as f:
        return {k.split("/", 1)[1]: f[k] for k in f.files if k.split("/", 1)[0] == case}


def _compare(case: str, got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert sorted(got) == sorted(want), f"{case}: keys differ"
    for k in sorted(want):
        g, w = np.asarray(got[k]), want[k]
        assert g.shape == w.shape, f"{case}/{k}: shape {g.shape} != {w.shape}"
        if w.dtype.kind in "iub":
            np.testing.assert_array_equal(g, w, err_msg=f"{case}/{k}")
        else:
            np.testing.assert_allclose(g, w, rtol=RTOL, atol=ATOL, equal_nan=True, err_msg=f"{case}/{k}")


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW else c for c in CASES])
def test_pinned_numbers(case, tmp_path):
    _compare(case, CASES[case](tmp_path), _expected(case))


def _write(platform: bool = False) -> None:
    """Every case into ``pinned.npz`` (with this platform's signature) or, with ``platform``,
    into this platform's own fixture."""
    import tempfile

    path = PLATFORM_DIR / f"{platform_signature()}.npz" if platform else FIXTURE
    path.parent.mkdir(exist_ok=True)
    arrays = {"_platform": np.asarray(platform_signature())}
    for case, fn in CASES.items():
        with tempfile.TemporaryDirectory() as d:
            for k, v in fn(Path(d)).items():
                arrays[f"{case}/{k}"] = np.asarray(v)
        print(f"{case}: {sum(1 for k in arrays if k.startswith(case + '/'))} arrays", flush=True)
    np.savez_compressed(path, **arrays)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    if "--write" in sys.argv:
        _write(platform="--platform" in sys.argv)
    else:
        sys.exit(pytest.main([__file__, "-q"]))
