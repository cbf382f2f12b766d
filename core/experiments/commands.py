"""``granrom bench rom``: the paper's experiments, resolved vs reduced, as a table and JSON.

Register with ``register(tree)`` (module ``granrom.core.experiments.commands``).
"""
from __future__ import annotations

import argparse


TWIN_SEED_OFFSET = 1000
"""pile-fill(-paper) --noise-floor: the resolved twin is the run of scene seed --seed + this."""


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", required=True, help="write the results here")
    p.add_argument("--experiments", nargs="+", default=None, metavar="NAME",
                   help="which experiments to run, space- or comma-separated: pile-discharge, pile-fill, blade, "
                        "heldout-pile, heldout-blade, pile-fill-paper, blade-paper (the *-paper ones at the paper's "
                        "sizes: scale-0.5 hopper, full-width blade; default: pile-discharge pile-fill blade, or none "
                        "with --profile)")
    p.add_argument("--profile", action="append", default=[], metavar="FILE",
                   help="a control profile (CSV or JSON, docs/profiles.md; or a built-in name): run resolved and "
                        "reduced from the same state under it (pile controls: from the filled pile; blade: the "
                        "blade's prescribed velocities); repeat for several")
    p.add_argument("--interp", choices=("linear", "previous", "step"), default=None,
                   help="interpolation of --profile files (default: what the file states, else linear)")
    p.add_argument("--profiles", type=int, default=5, metavar="K",
                   help="heldout-*: number of generated held-out profiles (default 5)")
    p.add_argument("--heldout-time", type=float, default=20.0, help="heldout-pile: seconds per profile (default 20)")
    p.add_argument("--noise-floor", type=float, nargs="?", const=1e-6, default=None, metavar="M",
                   help="heldout-pile, heldout-blade: also run a resolved twin of each profile with every initial "
                        "position moved by about M m (default 1e-6); pile-fill, pile-fill-paper: the resolved run of scene seed "
                        f"--seed + {TWIN_SEED_OFFSET} (another emitter stream; a saved one is reused). Reports the "
                        "same errors between the two resolved runs: the flow's own run-to-run scatter")
    p.add_argument("--state-seed", type=int, default=0,
                   help="heldout-* and --profile: seed of the initial pile state / blade bed (default 0, the "
                        "built-in experiments' state); --seed seeds the profile generator")
    p.add_argument("--pile-state", default=None, help="heldout-pile and pile --profile: initial state file "
                   "(default: the cached filled pile of --state-seed)")
    p.add_argument("--pile-model", help="model file for the pile (default: the shipped models/pile*.h5); its scale "
                   "is the pile scale")
    p.add_argument("--blade-model", help="model file for the blade (default: the shipped models/blade*.h5); its "
                   "scale is the blade scale")
    p.add_argument("--synthetic", action="store_true",
                   help="no trained model: use synthetic models on the scene grids (checks the machinery; "
                        "the accuracy is meaningless)")
    p.add_argument("--quick-model", action="store_true",
                   help="no pile model: train one from a few resolved discharges of the experiment's initial "
                        "state (optimistic: validation state = training state)")
    p.add_argument("--pile-scale", type=float, default=None,
                   help="pile scene scale (default: the model's; 0.25 for --synthetic/--quick-model); must match the model")
    p.add_argument("--blade-scale", type=float, default=None,
                   help="blade scene scale (default: the model's; 0.5 for --synthetic); must match the model")
    p.add_argument("--discharge-time", type=float, default=30.0, help="pile discharge duration, s")
    p.add_argument("--fill-time", type=float, default=40.0, help="pile fill-and-discharge duration, s")
    p.add_argument("--blade-time", type=float, default=None, help="blade duration, s (default: the trajectory)")
    p.add_argument("--outlet-velocity", type=float, default=0.5, help="discharge outlet velocity, m/s")
    p.add_argument("--dt-red", type=float, default=0.17, help="reduced step for the pile, s")
    p.add_argument("--surface-depth", type=float, default=None, metavar="D",
                   help="pile-fill, pile-fill-paper: depth d_s below the tracked surface that stays resolved, m "
                        "(default: pile-fill 0.25 m, the paper's 0.5 m at scale 1 halved with the hopper; pile-fill-paper "
                        "0.15 m, with its settle packing correction)")
    p.add_argument("--eps", type=float, default=0.01,
                   help="pile-fill, pile-fill-paper: relative speed threshold eps of the adaptive split (paper: 0.01)")
    p.add_argument("--field-correction", default="auto",
                   choices=("auto", "none", "divergence-free", "divergence-free-walls", "divergence-free-outlet"),
                   help="pile-fill, pile-fill-paper, heldout-pile: the reduced runs' field correction "
                        "(docs/reduced.md, 'Divergence-free field'); auto (default): divergence-free-walls "
                        "for the fully reduced pile, none for the adaptive one")
    p.add_argument("--outlet-boundary", default="auto", choices=("auto", "on", "off"),
                   help="pile experiments: the reduced field's boundary value over the outlet opening is the "
                        "outlet's piston (docs/reduced.md, 'The outlet's boundary value'); auto (default): on")
    p.add_argument("--packing", default="auto", choices=("auto", "none", "relax", "settle"),
                   help="pile-fill, pile-fill-paper, heldout-pile, heldout-blade: the reduced rows' packing correction after "
                        "each advection (docs/reduced.md, 'Packing corrections'): relax parts overlaps, settle "
                        "closes the gaps under each reduced particle, none: as the field takes them; auto (default): "
                        "settle for pile-fill-paper, none for the others")
    p.add_argument("--exits", default="freeze", choices=("freeze", "release"),
                   help="blade, heldout-blade, blade --profile: what a reduced particle leaving the blade's "
                        "co-moving grid does (docs/reduced.md, 'Exits of the co-moving grid'): freeze (default) "
                        "it stays reduced, frozen where it left; release: resolved by the engine until at rest "
                        "(the paper's rule; slower)")
    p.add_argument("--reuse-resolved", action="store_true",
                   help="pile-fill, pile-fill-paper: take the resolved run from the cache of an earlier run with "
                        "the same scene, schedule, seed and engine code instead of running it again (every "
                        "resolved run is saved there); for comparing models: the speed-up then uses that run's "
                        "timing, and the JSON says so (settings.resolved_reference)")
    p.add_argument("--sequential", action="store_true",
                   help="pile-fill, pile-fill-paper: run the resolved half to the end before the adaptive one "
                        "(default: the two advance in turns, a sample at a time, so both are timed under the "
                        "same machine conditions; the same trajectories either way)")
    p.add_argument("--sweep", action="store_true",
                   help="also vary the levers and report speed-up against error, one point per setting, "
                        "with a plot (sweep.png): with heldout-pile the reduced step and CFL number on the "
                        "held-out profiles; with heldout-blade the reduced step, the grid's exits and the packing "
                        "corrections on the held-out trajectories; with pile-discharge / pile-fill the reduced step and eps; "
                        "--sweep-models for other models")
    p.add_argument("--sweep-models", nargs="*", default=[], help="extra pile models (e.g. other ranks) for --sweep")
    p.add_argument("--throughput", action="store_true", help="also time the 60 Hz reduced step at 1e5 and 1e6 particles")
    p.add_argument("--plots", default=None, help="directory for PNG plots (default: next to --json)")
    p.add_argument("--beds", default="0,1,2",
                   help="blade-paper: comma-separated bed seeds (default 0,1,2; no campaign uses them)")
    p.add_argument("--seed", type=int, default=0,
                   help="built-in experiments: the scene seed; heldout-*: the held-out profile generator's seed")
    p.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")


def _handler(args: argparse.Namespace) -> int:
    import tempfile
    from pathlib import Path

    from granrom.core.jitflags import set_num_threads
    from granrom.core import experiments as X
    from granrom.core.experiments import heldout as H
    from granrom.core.scene.spec import load_scene_spec

    if args.noise_floor is not None and not args.noise_floor > 0:
        raise ValueError(f"--noise-floor must be a positive length in m, got {args.noise_floor}")
    if not args.eps > 0:
        raise ValueError(f"--eps must be > 0, got {args.eps}")
    if args.surface_depth is not None and not args.surface_depth >= 0:
        raise ValueError(f"--surface-depth must be >= 0 m, got {args.surface_depth}")
    set_num_threads(args.threads)
    out = Path(args.json)
    can_plot = _plots_available()
    if not can_plot:
        print("matplotlib is not installed: the results go to the JSON only, no plots "
              "(pip install 'granrom[plot]' for them)", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="granrom-bench-rom-"))
    exps = _experiment_names(args.experiments, bool(args.profile))
    user_profiles = _user_profiles(args.profile, args.interp)
    needs_pile = any("pile" in e for e in exps) or args.throughput or any(sc == "pile" for sc, _ in user_profiles)
    needs_blade = any("blade" in e for e in exps) or any(sc == "blade" for sc, _ in user_profiles)
    pile_model, blade_model = args.pile_model, args.blade_model
    if "blade-paper" in exps and blade_model is None and not args.synthetic:
        raise ValueError("give --blade-model (the full-width blade's model, e.g. models/blade-scale1-1.h5)")
    if "pile-fill-paper" in exps and pile_model is None and not args.synthetic:
        raise ValueError("give --pile-model (the scale-0.5 hopper's model)")
    if needs_pile and pile_model is None and not args.synthetic and not args.quick_model:
        pile_model = _shipped("pile", args.pile_scale)
    if needs_blade and blade_model is None and not args.synthetic:
        blade_model = _shipped("blade", args.blade_scale)
    args.pile_scale = _scale_for("pile", pile_model, args.pile_scale, 0.25)
    args.blade_scale = _scale_for("blade", blade_model, args.blade_scale, 0.5)
    if needs_pile and pile_model is None and args.quick_model:
        pile_model = X.quick_pile_model(tmp / "pile-quick.h5", scale=args.pile_scale, seed=args.seed)
    if needs_pile and pile_model is None:
        if not args.synthetic:
            raise ValueError("give --pile-model (trained for the pile at --pile-scale), --quick-model or --synthetic")
        pile_model = X.synthetic_model_for("pile", load_scene_spec("pile", scale=args.pile_scale).grid(),
                                           tmp / "pile-synthetic.h5", seed=args.seed)
    if needs_blade and blade_model is None:
        if not args.synthetic:
            raise ValueError("give --blade-model (trained for the blade at --blade-scale) or --synthetic")
        blade_model = X.synthetic_model_for("blade", load_scene_spec("blade", scale=args.blade_scale).grid(),
                                            tmp / "blade-synthetic.h5", seed=args.seed)
    if needs_pile:
        print(f"pile model {pile_model} (scale {args.pile_scale:g})", flush=True)
    if needs_blade:
        print(f"blade model {blade_model} (scale {args.blade_scale:g})", flush=True)
    twin_seed = None if args.noise_floor is None else args.seed + TWIN_SEED_OFFSET
    ob = {"auto": None, "on": True, "off": False}[args.outlet_boundary]
    # "auto": each experiment's own default (pile-fill-paper: settle; the others: none)
    pk = None if args.packing in ("none", "auto") else args.packing
    pk_paper = "auto" if args.packing == "auto" else pk
    from granrom.core.dem.timestep import UnstableTimeStepError

    results = []
    failed: list[dict] = []   # experiments stopped by a numerical failure (the others still run)

    def write(**more) -> None:
        # after every experiment too ("partial"), so a failure or an interrupt later keeps what is done
        X.write_json(out, results, {"synthetic": bool(args.synthetic), **more, "failed": failed,
                                    "series": {r.name: r.series for r in results}})

    for name in exps:
        try:
            results.append(_run_experiment(name, args, pile_model, blade_model, twin_seed, ob, pk, pk_paper))
        except (UnstableTimeStepError, FloatingPointError) as e:
            msg = f"{type(e).__name__}: {e}"
            print(f"{name}: FAILED ({msg}); going on with the other experiments", flush=True)
            failed.append({"name": name, "error": msg})
            write(partial=True)
            continue
        print(X.table(results[-1:]), flush=True)
        _print_extra(results[-1])
        write(partial=True)
    for scene in ("pile", "blade"):
        profs = [p for sc, p in user_profiles if sc == scene]
        if not profs:
            continue
        if scene == "pile":
            r = H.heldout_pile(pile_model, profiles=profs, scale=args.pile_scale, duration=args.heldout_time,
                               dt_red=args.dt_red, seed=args.state_seed, state=args.pile_state, name="profile-pile",
                               progress=True, outlet_boundary=ob)
        else:
            r = H.heldout_blade(blade_model, profiles=profs, scale=args.blade_scale, seed=args.state_seed,
                                name="profile-blade", progress=True, exits=args.exits)
        results.append(r)
        print(X.table(results[-1:]), flush=True)
        _print_extra(r)
    sweep = []
    if args.sweep and any(e in ("pile-discharge", "pile-fill") for e in exps):
        for dt in (0.05, 0.17, 0.5, 1.0):
            _sweep_point(sweep, f"dt_red={dt}",
                         lambda: X.pile_discharge(pile_model, scale=args.pile_scale, j=args.outlet_velocity,
                                 duration=args.discharge_time, dt_red=dt, seed=args.seed))
        for eps in (0.005, 0.01, 0.05):
            _sweep_point(sweep, f"eps={eps}",
                         lambda: X.pile_fill(pile_model, scale=args.pile_scale, duration=args.fill_time, dt_red=args.dt_red,
                            eps=eps, seed=args.seed, reuse_resolved=args.reuse_resolved))
        for m in args.sweep_models:
            _sweep_point(sweep, f"model={m}",
                         lambda: X.pile_discharge(m, scale=args.pile_scale, j=args.outlet_velocity, duration=args.discharge_time,
                                 dt_red=args.dt_red, seed=args.seed))
    done = {r.name for r in results}  # a sweep needs its experiment's own run (not a failed one)
    if args.sweep and "heldout-pile" in done:
        # the levers on the held-out profiles: the reduced step, the advection's CFL number and any
        # --sweep-models (each resolved profile run is done once and reused)
        for dt, cfl in ((0.05, 0.3), (0.17, 0.3), (0.5, 0.3), (1.0, 0.3), (0.17, 1.0)):
            _sweep_point(sweep, f"heldout-pile dt_red={dt} cfl={cfl}",
                         lambda: H.heldout_pile(pile_model, k=args.profiles, profile_seed=args.seed, scale=args.pile_scale,
                               duration=args.heldout_time, dt_red=dt, cfl=cfl, seed=args.state_seed,
                               state=args.pile_state, outlet_boundary=ob))
        # the packing lever: the field made divergence-free over the occupied voxels; the same with
        # the walls closed; and with the outflow through the bottom set by the outlet's piston
        for fc, label in (("divergence-free", "divergence-free field"),
                          ("divergence-free-walls", "divergence-free field, walls closed"),
                          ("divergence-free-outlet", "divergence-free field, walls closed, piston outflow")):
            _sweep_point(sweep, f"heldout-pile dt_red={args.dt_red} {label}",
                         lambda: H.heldout_pile(pile_model, k=args.profiles, profile_seed=args.seed, scale=args.pile_scale,
                               duration=args.heldout_time, dt_red=args.dt_red, seed=args.state_seed,
                               state=args.pile_state, field_correction=fc, outlet_boundary=ob))
        # the other packing levers, after each advection: reduced particles kept apart (relax), the
        # gaps under them closed (settle); each unless it is the run's own setting
        for pk_other in ("relax", "settle"):
            if pk_other == pk:
                continue
            _sweep_point(sweep, f"heldout-pile dt_red={args.dt_red} packing {pk_other}",
                         lambda: H.heldout_pile(pile_model, k=args.profiles, profile_seed=args.seed, scale=args.pile_scale,
                               duration=args.heldout_time, dt_red=args.dt_red, seed=args.state_seed,
                               state=args.pile_state, packing=pk_other, outlet_boundary=ob))
        # the outlet's boundary value: the other setting than the one the experiment used
        other = not next(r for r in results if r.name == "heldout-pile").settings["outlet_boundary"]
        _sweep_point(sweep, f"heldout-pile dt_red={args.dt_red} outlet boundary {'on' if other else 'off'}",
                     lambda: H.heldout_pile(pile_model, k=args.profiles, profile_seed=args.seed, scale=args.pile_scale,
                           duration=args.heldout_time, dt_red=args.dt_red, seed=args.state_seed,
                           state=args.pile_state, outlet_boundary=other))
        for m in args.sweep_models:
            _sweep_point(sweep, f"heldout-pile model={m}",
                         lambda: H.heldout_pile(m, k=args.profiles, profile_seed=args.seed, scale=args.pile_scale,
                               duration=args.heldout_time, dt_red=args.dt_red, seed=args.state_seed,
                               state=args.pile_state, outlet_boundary=ob))
    if args.sweep and "heldout-blade" in done:
        # the blade's levers on the held-out trajectories (one resolved run per profile, reused):
        # the reduced step, the grid's exits and the packing corrections, each against the run's own
        hb = dict(k=args.profiles, profile_seed=args.seed, scale=args.blade_scale, seed=args.state_seed,
                  reuse_resolved=True)
        own = next(r for r in results if r.name == "heldout-blade")
        sweep.append({"setting": f"heldout-blade as run (dt_red={own.settings['dt_red']:.3g}, exits {args.exits})",
                      **own.row()})
        for dt in (1 / 30, 1 / 10):
            _sweep_point(sweep, f"heldout-blade dt_red={dt:.3g}",
                         lambda: H.heldout_blade(blade_model, dt_red=dt, packing=pk, exits=args.exits, **hb))
        other_exits = "release" if args.exits == "freeze" else "freeze"
        _sweep_point(sweep, f"heldout-blade exits {other_exits}",
                     lambda: H.heldout_blade(blade_model, packing=pk, exits=other_exits, **hb))
        for pk_other in ("relax", "settle"):
            if pk_other == pk:
                continue
            _sweep_point(sweep, f"heldout-blade packing {pk_other}",
                         lambda: H.heldout_blade(blade_model, packing=pk_other, exits=args.exits, **hb))
    thr = X.step_throughput(pile_model) if args.throughput else []
    print()
    print(X.table(results))
    if sweep:
        print("\nsweep: speed-up against error")
        for s in sweep:
            if "failed" in s:
                print(f"  {s['setting']:28s} FAILED: {s['failed']}")
                continue
            print(f"  {s['setting']:28s} {s['name']:15s} speed-up {s['speedup']:8.3g}  accuracy {100 * s['accuracy']:6.1f}%")
    for row in thr:
        print(f"reduced step, {row['n']:>8d} particles: {row['ms_per_step']:8.2f} ms/step "
              f"(advect {row['advect_ms_per_step']:.2f} ms, CG {row['cg_ms_per_prediction']:.2f} ms and predict "
              f"{row['predict_ms_per_prediction']:.2f} ms per prediction)")
    write(sweep=sweep, throughput=thr)
    plots = []
    if can_plot:
        plot_dir = args.plots or out.parent / (out.stem + "-plots")
        if sweep:
            print(f"sweep plot: {X.plot_sweep(sweep, Path(plot_dir) / 'sweep.png')}")
        plots = X.plot([r for r in results if not isinstance(r, H.ProfilesResult)], plot_dir)
        for r in results:
            if isinstance(r, H.ProfilesResult):
                plots += H.plot_profiles_result(r, plot_dir)
    print(f"\nwrote {out} and {len(plots)} plots")
    if args.synthetic:
        print("NOTE: synthetic models -- the accuracy numbers only check the machinery.")
    bad_points = [f"sweep point {s['setting']} ({s['failed']})" for s in sweep if "failed" in s]
    if failed or bad_points:
        print("FAILED: " + "; ".join([f"{f['name']} ({f['error']})" for f in failed] + bad_points), flush=True)
        return 1
    return 0


def _run_experiment(name: str, args, pile_model, blade_model, twin_seed, ob, pk, pk_paper):
    """Run the built-in experiment ``name`` of ``granrom bench rom`` and return its result."""
    from granrom.core import experiments as X
    from granrom.core.experiments import heldout as H

    if name == "pile-discharge":
        return X.pile_discharge(pile_model, scale=args.pile_scale, j=args.outlet_velocity,
                                duration=args.discharge_time, dt_red=args.dt_red, seed=args.seed,
                                outlet_boundary=ob)
    elif name == "pile-fill":
        return X.pile_fill(pile_model, scale=args.pile_scale, duration=args.fill_time,
                           dt_red=args.dt_red, seed=args.seed, reuse_resolved=args.reuse_resolved,
                           field_correction=args.field_correction, eps=args.eps, twin_seed=twin_seed,
                           progress=True, interleave=not args.sequential, outlet_boundary=ob,
                           packing=pk,
                           **({} if args.surface_depth is None else {"surface_depth": args.surface_depth}))
    elif name == "blade":
        return X.blade(blade_model, scale=args.blade_scale, duration=args.blade_time, seed=args.seed,
                       progress=True, exits=args.exits)
    elif name == "heldout-pile":
        return H.heldout_pile(pile_model, k=args.profiles, profile_seed=args.seed, scale=args.pile_scale,
                              duration=args.heldout_time, dt_red=args.dt_red, seed=args.state_seed,
                              state=args.pile_state, progress=True,
                              field_correction=args.field_correction, noise_floor=args.noise_floor,
                              outlet_boundary=ob, packing=pk)
    elif name == "heldout-blade":
        return H.heldout_blade(blade_model, k=args.profiles, profile_seed=args.seed,
                               scale=args.blade_scale, seed=args.state_seed, progress=True,
                               noise_floor=args.noise_floor, packing=pk, exits=args.exits,
                               reuse_resolved=bool(args.sweep))
    elif name == "pile-fill-paper":
        return X.pile_fill_paper(pile_model, duration=args.fill_time if args.fill_time != 40.0 else None,
                                 dt_red=args.dt_red, seed=args.seed, reuse_resolved=args.reuse_resolved,
                                 field_correction=args.field_correction, eps=args.eps,
                                 surface_depth=args.surface_depth, twin_seed=twin_seed, progress=True,
                                 interleave=not args.sequential, outlet_boundary=ob,
                                 packing=pk_paper)
    elif name == "blade-paper":
        beds = [int(b) for b in str(args.beds).split(",") if b.strip()]
        return X.blade_paper(blade_model, beds=beds, duration=args.blade_time, progress=True)
    else:
        raise ValueError(f"unknown experiment {name!r}; known: {', '.join(X.EXPERIMENTS)}")


def _plots_available() -> bool:
    """matplotlib (the ``plot`` extra) is importable: without it the bench writes its JSON and
    skips the plots instead of failing after the runs."""
    import importlib.util

    return importlib.util.find_spec("matplotlib") is not None


KNOWN = ("pile-discharge", "pile-fill", "blade", "heldout-pile", "heldout-blade", "pile-fill-paper", "blade-paper")
DEFAULT = ("pile-discharge", "pile-fill", "blade")


def _experiment_names(given, with_profiles: bool) -> list[str]:
    """``--experiments`` split on spaces and commas, checked; the default without it."""
    from granrom.core.experiments.common import EXPERIMENTS

    if not given:
        return [] if with_profiles else list(DEFAULT)
    names = [n.strip() for item in given for n in item.split(",") if n.strip()]
    known = list(dict.fromkeys(list(KNOWN) + list(EXPERIMENTS)))
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown experiment(s) {bad}; known: {known}")
    return list(dict.fromkeys(names))


def _user_profiles(items, interp) -> list[tuple[str, object]]:
    """(scene, profile) of each ``--profile``: blade if it has blade controls, else pile."""
    from granrom.core.profiles import check_scene_controls, load_profile

    out = []
    for it in items:
        p = load_profile(it, interp=interp)
        scene = "blade" if any(n.startswith("blade_") for n in p.names) else "pile"
        check_scene_controls(p, scene)
        out.append((scene, p))
    return out


def _sweep_point(sweep: list, setting: str, run) -> None:
    """One ``--sweep`` point: ``run()`` (an experiment) appended as ``{"setting", **row}``; a
    numerical failure (non-finite state, a particle faster than the skin) is appended as
    ``{"setting", "failed": message}`` and the sweep goes on with its other points."""
    from granrom.core.dem.timestep import UnstableTimeStepError

    try:
        r = run()
    except (UnstableTimeStepError, FloatingPointError) as e:
        msg = f"{type(e).__name__}: {e}"
        print(f"sweep point {setting}: FAILED ({msg}); going on with the other points", flush=True)
        sweep.append({"setting": setting, "failed": msg})
        return
    sweep.append({"setting": setting, **r.row()})


def _shipped(scene: str, scale: float | None = None):
    """The newest shipped ``<scene>*.h5`` trained at ``scale`` (default 0.25, the shipped small
    scenes; else the newest of any scale), or None. The folder is ``$GRANROM_MODELS_DIR`` or the
    ``granrom.models`` package (the repository's ``models/``), as ``granrom serve`` uses."""
    import math
    import os
    import re
    from pathlib import Path

    from granrom.core.rom.modelfile import ModelFileError, read_model_scale

    root = os.environ.get("GRANROM_MODELS_DIR")
    if root:
        root = Path(root).expanduser()
    else:
        try:
            from importlib.resources import files

            root = files("granrom.models")
        except ModuleNotFoundError:
            root = None
        if not isinstance(root, Path):
            import granrom.core as core

            root = Path(core.__file__).resolve().parent.parent / "models"
    if not root.is_dir():
        return None

    def key(path):
        return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.findall(r"\d+|\D+", path.name))

    files_ = sorted(root.glob(f"{scene}*.h5"), key=key)
    if not files_:
        return None
    want = 0.25 if scale is None else float(scale)

    def sc(f):
        try:
            return read_model_scale(f)
        except ModelFileError:
            return None

    match = [f for f in files_ if sc(f) is not None and math.isclose(sc(f), want, rel_tol=1e-9)]
    return str(match[-1] if match else files_[-1])


def _scale_for(scene: str, model, given: float | None, fallback: float) -> float:
    """The scene scale: the model file's (a different ``--SCENE-scale`` is an error), else the
    given one, else ``fallback``."""
    from granrom.core.experiments.heldout import model_scale

    ms = model_scale(model) if model is not None else None
    if ms is None:
        return float(given if given is not None else fallback)
    if given is not None and abs(float(given) - ms) > 1e-9:
        raise ValueError(f"--{scene}-scale {given:g} does not match the {scene} model {model}, trained at scale "
                         f"{ms:g}: drop --{scene}-scale or give a model trained at {given:g}")
    return ms


def _print_extra(r) -> None:
    ex = r.extrapolation or {}
    fl = r.extra.get("accuracy_floor")
    if fl is not None:
        print(f"  resolved twin (scene seed {r.extra['floor']['twin_seed']}): accuracy {100 * fl:.1f}% "
              f"(model {100 * r.accuracy:.1f}%)", flush=True)
    if ex.get("predictions"):
        print(f"  {r.name}: {ex.get('extrapolating', 0)} of {ex['predictions']} predictions extrapolated "
              f"({100 * (ex.get('fraction') or 0):.0f}%; controls outside the envelope: {ex.get('outside_controls', 0)}, "
              f"unseen voxels: {ex.get('unseen_voxels', 0)})", flush=True)
    summ = getattr(r, "summary", None)
    if summ:
        keys = ("speedup_cpu", "exit_mad_over_mean_exit", "exit_mad_over_discharge_duration", "E_v", "E_v_weighted",
                "force_rel_error", "force_rel_error_reduced")
        print("  " + ", ".join(f"{k} {summ[k]:.3g}" for k in keys if summ.get(k) is not None), flush=True)
        if summ.get("accuracy_floor") is not None:
            def g(x):
                return "n/a" if x is None else f"{x:.3g}"

            other = (f"fx error {g(summ.get('force_rel_error_floor'))} (model {g(summ.get('force_rel_error'))})"
                     if "force_rel_error_floor" in summ else
                     f"exit MAD / mean exit {g(summ.get('exit_mad_over_mean_exit_floor'))} "
                     f"(model {g(summ.get('exit_mad_over_mean_exit'))})")
            print(f"  resolved twin (positions moved by {summ['noise_floor_perturbation_m']:g} m): accuracy "
                  f"{100 * summ['accuracy_floor']:.1f}% (model {100 * r.accuracy:.1f}%), {other}", flush=True)


def register(tree) -> None:
    tree.add("bench", "rom", help="reduced / adaptive DEM against resolved DEM (paper Table 1) with errors",
             configure=_configure, handler=_handler)
