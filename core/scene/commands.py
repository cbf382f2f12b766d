"""``granrom simulate SCENE``: run a scene with resolved DEM, write snapshots, print a summary.

For the pile the summary includes the discharge rate (kg/s) per second and whether it is
roughly constant while the pile is high (Beverloo); for the blade, the reaction force.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from granrom.core.cli import CommandTree


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="pile, blade, or a .json/.toml spec file")
    p.add_argument("--spec", help="spec file (overrides SCENE's built-in numbers)")
    p.add_argument("--scale", type=float, default=None, help="scene scale (see docs/scenes.md)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default 10, or the --profile's duration)")
    p.add_argument("--out", help="HDF5 snapshot file")
    p.add_argument("--snapshot-every", type=float, default=0.1, help="snapshot period, s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--control", action="append", default=[], metavar="NAME=VALUE",
                   help="set a control (pile: outlet_velocity, emitter_rate, emitter_x; blade: blade_velocity, "
                        "blade_vertical_velocity); for the blade, a control replaces the standard trajectory")
    p.add_argument("--profile", default=None, metavar="FILE",
                   help="controls over time: a CSV or JSON profile (docs/profiles.md) or a built-in name "
                        "(granrom profiles list); pile: set every 1/60 s; blade: the blade's prescribed velocities "
                        "(replaces the standard trajectory)")
    p.add_argument("--interp", choices=("linear", "previous", "step"), default=None,
                   help="interpolation of the --profile file (default: what the file states, else linear)")
    p.add_argument("--initial", default=None,
                   help="pile: 'filled' (default, cached fill), 'empty' or a state file; blade: a state file")
    p.add_argument("--depth", type=float, default=None, help="blade: start at this cutting depth (m), at start_x")
    p.add_argument("--json", help="write the summary as JSON to this file")
    p.add_argument("--no-progress", action="store_true")


def _parse_controls(items: list[str]) -> dict[str, float]:
    out = {}
    for it in items:
        if "=" not in it:
            raise ValueError(f"--control expects NAME=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise ValueError(f"--control {k}: {v!r} is not a number") from None
    return out


def run_simulate(args: argparse.Namespace) -> dict:
    """Run the command; returns the summary dict."""
    from granrom.core.dem.operations import EveryTime
    from granrom.core.scene.discharge import analyse_discharge, beverloo_slot_rate, piston_rate
    from granrom.core.scene.pile_state import pile_state
    from granrom.core.scene.scene import build_blade, build_scene
    from granrom.core.scene.spec import PileSpec, load_scene_spec, spec_to_json

    controls = _parse_controls(args.control)
    spec = load_scene_spec(args.spec or args.scene, scale=args.scale)
    if args.spec and args.scene in ("pile", "blade") and spec.scene != args.scene:
        raise ValueError(f"--spec is a {spec.scene!r} spec but SCENE is {args.scene!r}")
    profile = None
    if getattr(args, "profile", None):
        from granrom.core.profiles import load_profile

        profile = load_profile(args.profile, scene=spec, interp=getattr(args, "interp", None), scale=spec.scale)
        if spec.scene == "blade" and (controls or args.depth is not None):
            raise ValueError("blade: --profile prescribes the blade's velocities; drop --control/--depth")
    if args.duration is None:
        args.duration = profile.duration if profile is not None and profile.duration > 0 else 10.0
    if args.duration <= 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    progress = not args.no_progress
    if isinstance(spec, PileSpec):
        init = args.initial or "filled"
        if init == "empty":
            scene = build_scene(spec, seed=args.seed)
        else:
            path = pile_state(spec, seed=args.seed, progress=progress) if init == "filled" else Path(init)
            scene = build_scene(spec, seed=args.seed, state=path)
        if profile is not None:
            controls.update(profile.at(0.0))
        controls.setdefault("outlet_velocity", spec.outlet_velocity_max)
    else:
        traj = None if (controls or args.depth is not None) else "standard"
        if profile is not None:
            traj = profile
        if args.initial:
            scene = build_scene(spec, seed=args.seed, state=args.initial, trajectory=traj)
        else:
            scene = build_blade(spec, seed=args.seed, trajectory=traj)
        if args.depth is not None:
            scene.place_blade(spec.start_x, args.depth)
    scene.set_controls(controls)
    sim = scene.sim
    if args.out:
        from granrom.core.dem.snapshot import SnapshotWriter

        attrs = {"scene": spec.scene, "scale": float(spec.scale), "seed": int(args.seed), "scene_spec": spec_to_json(spec)}
        writer = SnapshotWriter(args.out, EveryTime(args.snapshot_every, start=sim.t + args.snapshot_every),
                                controls=lambda s: _control_record(scene), attrs=attrs)
        writer.act(sim)
        sim.add_operation(writer)
    n0 = sim.particles.n
    m0 = scene.particle_mass_in_domain() if spec.scene == "pile" else None
    t_start, steps0 = sim.t, sim.step_count
    total = max(1, int(round(args.duration / sim.dt)))
    chunk = max(1, int(round(min(0.05 if profile is None or spec.scene != "pile" else 1 / 60, args.duration) / sim.dt)))
    particle_steps = 0
    forces = []
    mass_log = []
    wall0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="step", desc=f"simulate {spec.scene}")
    done = 0
    while done < total:
        k = min(chunk, total - done)
        if profile is not None and spec.scene == "pile":
            scene.set_controls(profile.at(sim.t - t_start))
        n_before = sim.particles.n
        sim.step(k)
        done += k
        particle_steps += k * 0.5 * (n_before + sim.particles.n)
        if spec.scene == "blade":
            forces.append((sim.t, *scene.forces().tolist(), scene.depth))
        else:
            mass_log.append((sim.t, scene.particle_mass_in_domain()))
        if bar is not None:
            bar.update(k)
            bar.set_postfix(n=sim.particles.n, t=f"{sim.t - t_start:.2f}s", refresh=False)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - wall0
    steps = sim.step_count - steps0
    summary = {"scene": spec.scene, "scale": spec.scale, "seed": args.seed, "duration_s": args.duration,
               "dt_s": sim.dt, "steps": steps, "particles_start": n0, "particles_end": sim.particles.n,
               "wall_time_s": wall, "particle_steps_per_s": particle_steps / wall if wall > 0 else None,
               "controls": dict(scene.controls), "out": args.out,
               "profile": profile.name if profile is not None else None}
    print(f"\n{spec.scene} (scale {spec.scale:g}): {n0} -> {sim.particles.n} particles, {steps} steps of "
          f"{sim.dt:.3g} s, wall {wall:.1f} s, {summary['particle_steps_per_s'] or 0:.3g} particle-steps/s")
    if spec.scene == "pile":
        summary.update(_pile_summary(scene, spec, t_start, m0, mass_log, analyse_discharge, piston_rate, beverloo_slot_rate))
    else:
        summary.update(_blade_summary(forces, spec))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2, default=float))
    return summary


def _control_record(scene) -> dict[str, float]:
    """Controls to store with a snapshot: the set values, or the blade's actual velocity."""
    if getattr(scene, "driver", None) is not None:
        v = scene.sim.bodies.velocity[scene.body]
        return {"blade_velocity": float(v[0]), "blade_vertical_velocity": float(v[2])}
    return dict(scene.controls)


def _pile_summary(scene, spec, t_start, m0, mass_log, analyse_discharge, piston_rate, beverloo_slot_rate) -> dict:
    out = scene.outlet
    j = scene.controls["outlet_velocity"]
    t_end = scene.sim.t
    # the pile is "high" while more than 30% of the starting mass is left; removal lags the
    # outlet plane by the sink depth / j, so the window starts after the first removal
    # (the particles already in the outlet slot at the start leave first, compacted: skip 0.5 s)
    t_first = out.log_t[0] + 0.5 if out.log_t else t_end
    t_low = next((t for t, m in mass_log if m < 0.3 * m0), t_end) if m0 else t_end
    lag = abs(spec.sink_z) / j if j > 0 else 0.0
    t1 = min(t_end, t_low + lag)
    res = {"exited": out.count_out, "mass_out_kg": out.mass_out, "mass_start_kg": m0}
    if t1 - t_first < 1.0:
        print(f"discharge: {out.count_out} particles ({out.mass_out:.1f} kg) left; too short a discharge to check the rate")
        return res | {"discharge": None}
    rep = analyse_discharge(out.log_t, out.log_mass, t_first, t1, bin_s=min(1.0, (t1 - t_first) / 3))
    rho_b = 0.6 * spec.material.density
    d_mean = float(sum(f * d for f, d in zip(spec.mass_fractions, spec.diameters)))
    piston = piston_rate(rho_b, spec.outlet_width_eff, spec.depth_eff, j)
    bev = beverloo_slot_rate(rho_b, spec.outlet_width_eff, spec.depth_eff, d_mean)
    print(f"discharge rate (outlet j = {j:g} m/s), {t_first - t_start:.2f}-{t1 - t_start:.2f} s while the pile is high:")
    print("   t (s)   rate (kg/s)")
    for tc, r in zip(rep.t, rep.rate):
        print(f"  {tc - t_start:6.2f}  {r:10.1f}")
    const = bool(rep.cv < 0.2) if rep.cv == rep.cv else False
    print(f"  mean {rep.mean_rate:.1f} kg/s, variation (std/mean) {rep.cv:.2f} -> "
          f"{'roughly constant (Beverloo)' if const else 'NOT constant'}; piston estimate rho_b W D j = {piston:.1f} kg/s, "
          f"free-flow slot Beverloo = {bev:.1f} kg/s")
    return res | {"discharge": {"t": (rep.t - t_start).tolist(), "rate_kg_s": rep.rate.tolist(), "mean_kg_s": rep.mean_rate,
                                "cv": rep.cv, "constant": const, "piston_kg_s": piston, "beverloo_slot_kg_s": bev}}


def _blade_summary(forces, spec) -> dict:
    import numpy as np

    if not forces:
        return {"force": None}
    a = np.asarray(forces)
    print(f"blade reaction (mass {spec.blade_mass:g} kg, weight {spec.blade_mass * 9.81:.0f} N), means per 0.5 s:")
    print("   t (s)   depth (m)     fx (N)     fy (N)     fz (N)")
    edges = np.arange(a[0, 0] - 0.05, a[-1, 0] + 0.5, 0.5)
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (a[:, 0] > lo) & (a[:, 0] <= hi)
        if m.any():
            fx, fy, fz, dep = a[m, 1:5].mean(0)
            print(f"  {hi:6.2f}  {dep:9.3f}  {fx:9.1f}  {fy:9.1f}  {fz:9.1f}")
    return {"force": {"t": a[:, 0].tolist(), "fx": a[:, 1].tolist(), "fy": a[:, 2].tolist(), "fz": a[:, 3].tolist(),
                      "depth": a[:, 4].tolist()}}


def _handle(args: argparse.Namespace) -> int:
    run_simulate(args)
    return 0


def register(tree: CommandTree) -> None:
    tree.add("simulate", help="run a scene (pile, blade) with resolved DEM: snapshots to HDF5 and a summary",
             configure=_configure, handler=_handle)
