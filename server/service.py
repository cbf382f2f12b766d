"""The service object: settings + registry + zenoh bridge + loop, started and stopped together.

The FastAPI app (granrom.server.api.app) holds one :class:`Service` and starts it in its lifespan;
tests and benchmarks can also drive a Service directly.
"""
from __future__ import annotations

import logging
import sys
import threading
from concurrent.futures import TimeoutError as FutureTimeout

from granrom.core import wire
from granrom.server.loop import Loop, LoopConfig
from granrom.server.modelinfo import allowed_ranges
from granrom.server.registry import Conflict, NotFound, Registry, RegistryError
from granrom.server.settings import Settings

log = logging.getLogger("granrom.server")

RUNTIME_MODES = ("predict", "reduced", "adaptive")


class ServiceError(RuntimeError):
    """A request that cannot be served in the current state (HTTP 409)."""


def scene_grid(scene: str):
    """The scene's voxel grid at scale 1 (the paper's; :meth:`granrom.core.scene.spec.PileSpec.grid`)."""
    from granrom.core.scene.spec import load_scene_spec

    return load_scene_spec(scene).grid()


def make_runtime(mode: str, model, predictor, settings: Settings):
    """A Runtime for ``mode`` (see :mod:`granrom.server.runtimes`); a mode this model cannot run
    (e.g. a grid that is not its scene's) raises :class:`ServiceError` (HTTP 409)."""
    if mode == "predict":
        from granrom.server.runtimes.predict import PredictRuntime

        return PredictRuntime(model, predictor, bulk_density=settings.bulk_density,
                              default_fill=settings.default_fill, predict_every=settings.predict_every)
    if mode in ("reduced", "adaptive"):
        from granrom.server.runtimes.scene import SceneRuntime

        try:
            return SceneRuntime.from_settings(model, predictor, settings, mode=mode)
        except ValueError as exc:
            raise ServiceError(f"cannot run mode {mode!r} for this model: {exc}") from None
    raise ValueError(f"unknown mode {mode!r}; choose one of {RUNTIME_MODES}")


def load_predictor(path):
    """Load + validate a model file and build a warmed-up Predictor (compiles kernels)."""
    from granrom.core.rom.modelfile import load_model
    from granrom.core.rom.predictor import Predictor

    model = load_model(path)
    pred = Predictor(model)
    pred.warmup()
    return model, pred


class Service:
    """One running service instance."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.keys = wire.Keys(settings.instance, settings.key_prefix)
        self.registry: Registry | None = None
        self.bridge = None
        self.loop: Loop | None = None
        self.mode = settings.mode
        self.model = None
        self.predictor = None
        self.startup_message: str | None = None
        self._swap_lock = threading.Lock()
        self.memory = "not locked"  # "locked" after mlockall (Settings.lock_memory)
        self._supervisor: threading.Thread | None = None
        self._supervisor_stop = threading.Event()

    # -- lifecycle -----------------------------------------------------------------------
    def start(self) -> None:
        s = self.settings
        sys.setswitchinterval(s.gil_switch_interval_ms / 1e3)  # process-wide (see Settings)
        if s.lock_memory:
            from granrom.server.loop.realtime import lock_memory

            self.memory = lock_memory()
            if self.memory != "locked":
                log.warning("lock_memory: %s", self.memory)
        self.registry = Registry(s.model_dir, s.scene, grid=scene_grid(s.scene) if s.check_scene_grid else None, max_bytes=s.max_upload_bytes)
        active = self._initial_model()
        runtime = None
        info = None
        if active is not None:
            name, version = active.split("/", 1)
            self.model, self.predictor = load_predictor(self.registry.path_of(name, version))
            runtime = make_runtime(self.mode, self.model, self.predictor, s)
            info = self._info(name, version)
        else:
            self.startup_message = (f"no model is active: upload one (POST /models) and activate it, or "
                                    f"start with --model FILE; registry {self.registry.root}")
            log.warning(self.startup_message)
        if s.zenoh:
            from granrom.server.loop.bridge import ZenohBridge, bridge_config

            self.bridge = ZenohBridge(self.keys, bridge_config(s.connection()))
        cfg = LoopConfig.from_settings(s)
        if self.model is not None:
            cfg.ranges = allowed_ranges(self.model, s.control_margin, dict(s.control_limits),
                                        getattr(runtime, "input_limits", None))
        self.loop = Loop(cfg, runtime, io=self.bridge, model_info=info)
        self.loop.start()
        self._supervisor_stop.clear()
        self._supervisor = threading.Thread(target=self._supervise, name="granrom-supervisor", daemon=True)
        self._supervisor.start()

    def _supervise(self, every_s: float = 0.5) -> None:
        """Restart the loop thread if it ever dies (the loop itself catches what its stages
        raise; this covers what escapes, e.g. a BaseException)."""
        while not self._supervisor_stop.wait(every_s):
            loop = self.loop
            if loop is not None:
                try:
                    loop.revive()
                except Exception:  # pragma: no cover
                    log.exception("restarting the loop thread failed")

    def _initial_model(self) -> str | None:
        s, reg = self.settings, self.registry
        if s.model is not None:
            try:
                e = reg.store_path(s.model)
            except Conflict:
                # the same file was stored before under its default id: reuse that entry
                import hashlib

                sha = hashlib.sha256(open(s.model, "rb").read()).hexdigest()
                same = [x for x in reg.list() if x["sha256"] == sha]
                if not same:
                    raise
                e = same[0]
            reg.set_active(e["name"], e["version"])
            return e["id"]
        if reg.active is not None:
            return reg.active
        return None

    def stop(self) -> None:
        self._supervisor_stop.set()
        if self._supervisor is not None:
            self._supervisor.join(2.0)
            self._supervisor = None
        if self.loop is not None:
            self.loop.stop()
        if self.bridge is not None:
            self.bridge.close()

    # -- state -----------------------------------------------------------------------------
    def _info(self, name: str, version: str) -> dict:
        e = self.registry.get(name, version)
        return {"id": e["id"], "name": name, "version": version, "sha256": e["sha256"]}

    @property
    def zenoh_open(self) -> bool:
        return bool(self.bridge is not None and self.bridge.is_open)

    def liveness(self) -> dict:
        """Live while the loop thread runs (a loop that was never started is not dead)."""
        loop = self.loop
        alive = loop is None or not loop.dead
        out = {"live": alive}
        if not alive:
            out["reason"] = "the loop thread is gone (the supervisor restarts it)"
        return out

    def readiness(self) -> dict:
        loop = self.loop
        checks = {
            "model_active": bool(loop is not None and loop.runtime is not None),
            "loop_ticking": bool(loop is not None and loop.ticking),
            "zenoh_open": self.zenoh_open or not self.settings.zenoh,
        }
        out = {"ready": all(checks.values()), **checks}
        if not checks["model_active"] and self.startup_message:
            out["reason"] = self.startup_message
        return out

    def status(self) -> dict:
        st = self.loop.status() if self.loop is not None else {}
        st["zenoh"] = {"open": self.zenoh_open, "mode": self.settings.zenoh_mode, "key_prefix": self.keys.base}
        st["ready"] = self.readiness()["ready"]
        st["memory"] = self.memory
        return st

    def delete(self, name: str, version: str) -> None:
        """Delete a stored model; waits for an activation in progress (one lock for both), so a
        model being activated cannot vanish under the loop."""
        with self._swap_lock:
            self.registry.delete(name, version)

    def activate(self, name: str, version: str, timeout: float = 30.0) -> dict:
        """Validate, warm up and swap in a stored model at a tick boundary; returns the swap tick.

        The whole activation holds the swap lock, which :meth:`delete` takes too."""
        with self._swap_lock:
            path = self.registry.path_of(name, version)  # NotFound
            try:
                model, pred = load_predictor(path)
            except ValueError as exc:
                raise RegistryError(f"stored model {name}/{version} does not load: {exc}") from None
            s = self.settings

            def make(rt):
                if rt is not None and rt.mode == self.mode:
                    rt.set_predictor(pred, model)
                    return rt
                return make_runtime(self.mode, model, pred, s)

            info = self._info(name, version)
            fut = self.loop.swap(make, info)
            try:
                tick = fut.result(timeout)
            except FutureTimeout:
                raise ServiceError("the loop did not reach a tick boundary in time") from None
            except ValueError as exc:
                raise Conflict(f"cannot activate {name}/{version}: {exc}") from None
            self.loop.set_ranges(allowed_ranges(model, s.control_margin, dict(s.control_limits),
                                                getattr(self.loop.runtime, "input_limits", None))).result(timeout)
            self.model, self.predictor = model, pred
            self.registry.set_active(name, version)
            self.startup_message = None
            return {"id": info["id"], "active_from_tick": tick}

    def set_mode(self, mode: str, timeout: float = 30.0) -> dict:
        if mode not in RUNTIME_MODES:
            raise RegistryError(f"unknown mode {mode!r}; choose one of {list(RUNTIME_MODES)}")
        if self.model is None:
            raise ServiceError("no model is active; activate one before switching mode")
        with self._swap_lock:
            rt = make_runtime(mode, self.model, self.predictor, self.settings)
            rt.warmup()
            carried: list[bool] = []

            def take_over(old):
                # reduced <-> adaptive on the same scene keeps the material where it is
                fn = getattr(rt, "continue_from", None)
                if fn is not None and old is not None and getattr(old, "particles", None) is not None:
                    try:
                        fn(old)
                        carried.append(True)
                    except ValueError:
                        rt.reset()
                return rt

            tick = self.loop.swap(take_over, self.loop.model_info).result(timeout)
            s = self.settings
            self.loop.set_ranges(allowed_ranges(self.model, s.control_margin, dict(s.control_limits),
                                                getattr(rt, "input_limits", None))).result(timeout)
            self.mode = mode
            return {"mode": mode, "active_from_tick": tick, "state": "continued" if carried else "initial"}


__all__ = ["Service", "ServiceError", "NotFound", "Conflict", "RegistryError", "make_runtime", "load_predictor"]
