"""``granrom serve`` (registered by granrom.server.commands), and where the shipped models are."""
from __future__ import annotations

import argparse


def _configure_serve(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="settings file (JSON or TOML; keys as the GRANROM_* settings)")
    p.add_argument("--scene", choices=("pile", "blade"), help="scene (default pile)")
    p.add_argument("--scale", type=float, help="scene scale (default: the quickest shipped model's, 0.25); "
                   "picks the shipped model trained at this scale and refuses a model trained at another")
    p.add_argument("--model", help="model file to register and activate (default: the registry's active "
                   "model, else the shipped models/<scene>*.h5)")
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


def _version_key(path) -> tuple:
    """Sort key of a model file name that orders embedded numbers by value: ``blade-10.h5``
    after ``blade-5.h5`` (a plain string sort puts it first)."""
    import re

    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.findall(r"\d+|\D+", path.name))


#: the scale ``granrom serve`` picks when none is given: the smallest shipped scenes start quickest
DEFAULT_SCALE = 0.25


def shipped_models(scene: str, root=None) -> list[tuple[object, float | None]]:
    """The shipped ``models/<scene>*.h5`` with the scale each was trained for, oldest version
    first (numbers in the names compared by value)."""
    from pathlib import Path

    import granrom.server as srv
    from granrom.core.rom.modelfile import ModelFileError, read_model_scale

    root = Path(srv.__file__).resolve().parent.parent / "models" if root is None else Path(root)
    out = []
    for f in sorted(root.glob(f"{scene}*.h5"), key=_version_key):
        try:
            out.append((f, read_model_scale(f)))
        except ModelFileError:  # unreadable here: loading it reports the error
            out.append((f, None))
    return out


def shipped_model(scene: str, root=None, scale: float | None = None):
    """The newest shipped ``models/<scene>*.h5`` (highest version number in its name) trained at
    ``scale`` (default :data:`DEFAULT_SCALE`, else any scale), next to the package tree (or in
    ``root``), or None when none is shipped. Raises ValueError when ``scale`` is given and no
    shipped model of the scene was trained at it."""
    import math

    files = shipped_models(scene, root)
    if not files:
        return None
    want = DEFAULT_SCALE if scale is None else float(scale)
    match = [f for f, s in files if s is not None and math.isclose(s, want, rel_tol=1e-9)]
    if match:
        return match[-1]
    if scale is None:
        return files[-1][0]
    have = sorted({s for _f, s in files if s is not None})
    raise ValueError(f"no shipped {scene} model is trained at scale {want:g} (shipped: "
                     f"{', '.join(f'{s:g}' for s in have) or 'none with a recorded scale'}); pass --model FILE")


def shipped_state(model_path):
    """The settled initial state shipped with a model: ``models/states/<model stem>.h5``, or None."""
    from pathlib import Path

    p = Path(model_path).parent / "states" / Path(model_path).name
    return p if p.exists() else None


def _config_sets(path, key: str) -> bool:
    if not path:
        return False
    import json
    import tomllib
    from pathlib import Path

    text = Path(path).read_text()
    data = tomllib.loads(text) if str(path).endswith(".toml") else json.loads(text)
    return isinstance(data, dict) and key in data


def _serve(args: argparse.Namespace) -> int:
    import logging
    import os

    import uvicorn

    from granrom.server.api.app import create_app
    from granrom.server.registry import Registry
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
    if s.model is None and Registry(s.model_dir, s.scene).active is None:
        m = shipped_model(s.scene, scale=s.scene_scale)
        if m is not None:
            s = s.model_copy(update={"model": m})
            print(f"granrom serve: using the shipped model {m}")
            state = shipped_state(m)
            if state is not None and s.initial_state is None:
                # a settled resolved-DEM state of the model's training scene (models/README.md)
                s = s.model_copy(update={"initial_state": state})
                print(f"granrom serve: initial state {state}")
        else:
            print(f"granrom serve: no model given, none active in {s.model_dir} and none shipped: the service "
                  "starts with ready=false; upload one (granrom models upload / POST /models) and activate it, "
                  "or pass --model FILE")
    if s.model is not None and s.scene_scale is not None:
        import math

        from granrom.core.rom.modelfile import read_model_scale

        trained = read_model_scale(s.model)
        if trained is not None and not math.isclose(trained, float(s.scene_scale), rel_tol=1e-9):
            raise ValueError(f"the model {s.model} was trained at scale {trained:g}, not {s.scene_scale:g}; drop "
                             f"--scale or pass a model trained at scale {s.scene_scale:g}")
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
