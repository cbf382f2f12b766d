"""A quick pile model from a few resolved discharges (when no campaign model exists)."""
from __future__ import annotations

from pathlib import Path


def quick_pile_model(out: str | Path, scale: float = 0.25, js=(0.1, 0.2, 0.3, 0.4, 0.5), duration: float = 6.0,
                     sample_dt: float = 1.0, snapshots_per_sample: int = 5, skip: float = 1.0, seed: int = 0,
                     state: str | Path | None = None, alphas=(0.1, 1.0, 10.0, 100.0)) -> Path:
    """Train a small pile model from resolved discharges of the experiment's initial state, one
    per outlet velocity in ``js`` (m/s), sampled as the campaigns are
    (:class:`~granrom.core.samples.accumulate.SampleAccumulator`: ``sample_dt`` s windows of
    ``snapshots_per_sample`` snapshots, paper eq. 17), the windows ending in the first ``skip``
    s dropped. Much less data than a campaign, and the validation state is the training state:
    an optimistic model, for benchmarking the machinery when no campaign model exists."""
    from granrom.core.rom.modelfile import save_model
    from granrom.core.rom.train import train_model
    from granrom.core.samples import SampleAccumulator, SampleSet
    from granrom.core.scene.pile_state import pile_state
    from granrom.core.scene.scene import build_scene
    from granrom.core.scene.spec import load_scene_spec

    spec = load_scene_spec("pile", scale=scale)
    state = state or pile_state(spec, seed=seed)
    dt_snap = sample_dt / snapshots_per_sample
    sets = []
    for r, j in enumerate(js):
        sc = build_scene(spec, seed=seed, state=state)
        sc.set_controls({"outlet_velocity": float(j)})
        acc = SampleAccumulator.for_scene(sc, n_tau=snapshots_per_sample, run=r, attrs={"scale": scale})
        sim = sc.sim
        t0 = sim.t
        while sim.t - t0 < duration - 1e-9:
            sim.run(dt_snap)
            acc.add_scene(sc)
        s = acc.pop(runs={r: {"outlet_velocity": float(j)}})
        end = s.t - t0 + (snapshots_per_sample - 1) * dt_snap  # the window's last snapshot, s
        sets.append(s.select(end > skip + 1e-9))
    samples = SampleSet.concatenate(sets)
    res = train_model(samples, "pile", alphas=alphas, seed=seed, progress=False,
                      extra_provenance={"quick_pile_model": f"{len(js)} discharges of {duration} s at scale {scale}"})
    return save_model(out, res.model)
