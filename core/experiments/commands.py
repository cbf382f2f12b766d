"""``granrom bench rom``: the paper's experiments, resolved vs reduced, as a table and JSON.

Register with ``register(tree)`` (module ``granrom.core.experiments.commands``).
"""
from __future__ import annotations

import argparse


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", required=True, help="write the results here")
    p.add_argument("--experiments", nargs="+", default=["pile-discharge", "pile-fill", "blade"],
                   choices=["pile-discharge", "pile-fill", "blade", "pile-fill-paper", "blade-paper"],
                   help="which experiments to run (the *-paper ones at the paper's sizes: scale-0.5 hopper, "
                        "full-width blade)")
    p.add_argument("--pile-model", help="model file for the pile at --pile-scale (grid must match)")
    p.add_argument("--blade-model", help="model file for the blade at --blade-scale (grid must match)")
    p.add_argument("--synthetic", action="store_true",
                   help="no trained model: use synthetic models on the scene grids (checks the machinery; "
                        "the accuracy is meaningless)")
    p.add_argument("--quick-model", action="store_true",
                   help="no pile model: train one from a few resolved discharges of the experiment's initial "
                        "state (optimistic: validation state = training state)")
    p.add_argument("--pile-scale", type=float, default=0.25, help="pile scene scale (default 0.25)")
    p.add_argument("--blade-scale", type=float, default=0.5, help="blade scene scale (default 0.5)")
    p.add_argument("--discharge-time", type=float, default=30.0, help="pile discharge duration, s")
    p.add_argument("--fill-time", type=float, default=40.0, help="pile fill-and-discharge duration, s")
    p.add_argument("--blade-time", type=float, default=None, help="blade duration, s (default: the trajectory)")
    p.add_argument("--outlet-velocity", type=float, default=0.5, help="discharge outlet velocity, m/s")
    p.add_argument("--dt-red", type=float, default=0.17, help="reduced step for the pile, s")
    p.add_argument("--sweep", action="store_true",
                   help="also vary the reduced step, eps and the model (--sweep-models) and report speed-up "
                        "against error, one point per setting")
    p.add_argument("--sweep-models", nargs="*", default=[], help="extra pile models (e.g. other ranks) for --sweep")
    p.add_argument("--throughput", action="store_true", help="also time the 60 Hz reduced step at 1e5 and 1e6 particles")
    p.add_argument("--plots", default=None, help="directory for PNG plots (default: next to --json)")
    p.add_argument("--beds", default="0,1,2",
                   help="blade-paper: comma-separated bed seeds (default 0,1,2; no campaign uses them)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")


def _handler(args: argparse.Namespace) -> int:
    import tempfile
    from pathlib import Path

    from granrom.core.jitflags import set_num_threads
    from granrom.core import experiments as X
    from granrom.core.scene.spec import load_scene_spec

    set_num_threads(args.threads)
    out = Path(args.json)
    tmp = Path(tempfile.mkdtemp(prefix="granrom-bench-rom-"))
    pile_model, blade_model = args.pile_model, args.blade_model
    needs_pile = any(e.startswith("pile") for e in args.experiments) or args.throughput
    if needs_pile and pile_model is None and args.quick_model:
        pile_model = X.quick_pile_model(tmp / "pile-quick.h5", scale=args.pile_scale, seed=args.seed)
    if needs_pile and pile_model is None:
        if not args.synthetic:
            raise ValueError("give --pile-model (trained for the pile at --pile-scale), --quick-model or --synthetic")
        pile_model = X.synthetic_model_for("pile", load_scene_spec("pile", scale=args.pile_scale).grid(),
                                           tmp / "pile-synthetic.h5", seed=args.seed)
    if "blade-paper" in args.experiments and blade_model is None and not args.synthetic:
        raise ValueError("give --blade-model (the full-width blade's model, e.g. models/blade-scale1-1.h5)")
    if "blade" in args.experiments and blade_model is None:
        if not args.synthetic:
            raise ValueError("give --blade-model (trained for the blade at --blade-scale) or --synthetic")
        blade_model = X.synthetic_model_for("blade", load_scene_spec("blade", scale=args.blade_scale).grid(),
                                            tmp / "blade-synthetic.h5", seed=args.seed)
    results = []
    for name in args.experiments:
        if name == "pile-discharge":
            results.append(X.pile_discharge(pile_model, scale=args.pile_scale, j=args.outlet_velocity,
                                            duration=args.discharge_time, dt_red=args.dt_red, seed=args.seed))
        elif name == "pile-fill":
            results.append(X.pile_fill(pile_model, scale=args.pile_scale, duration=args.fill_time,
                                       dt_red=args.dt_red, seed=args.seed))
        elif name == "blade":
            results.append(X.blade(blade_model, scale=args.blade_scale, duration=args.blade_time, seed=args.seed))
        elif name == "pile-fill-paper":
            results.append(X.pile_fill_paper(pile_model, duration=args.fill_time if args.fill_time != 40.0 else None,
                                             dt_red=args.dt_red, seed=args.seed))
        elif name == "blade-paper":
            beds = [int(b) for b in str(args.beds).split(",") if b.strip()]
            results.append(X.blade_paper(blade_model, beds=beds, duration=args.blade_time))
        else:
            raise ValueError(f"unknown experiment {name!r}; known: {', '.join(X.EXPERIMENTS)}")
        print(X.table(results[-1:]), flush=True)
    sweep = []
    if args.sweep and needs_pile:
        for dt in (0.05, 0.17, 0.5, 1.0):
            r = X.pile_discharge(pile_model, scale=args.pile_scale, j=args.outlet_velocity,
                                 duration=args.discharge_time, dt_red=dt, seed=args.seed)
            sweep.append({"setting": f"dt_red={dt}", **r.row()})
        for eps in (0.005, 0.01, 0.05):
            r = X.pile_fill(pile_model, scale=args.pile_scale, duration=args.fill_time, dt_red=args.dt_red,
                            eps=eps, seed=args.seed)
            sweep.append({"setting": f"eps={eps}", **r.row()})
        for m in args.sweep_models:
            r = X.pile_discharge(m, scale=args.pile_scale, j=args.outlet_velocity, duration=args.discharge_time,
                                 dt_red=args.dt_red, seed=args.seed)
            sweep.append({"setting": f"model={m}", **r.row()})
    thr = X.step_throughput(pile_model) if args.throughput else []
    print()
    print(X.table(results))
    if sweep:
        print("\nsweep: speed-up against error")
        for s in sweep:
            print(f"  {s['setting']:28s} {s['name']:15s} speed-up {s['speedup']:8.3g}  accuracy {100 * s['accuracy']:6.1f}%")
    for row in thr:
        print(f"reduced step, {row['n']:>8d} particles: {row['ms_per_step']:8.2f} ms/step "
              f"(advect {row['advect_ms_per_step']:.2f} ms, CG {row['cg_ms_per_prediction']:.2f} ms and predict "
              f"{row['predict_ms_per_prediction']:.2f} ms per prediction)")
    extra = {"synthetic": bool(args.synthetic), "sweep": sweep, "throughput": thr,
             "series": {r.name: r.series for r in results}}
    X.write_json(out, results, extra)
    plots = X.plot(results, args.plots or out.parent / (out.stem + "-plots"))
    print(f"\nwrote {out} and {len(plots)} plots")
    if args.synthetic:
        print("NOTE: synthetic models -- the accuracy numbers only check the machinery.")
    return 0


def register(tree) -> None:
    tree.add("bench", "rom", help="reduced / adaptive DEM against resolved DEM (paper Table 1) with errors",
             configure=_configure, handler=_handler)
