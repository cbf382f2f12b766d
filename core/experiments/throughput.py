"""Throughput of the fully reduced 60 Hz step at 1e5 and 1e6 particles."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from granrom.core.experiments.common import load_predictor


def step_throughput(model_path: str | Path, counts=(100_000, 1_000_000), steps: int = 30, dt: float = 1 / 60,
                    j: float = 0.3, seed: int = 0) -> list[dict[str, float]]:
    """ms per fully reduced 60 Hz step for ``counts`` particles in the pile hopper at scale 1
    (random positions, walls, predictor every 0.17 s). The model must be on the pile grid.
    ``cpu_ms_per_step`` is the process CPU time (all threads): on a shared, loaded machine the
    wall time mostly measures the scheduler; with one thread the CPU time is the cost."""
    from granrom.core.dem.state import Particles
    from granrom.core.rom.scene import ReducedScene
    from granrom.core.rom.scene_setup import InitialState
    from granrom.core.scene.geometry import inside_hopper
    from granrom.core.scene.spec import load_scene_spec

    pred = load_predictor(model_path)
    spec = load_scene_spec("pile")
    rows = []
    rng = np.random.default_rng(seed)
    for n in counts:
        xs = []
        got = 0
        while got < n:
            x = np.column_stack([rng.uniform(-0.5 * spec.plateau_width_eff, 0.5 * spec.plateau_width_eff, 2 * n),
                                 rng.uniform(-0.45, 0.45, 2 * n) * spec.depth_eff,
                                 rng.uniform(0.2, spec.hopper_height, 2 * n)])
            x = x[inside_hopper(spec, x, 0.06)]
            xs.append(x)
            got += len(x)
        x = np.concatenate(xs)[:n]
        p = Particles.from_arrays(x, np.full(n, 0.05), 2500.0)
        scene = ReducedScene(spec, pred, "reduced", initial=InitialState(p, f"{n} random particles"), grid=pred.grid,
                             seed=seed)
        rs = scene.sim
        scene.step(dt, {"outlet_velocity": j})  # warm-up
        rs.stats.__init__()
        t0 = time.perf_counter()
        c0 = time.process_time()
        for _ in range(steps):
            scene.step(dt, {"outlet_velocity": j})
        el = (time.perf_counter() - t0) / steps
        cpu = (time.process_time() - c0) / steps
        st = rs.stats
        import numba

        rows.append({"n": int(n), "ms_per_step": 1e3 * el, "cpu_ms_per_step": 1e3 * cpu,
                     "threads": int(numba.get_num_threads()),
                     "advect_ms_per_step": 1e3 * st.t_advect / max(st.steps, 1),
                     "cg_ms_per_prediction": 1e3 * st.t_cg / max(st.predictions, 1),
                     "predict_ms_per_prediction": 1e3 * st.t_predict / max(st.predictions, 1),
                     "predictions": st.predictions, "steps": st.steps, "real_time_60hz": el < 1 / 60})
    return rows
