"""Resolved or adaptive pile under a sudden outflow jump (issue 15, docs/reduced.md "Kinematic
overlap cap"): the shipped scale-0.25 pile model and its state, outflow 0.05 m/s, then ``--jump``
m/s from 2 s on. Prints (JSON) the highest particle top above the initial pile top and the
largest overlap of a resolved particle with a wall, in radii, both sampled every 1/60 s.

    python docs/examples/adaptive_jump.py --mode resolved
    python docs/examples/adaptive_jump.py --mode adaptive --cap 1     # 0: no cap
    python docs/examples/adaptive_jump.py --mode resolved --perturb 1e-6 --perturb-seed 2   # a twin
    python docs/examples/adaptive_jump.py --mode adaptive --packing settle   # reduced rows settled

``--perturb M`` moves every particle of the state by a normal deviate of M m per axis first
(``--perturb-seed``): the run-to-run scatter of the two extremes measured here.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from granrom.core.dem.operations import Callback, EveryTime
from granrom.core.dem.stability import wall_contacts
from granrom.core.experiments.common import perturb_positions
from granrom.core.rom.adaptive import AdaptivePolicy
from granrom.core.rom.modelfile import load_model
from granrom.core.rom.predictor import Predictor
from granrom.core.rom.scene import ReducedScene
from granrom.core.rom.scene_setup import settled_state
from granrom.core.scene.scene import build_scene
from granrom.core.scene.spec import load_scene_spec
from granrom.server.shipped import shipped_model, shipped_state


def main(mode: str, jump: float, cap: float, duration: float, dt_red: float = 0.17, perturb: float = 0.0,
         perturb_seed: int = 0, packing: str | None = None, model: str | None = None) -> dict:
    spec = load_scene_spec("pile", scale=0.25)
    model = model or shipped_model("pile", scale=0.25)
    state = shipped_state(model)

    def controls(t):
        return {"outlet_velocity": 0.05 if t < 2.0 else jump, "emitter_rate": 0.0, "emitter_x": 0.0}

    if mode == "resolved":
        scene = build_scene(spec, state=state)
        sim = scene.sim
    else:
        pred = Predictor(load_model(model))
        pol = AdaptivePolicy(eps=0.01, v0=1.0, surface_depth=0.25, kinematic_overlap_speed=cap if cap > 0 else None)
        red = ReducedScene(spec, pred, "adaptive", initial=settled_state(spec, state=state), policy=pol,
                           predict_period=dt_red, v0=float(pred.model.v0), packing=packing)
        sim = red.scene.sim
    p = sim.particles
    if perturb > 0:
        perturb_positions(p, perturb, perturb_seed)
        sim.invalidate()
    top0 = float(np.max(p.x[:p.n, 2] + p.radius[:p.n]))
    seen = {"top": top0, "wall": 0.0}

    def probe(s):
        q = s.particles
        if q.n:
            seen["top"] = max(seen["top"], float(np.max(q.x[:q.n, 2] + q.radius[:q.n])))
            rows, _, overlap, _ = wall_contacts(s)  # the wall contacts of dynamic (resolved) rows
            if rows.size:
                seen["wall"] = max(seen["wall"], float(np.max(overlap / q.radius[rows])))

    sim.add_operation(Callback(probe, EveryTime(1 / 60)))
    t, t0 = 0.0, time.perf_counter()
    while t < duration - 1e-9:
        if mode == "resolved":
            scene.set_controls(controls(t))
            k = int(np.ceil(dt_red / sim.dt))
            sim.step(k)
            t += k * sim.dt
        else:
            red.step(dt_red, controls(t))
            t += dt_red
    return {"mode": mode, "jump": jump, "cap": cap if mode == "adaptive" else None,
            "packing": packing if mode == "adaptive" else None, "perturb_m": perturb,
            "perturb_seed": perturb_seed if perturb > 0 else None, "model": str(model), "rise_m": seen["top"] - top0,
            "wall_overlap_over_r": seen["wall"], "wall_s": time.perf_counter() - t0}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=("resolved", "adaptive"), default="adaptive")
    ap.add_argument("--jump", type=float, default=0.9, help="outflow after 2 s, m/s")
    ap.add_argument("--cap", type=float, default=AdaptivePolicy.kinematic_overlap_speed,
                    help="kinematic_overlap_speed, m/s (0: no cap; default: the policy's)")
    ap.add_argument("--model", default=None,
                    help="a scale-0.25 pile model file with a shipped state (default: the shipped default model)")
    ap.add_argument("--duration", type=float, default=4.0, help="simulated s")
    ap.add_argument("--perturb", type=float, default=0.0, help="move every particle by about this much first, m")
    ap.add_argument("--perturb-seed", type=int, default=0, help="seed of --perturb")
    ap.add_argument("--packing", choices=("none", "relax", "settle"), default="none",
                    help="adaptive: the reduced rows' packing correction (docs/reduced.md, 'Packing corrections')")
    a = ap.parse_args()
    print(json.dumps(main(a.mode, a.jump, a.cap, a.duration, perturb=a.perturb, perturb_seed=a.perturb_seed,
                          packing=None if a.packing == "none" else a.packing, model=a.model)))
