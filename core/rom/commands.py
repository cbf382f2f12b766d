"""CLI: ``granrom train`` (ridge training + model file + report) and ``granrom bench predictor``."""
from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from granrom.core.cli import CommandTree, parse_assignments


def _floats(s: str) -> list[float]:
    try:
        vals = [float(x) for x in s.replace(" ", "").split(",") if x]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}") from exc
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one number")
    return vals


def _configure_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="scene name stored in the model (pile, blade, ...)")
    p.add_argument("--data", required=True, help="sample file or directory of sample files (granrom.core.samples)")
    p.add_argument("--out", required=True, help="model file to write, e.g. models/pile-1.h5")
    p.add_argument("--alphas", type=_floats, default=None,
                   help="comma-separated ridge penalties (default: 1e-3..1e3 at half decades)")
    p.add_argument("--report", default=None, help="directory for report.md and sweep.png")
    p.add_argument("--seed", type=int, default=0, help="seed of the 80/20 split by run")
    p.add_argument("--test-size", type=float, default=0.2, help="fraction of runs held out (default 0.2)")
    p.add_argument("--v0", type=float, default=None,
                   help="characteristic speed of E_v, m/s (default: max |control in m/s| in the envelope)")
    p.add_argument("--constant", choices=("auto", "yes", "no"), default="auto",
                   help="append a constant to the controls (auto: yes when the data has forces)")
    p.add_argument("--threshold", type=float, default=None,
                   help="occupancy threshold, kg/m^3 (default: the dataset's, else 0)")
    p.add_argument("--form", choices=("auto", "full", "lowrank", "both"), default="auto",
                   help="velocity coefficients stored: auto = both if the full matrix <= 20 MiB, else low-rank only")
    p.add_argument("--lowrank-tol", type=float, default=0.005,
                   help="low-rank form: max test R^2 loss vs the full model (negative: no low-rank form)")
    p.add_argument("--max-rank", type=int, default=None,
                   help="cap on the low-rank rank (file size ~ 4 r (3 nv + p) bytes)")
    p.add_argument("--no-force", action="store_true", help="do not train the force model")
    p.add_argument("--fill-density", default=None, metavar="RHO|auto",
                   help="add fill features phi = min(P / RHO, 1) (kg/m^3; auto: 0.6 x the scene's material "
                        "density at the dataset's scale); default: the paper's occupancy features only")
    p.add_argument("--prior", default=None, metavar="MODEL",
                   help="start from this model's coefficients (same grid, controls and features, e.g. one "
                        "widened from a narrower blade by `granrom widen`): ridge on the residual, so the "
                        "penalty shrinks toward the prior instead of toward zero")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _fill_density(value: str | None, scene: str, attrs: dict) -> float:
    """``--fill-density``: a number (kg/m^3), ``auto`` or None (0: no fill features)."""
    if value is None:
        return 0.0
    if str(value).lower() == "auto":
        from granrom.core.scene.spec import load_scene_spec

        try:
            scale = float(attrs.get("scale"))
        except (TypeError, ValueError):
            raise SystemExit("--fill-density auto needs the dataset's scene scale (attribute 'scale'); "
                             "give the density in kg/m^3") from None
        return 0.6 * float(load_scene_spec(scene, scale=scale).material.density)
    try:
        rho = float(value)
    except ValueError:
        raise SystemExit(f"--fill-density must be a density in kg/m^3 or 'auto', got {value!r}") from None
    if not (np.isfinite(rho) and rho > 0):
        raise SystemExit(f"--fill-density must be finite and > 0 kg/m^3, got {value!r}")
    return rho


def _train(args: argparse.Namespace) -> int:
    from granrom.core import samples as dataset
    from granrom.core.rom.modelfile import save_model
    from granrom.core.rom.report import write_report
    from granrom.core.rom.train import DEFAULT_ALPHAS, train_model

    t0 = time.perf_counter()
    data = Path(args.data)
    if not data.exists():
        raise FileNotFoundError(f"no dataset at {data}")
    samples = dataset.read_samples(data)
    threshold = args.threshold
    if threshold is None:
        threshold = float((samples.attrs or {}).get("occupancy_threshold", 0.0) or 0.0)
    add_constant = None if args.constant == "auto" else args.constant == "yes"
    cmd = "granrom " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    extra = {"command": cmd, "data_path": str(data)}
    try:
        extra["dataset_hash"] = dataset.dataset_hash(data)
        extra["dataset_hash_method"] = "granrom.core.samples.dataset_hash(path)"
    except Exception as exc:  # the in-memory array hash of train.dataset_hash stays
        extra["dataset_hash_note"] = f"file hash unavailable ({exc}); array hash used"
    prior = None
    if args.prior:
        from granrom.core.rom.modelfile import load_model

        prior = load_model(args.prior, expect_scene=args.scene)
        extra["prior_model"] = str(args.prior)
    res = train_model(samples, args.scene, alphas=args.alphas or DEFAULT_ALPHAS, test_size=args.test_size,
                      seed=args.seed, add_constant=add_constant, occupancy_threshold=threshold, v0=args.v0,
                      lowrank_tol=None if args.lowrank_tol < 0 else args.lowrank_tol, form=args.form,
                      max_rank=args.max_rank, train_force=not args.no_force, progress=not args.no_progress,
                      fill_density=_fill_density(args.fill_density, args.scene, dict(samples.attrs or {})),
                      extra_provenance=extra, prior=prior)
    out = save_model(args.out, res.model)
    m = res.model
    v = m.velocity.scores
    print(f"{m.scene}: {m.provenance['n_samples']} samples / {m.provenance['n_runs']} runs; "
          f"alpha={m.velocity.alpha:g} train R^2={v['train_r2']:.4f} test R^2={v['test_r2']:.4f} "
          f"test E_v={v['test_velocity_error']:.4f} (v0={m.v0:g} m/s)")
    if m.velocity.rank is not None:
        print(f"  low-rank: rank {m.velocity.rank}, test R^2={v['lowrank_test_r2']:.4f}")
    if m.force is not None:
        f = m.force.scores
        print(f"  force: alpha={m.force.alpha:g} train R^2={f['train_r2']:.4f} test R^2={f['test_r2']:.4f} "
              "rel. err " + ", ".join(f"{n}={x:.3f}" for n, x in zip(m.force_names,
                                                                       f["test_relative_error_per_component"])))
    for n in res.notes:
        print(f"  note: {n}")
    print(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB) in {time.perf_counter() - t0:.1f} s")
    if args.report:
        md = write_report(res, args.report, model_path=out, command=cmd)
        print(f"wrote {md} and {md.parent / 'sweep.png'}")
    return 0


# ------------------------------------------------------------------------------------- bench
def _configure_bench(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", default=None, help="write the results as JSON to this file")
    p.add_argument("--models", default="models", help="folder with shipped models (pile*.h5, blade*.h5)")
    p.add_argument("--repeats", type=int, default=300, help="predictions timed per case")
    p.add_argument("--synthetic", action="store_true", help="always use synthetic models")
    p.add_argument("--flips", type=int, default=8,
                   help="steady mode: voxels whose occupancy flips between consecutive predictions")


def _find_model(folder: Path, scene: str) -> Path | None:
    from granrom.core.rom.modelfile import ModelFileError, read_model_attrs

    for path in sorted(folder.glob("*.h5")):
        try:
            if read_model_attrs(path).get("scene") == scene:
                return path
        except ModelFileError:
            continue
    return None


def _bench(args: argparse.Namespace) -> int:
    import tempfile

    import numpy as np

    from granrom.core.jitflags import set_num_threads
    from granrom.core.rom.modelfile import load_model
    from granrom.core.rom.predictor import Predictor

    set_num_threads(1)
    cases = []
    tmp = tempfile.TemporaryDirectory(prefix="granrom-bench-")
    with tmp:
        for scene in ("pile", "blade"):
            path = None if args.synthetic else _find_model(Path(args.models), scene)
            source = str(path) if path else "synthetic"
            if path is None:
                from granrom.core.rom.train import scene_grid, train_synthetic_model

                t0 = time.perf_counter()
                n_runs = 40 if scene == "pile" else 20
                path = train_synthetic_model(Path(tmp.name) / f"{scene}.h5", scene=scene,
                                             grid=scene_grid(scene, "full"), n_runs=n_runs, samples_per_run=15,
                                             alphas=(1e-2, 1e-1, 1.0), form="both")
                print(f"{scene}: no shipped model in {args.models}/, trained a synthetic one on the paper's grid "
                      f"in {time.perf_counter() - t0:.1f} s")
            model = load_model(path)
            occ = np.asarray(model.envelope.occupancy_frequency) >= 0.5
            ctrl = 0.5 * (np.asarray(model.envelope.control_min) + np.asarray(model.envelope.control_max))
            forms = [f for f in ("full", "lowrank") if (f == "full" and model.velocity.coef is not None)
                     or (f == "lowrank" and model.velocity.rank is not None)]
            rng = np.random.default_rng(0)
            for form in forms:
                for mode in ("cold", "steady"):
                    pred = Predictor(model, form=form, incremental=(mode == "steady"))
                    pred.warmup()
                    o = occ.copy()
                    flips = [rng.choice(model.n_voxels, size=args.flips, replace=False) for _ in range(16)]
                    times = np.empty(args.repeats)
                    for i in range(args.repeats + 10):
                        if mode == "steady":
                            f = flips[i % 16]
                            o[f] = ~o[f]
                        t0 = time.perf_counter()
                        pred.predict(o, ctrl)
                        if i >= 10:
                            times[i - 10] = time.perf_counter() - t0
                    ms = 1e3 * float(np.median(times))
                    summed = int(occ.sum()) if mode == "cold" else args.flips
                    cases.append(dict(model=f"{scene}/{form}/{mode}", scene=scene, form=form, mode=mode,
                                      source=source, n_voxels=model.n_voxels, n_occupied=int(occ.sum()),
                                      flipped_per_call=0 if mode == "cold" else args.flips,
                                      n_controls=model.n_controls, rank=pred.rank, has_force=pred.has_force,
                                      ms_per_predict=ms, ms_p95=1e3 * float(np.percentile(times, 95)),
                                      gflops=pred.flops_per_predict(summed) / (ms * 1e-3) / 1e9))
    print(f"{'model':<22}{'source':<12}{'voxels':>7}{'occ':>6}{'rank':>6}{'ms/predict':>12}{'p95 ms':>9}{'GFLOP/s':>9}")
    for c in cases:
        src = "synthetic" if c["source"] == "synthetic" else "shipped"
        print(f"{c['model']:<22}{src:<12}{c['n_voxels']:>7}{c['n_occupied']:>6}{str(c['rank'] or '-'):>6}"
              f"{c['ms_per_predict']:>12.4f}{c['ms_p95']:>9.4f}{c['gflops']:>9.2f}")
    print("cold: sums rebuilt from every occupied voxel; steady: incremental update after "
          f"{args.flips} voxels flipped (a time-stepping loop); single thread; median of {args.repeats}")
    for mode in ("cold", "steady"):
        pile = [c["ms_per_predict"] for c in cases if c["scene"] == "pile" and c["mode"] == mode]
        best = min(pile) if pile else float("nan")
        print(f"target < 0.5 ms per prediction on one core, pile grid, {mode}: best {best:.4f} ms "
              f"({'met' if best < 0.5 else 'NOT met'})")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"cases": cases, "target_ms_pile": 0.5, "threads": 1,
                                               "flips": args.flips, "repeats": args.repeats}, indent=2))
        print(f"wrote {args.json}")
    return 0


def _configure_widen(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="a one-column blade model file (e.g. models/blade-5.h5)")
    p.add_argument("--scale", type=float, required=True, help="the wider blade scene's scale (1: the 1.6 m blade)")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="blade scene spec fields of the target scene (e.g. bed_front_margin=2.5)")
    p.add_argument("--out", required=True, help="model file to write")


def _widen(args: argparse.Namespace) -> int:
    from granrom.core.rom.modelfile import load_model, save_model
    from granrom.core.rom.train.widen import widen_blade_model
    from granrom.core.scene.spec import load_scene_spec

    src = load_model(args.model, expect_scene="blade")
    spec = load_scene_spec("blade", scale=args.scale, **parse_assignments(args.set))
    wide = widen_blade_model(src, spec)
    wide.provenance["command"] = "granrom " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    out = save_model(args.out, wide)
    w = json.loads(wide.provenance["widened_velocity_weights"])
    f = json.loads(wide.provenance["widened_force_weights"])
    print(f"{args.model} ({src.grid.shape}) -> {out} ({wide.grid.shape}, scale {spec.scale:g}); "
          f"velocity weights per column {[round(x, 3) for x in w]}, force weights {[round(x, 3) for x in f]}")
    return 0


def register(tree: CommandTree) -> None:
    tree.add("widen", help="widen a one-column blade model to a wider blade (applied per column across it)",
             configure=_configure_widen, handler=_widen)
    tree.add("train", help="train the ridge velocity (and force) model from samples; write a model file and report",
             configure=_configure_train, handler=_train)
    tree.add("bench", "predictor", help="time one prediction of the pile- and blade-sized models (full, low-rank)",
             configure=_configure_bench, handler=_bench)
