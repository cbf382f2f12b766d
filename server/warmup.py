"""``granrom warmup``: compile the service's numba kernels into numba's on-disk cache.

Every kernel is compiled with ``cache=True`` (:mod:`granrom.core.jitflags`): its machine code is
written to numba's cache -- a folder per digest of the kernel sources in ``$NUMBA_CACHE_DIR`` if
set, else in ``__pycache__`` of the installed package (a user cache folder when that is not
writable; :func:`granrom.core.jitflags.kernel_cache_dir`) -- and later processes load it instead of
compiling. On a fresh install the first ``granrom serve`` would compile them before it is ready
(tens of seconds); ``granrom warmup`` does that work ahead, with the settings and the model that
``granrom serve`` would use (so the same kernel signatures): it loads the model, builds the
runtime of each mode asked for and runs it for some ticks with and without a sensed surface,
without opening REST or zenoh. Run it again after an upgrade (the cache is keyed on the sources).
"""
from __future__ import annotations

import argparse
import time

MODES = ("predict", "reduced", "adaptive")
SCENES = ("pile", "blade")


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="settings file, as for granrom serve")
    p.add_argument("--scene", choices=SCENES + ("all",),
                   help="scene (default: granrom serve's, pile); all = every scene with a shipped model")
    p.add_argument("--scale", type=float, help="scene scale, as for granrom serve")
    p.add_argument("--model", help="model file (default: the one granrom serve would start with)")
    p.add_argument("--model-dir", help="model registry directory, as for granrom serve")
    p.add_argument("--mode", choices=MODES + ("all",),
                   help="runtime mode (default: granrom serve's, reduced); all = predict, reduced and adaptive")
    p.add_argument("--ticks", type=int, default=20, help="ticks run per mode (default 20)")
    # what granrom serve's settings read but warmup does not use
    p.set_defaults(host=None, port=None, token=None, instance=None, rate=None, lockstep=None, zenoh_config=None,
                   zenoh_listen=None, zenoh_connect=None)


def cache_location() -> str:
    """Where numba writes the cache, for the user."""
    import numba

    d = numba.config.CACHE_DIR
    return d if d else "numba's default (__pycache__ beside the installed granrom sources)"


def warm_runtime(mode: str, model, predictor, settings, ticks: int) -> None:
    """Build the ``mode`` runtime as the service does, warm it up and run ``ticks`` ticks at the
    loop's period: half without, half with a sensed surface (the last output's)."""
    from granrom.server.service import make_runtime

    rt = make_runtime(mode, model, predictor, settings)
    rt.warmup()
    dt = 1.0 / float(settings.rate_hz)
    controls = {n: 0.0 for n in rt.control_names}
    for name in ("outlet_velocity", "blade_velocity"):
        if name in controls:
            controls[name] = 0.1
    out = None
    for i in range(max(int(ticks), 1)):
        sensed = out.surface if (out is not None and i >= ticks // 2) else None
        out = rt.step(dt, controls, sensed)
    rt.reset()


def warm(settings, modes: tuple[str, ...], ticks: int, log=print) -> list[dict]:
    """Compile the kernels of the service under ``settings`` for each of ``modes``: one row per
    mode, ``{"scene", "model", "mode", "seconds"}`` and ``"error"`` for a mode the model cannot
    run (the service would refuse it as well)."""
    from granrom.server.registry import Registry
    from granrom.server.serve import with_shipped_model
    from granrom.server.service import ServiceError, load_predictor

    s, notes = with_shipped_model(settings)
    for n in notes:
        log(f"granrom warmup: {n}")
    path = s.model
    if path is None:
        reg = Registry(s.model_dir, s.scene)
        path = reg.path_of(*reg.active.split("/", 1)) if reg.active is not None else None
    if path is None:
        raise FileNotFoundError(f"no model for the {s.scene} scene: none given, none active, none shipped")
    rows = []
    t0 = time.perf_counter()
    model, predictor = load_predictor(path)
    t_load = time.perf_counter() - t0
    for mode in modes:
        t0 = time.perf_counter()
        row = {"scene": s.scene, "model": str(path), "mode": mode}
        try:
            warm_runtime(mode, model, predictor, s.model_copy(update={"mode": mode}), ticks)
        except (ServiceError, ValueError) as exc:  # a mode this model cannot run: the service refuses it too
            row["error"] = str(exc)
            log(f"granrom warmup: {s.scene} {mode}: not warmed, {exc}")
        sec = time.perf_counter() - t0 + t_load
        t_load = 0.0
        row["seconds"] = round(sec, 2)
        rows.append(row)
        if "error" not in row:
            log(f"granrom warmup: {s.scene} {mode}: {sec:.1f} s ({path})")
    return rows


def _handler(args: argparse.Namespace) -> int:
    from granrom.server.serve import service_settings
    from granrom.server.shipped import shipped_model

    scenes = SCENES if args.scene == "all" else (args.scene,)
    t0 = time.perf_counter()
    rows: list[dict] = []
    for scene in scenes:
        a = argparse.Namespace(**vars(args))
        a.scene = scene
        a.mode = None if args.mode == "all" else args.mode
        s = service_settings(a)
        if args.scene == "all" and s.model is None and shipped_model(s.scene, scale=s.scene_scale) is None:
            continue
        rows += warm(s, MODES if args.mode == "all" else (s.mode,), args.ticks)
    print(f"granrom warmup: done in {time.perf_counter() - t0:.1f} s; numba cache: {cache_location()}")
    return 0 if any("error" not in r for r in rows) else 1


def register(tree) -> None:
    tree.add("warmup", help="compile the service's kernels into numba's on-disk cache, so the first granrom serve "
             "starts in seconds", configure=_configure, handler=_handler)
