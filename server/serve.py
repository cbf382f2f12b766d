"""``granrom serve`` (registered by granrom.server.commands); the shipped models are found by
:mod:`granrom.server.shipped`."""
from __future__ import annotations

import argparse

from granrom.server.shipped import (DEFAULT_SCALE, shipped_model, shipped_models,  # noqa: F401 (imported from here)
                                    shipped_state)


def _configure_serve(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="settings file (JSON or TOML; keys as the GRANROM_* settings)")
    p.add_argument("--scene", choices=("pile", "blade"), help="scene (default pile)")
    p.add_argument("--scale", type=float, help="scene scale (default: the quickest shipped model's, 0.25); "
                   "picks the shipped model trained at this scale and refuses a model trained at another")
    p.add_argument("--model", help="model file to register and activate (default: the registry's active "
                   "model, else the newest shipped <scene>*.h5; GRANROM_MODELS_DIR replaces the shipped folder)")
    p.add_argument("--model-dir", help="model registry directory")
    p.add_argument("--mode", choices=("predict", "reduced", "adaptive"),
                   help="runtime mode (default reduced: the model's scene, fully reduced)")
    p.add_argument("--host", help="REST host (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="REST port (default 8000)")
    p.add_argument("--token", help="bearer token for state-changing calls (or GRANROM_TOKEN)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--zenoh-listen", action="append", metavar="EP",
                   help="zenoh peer listen endpoint (default tcp/127.0.0.1:7447; repeatable)")
    g.add_argument("--zenoh-connect", action="append", metavar="EP",
                   help="connect as a zenoh client to this router endpoint (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config to start from (authentication, "
                   "access control, TLS; docs/security.md)")
    p.add_argument("--instance", help="key prefix instance: granrom/<instance>/...")
    p.add_argument("--rate", type=float, help="loop rate, Hz (default 60)")
    p.add_argument("--lockstep", action="store_true", default=None,
                   help="time advances only on step requests (REST POST /scene/step, zenoh q/step)")
    p.add_argument("--log-level", default="info")


def _config_sets(path, key: str) -> bool:
    if not path:
        return False
    import json
    import tomllib
    from pathlib import Path

    text = Path(path).read_text()
    data = tomllib.loads(text) if str(path).endswith(".toml") else json.loads(text)
    return isinstance(data, dict) and key in data


def service_settings(args: argparse.Namespace):
    """The :class:`~granrom.server.settings.Settings` that ``granrom serve`` runs with for ``args``
    (config file, environment, command line, and the command's default mode ``reduced``)."""
    import os

    from granrom.server.settings import Settings

    over = dict(scene=args.scene, model=args.model, model_dir=args.model_dir, mode=args.mode, host=args.host,
                port=args.port, token=args.token, instance=args.instance, rate_hz=args.rate,
                lockstep=args.lockstep, zenoh_config=args.zenoh_config, scene_scale=args.scale)
    if args.zenoh_listen:
        over["zenoh_listen"] = args.zenoh_listen
    if args.zenoh_connect:
        over.update(zenoh_mode="client", zenoh_connect=args.zenoh_connect)
    s = Settings.load(args.config, **over)
    if args.mode is None and "GRANROM_MODE" not in os.environ and not _config_sets(args.config, "mode"):
        s = s.model_copy(update={"mode": "reduced"})  # the command's default: the scene's reduced DEM
    return s


def with_shipped_model(s):
    """``s`` with the shipped model of its scene and scale (and its settled initial state) when no
    model is given and none is active in the registry, or the active one is trained at another
    scale than ``--scale`` asks: (settings, messages for the user)."""
    from granrom.server.registry import Registry

    if s.model is not None:
        return s, []
    reg = Registry(s.model_dir, s.scene)
    act = reg.active
    notes: list[str] = []
    if act is not None:
        if s.scene_scale is None:
            return s, []
        trained = _other_scale(reg.path_of(*act.split("/", 1)), s.scene_scale)
        if trained is None:
            return s, []
        # the scale asked for wins over the registry's active model of another scale
        notes.append(f"the registry's active model {act} is trained at scale {trained:g}, not "
                     f"{float(s.scene_scale):g}: using the shipped one of that scale")
    m = shipped_model(s.scene, scale=s.scene_scale)
    if m is None:
        from granrom.server.shipped import models_dir

        return s, [f"no model given, none active in {s.model_dir} and none shipped in {models_dir()}: the "
                   "service starts with ready=false; upload one (granrom models upload / POST /models) and "
                   "activate it, or pass --model FILE"]
    s = s.model_copy(update={"model": m})
    notes.append(f"using the shipped model {m}")
    state = shipped_state(m)
    if state is not None and s.initial_state is None:
        # a settled resolved-DEM state of the model's training scene (models/README.md)
        s = s.model_copy(update={"initial_state": state})
        notes.append(f"initial state {state}")
    return s, notes


def _other_scale(model_path, scale: float) -> float | None:
    """The scale ``model_path`` was trained at when it records one that is not ``scale``, else None."""
    import math

    from granrom.core.rom.modelfile import read_model_scale

    trained = read_model_scale(model_path)
    if trained is None or math.isclose(trained, float(scale), rel_tol=1e-9):
        return None
    return trained


def check_model_scale(s) -> None:
    """Raise ValueError when ``s.model`` was trained at another scale than ``s.scene_scale``."""
    if s.model is None or s.scene_scale is None:
        return
    trained = _other_scale(s.model, s.scene_scale)
    if trained is not None:
        raise ValueError(f"the model {s.model} was trained at scale {trained:g}, not {s.scene_scale:g}; drop "
                         f"--scale or pass a model trained at scale {s.scene_scale:g}")


def _serve(args: argparse.Namespace) -> int:
    import logging

    import uvicorn

    from granrom.server.api.app import create_app

    s, notes = with_shipped_model(service_settings(args))
    for n in notes:
        print(f"granrom serve: {n}")
    check_model_scale(s)
    logging.basicConfig(level=args.log_level.upper())
    app = create_app(s)
    print(f"granrom serve: scene {s.scene}, REST http://{s.host}:{s.port} (docs at /docs), zenoh {s.zenoh_mode} "
          f"{s.zenoh_listen if s.zenoh_mode == 'peer' else s.zenoh_connect}, keys granrom/{s.instance}/..., "
          f"{'lockstep' if s.lockstep else f'{s.rate_hz:g} Hz'}")
    uvicorn.run(app, host=s.host, port=s.port, workers=1, log_level=args.log_level)
    return 0


def register(tree) -> None:
    tree.add("serve", help="run the real-time service (REST + zenoh + 60 Hz loop)",
             configure=_configure_serve, handler=_serve)
