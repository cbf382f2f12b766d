"""Training-data campaigns: many resolved DEM runs, resumable, local or on a Dask cluster.

A campaign is a list of :class:`RunSpec` (one DEM run each) grouped in *phases* (the pile first
builds its initial states, then discharges them; a discharge starts as soon as its own initial
state is done). Each run writes exactly one file
``<out>/runs/<run_id>.h5`` (samples) or ``<out>/states/<run_id>.h5`` (initial states) atomically (a temporary name, then ``os.replace``), so a file that
exists is complete. The coordinator keeps ``<out>/manifest.json`` (also replaced atomically after
every finished run) with each run's parameters, status (``done`` / ``failed``), wall time, error
and the sha256 of its file.

Running the same command again resumes: runs whose file exists and whose hash matches the
manifest are skipped; a run that was in flight when the campaign was killed has no file and is
redone; a failed run is retried. A failed run is recorded with its error and never stops the
others.

Executors: local processes (``concurrent.futures.ProcessPoolExecutor``, spawn context, W workers,
default the core count) or, given ``scheduler="tcp://host:port"`` (or a ``distributed.Client``),
a dask.distributed cluster. The work function of a run is named by ``RunSpec.kind`` and looked up
in :data:`RUN_KINDS` (``"module:function"`` strings, imported in the worker).
"""
from __future__ import annotations

import hashlib
import importlib
import json
import os
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable

from granrom.core.fileio import atomic_path, atomic_write_text

MANIFEST = "manifest.json"
RUNS_DIR = "runs"
STATES_DIR = "states"
"""Folder of run files that are not samples (initial states), so ``runs/`` reads as one dataset."""

FOLDER_OF_KIND = {"pile-initial": STATES_DIR}

RUN_KINDS: dict[str, str] = {
    # kind -> "module:function"; function(spec: RunSpec, out_path: Path, workdir: Path) -> dict
    "pile-initial": "granrom.core.campaign.runs:run_pile_initial",
    "pile-discharge": "granrom.core.campaign.runs:run_pile_discharge",
    "blade-push": "granrom.core.campaign.runs:run_blade_push",
    "blade-trajectory": "granrom.core.campaign.runs:run_blade_trajectory",
}


@dataclass(frozen=True)
class RunSpec:
    """One DEM run of a campaign.

    Attributes:
        run_id: unique, file-system safe name (the output is ``runs/<run_id>.h5``).
        kind: key of :data:`RUN_KINDS`, or a ``"module:function"`` path.
        phase: runs of phase k > 0 start after the earlier-phase runs they name in
            ``params["initial"]`` / ``params["needs"]`` are done (naming none: after every
            earlier-phase run; see :meth:`Campaign.needs`).
        params: JSON-serialisable parameters of the run (scene, scale, controls, duration ...).
        seed: random seed of the run.
    """

    run_id: str
    kind: str
    phase: int = 0
    params: dict = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.run_id or any(c in self.run_id for c in "/\\:") or self.run_id.startswith("."):
            raise ValueError(f"run_id must be a plain file name, got {self.run_id!r}")
        if self.kind not in RUN_KINDS and ":" not in self.kind:
            raise ValueError(f"unknown run kind {self.kind!r}; known: {sorted(RUN_KINDS)} "
                             "(or give 'module:function')")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "RunSpec":
        return cls(run_id=d["run_id"], kind=d["kind"], phase=int(d.get("phase", 0)),
                   params=dict(d.get("params", {})), seed=int(d.get("seed", 0)))


@dataclass
class RunRecord:
    """What the manifest knows about one run."""

    spec: RunSpec
    status: str = "pending"  # pending | done | failed
    wall_time_s: float | None = None
    sha256: str | None = None
    error: str | None = None
    result: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"spec": self.spec.to_dict(), "status": self.status, "wall_time_s": self.wall_time_s,
                "sha256": self.sha256, "error": self.error, "result": self.result}

    @classmethod
    def from_dict(cls, d: dict) -> "RunRecord":
        return cls(spec=RunSpec.from_dict(d["spec"]), status=d.get("status", "pending"),
                   wall_time_s=d.get("wall_time_s"), sha256=d.get("sha256"), error=d.get("error"),
                   result=d.get("result") or {})


# --- small file utilities --------------------------------------------------------------------

def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while b := f.read(chunk):
            h.update(b)
    return h.hexdigest()


# --- the worker side ---------------------------------------------------------------------------

def run_file(out_dir: str | os.PathLike, spec: "RunSpec") -> Path:
    """The file a run writes: ``<out>/<runs|states>/<run_id>.h5``."""
    return Path(out_dir) / FOLDER_OF_KIND.get(spec.kind, RUNS_DIR) / f"{spec.run_id}.h5"


def remove_stale_temps(folder: Path) -> list[Path]:
    """Delete the temporary files of runs that died mid-write (a killed worker leaves its
    ``.<run_id>.h5.<pid>.<ns>.tmp``, which a reader of ``runs/`` would otherwise have to skip
    up). Only call this when no run of the campaign is in flight."""
    gone = []
    for p in Path(folder).glob(".*.tmp*"):
        if p.is_file():
            p.unlink(missing_ok=True)
            gone.append(p)
    return gone


def _resolve(kind: str) -> Callable[..., dict]:
    mod, _, fn = RUN_KINDS.get(kind, kind).partition(":")
    return getattr(importlib.import_module(mod), fn)


def execute_run(spec_dict: dict, out_dir: str) -> dict:
    """Run one campaign run in this process and write its file atomically.

    Returns a dict with ``run_id``, ``status`` (``done``/``failed``), ``wall_time_s``, ``sha256``,
    ``error`` and the run function's own ``result`` dict. Never raises for a failing run.
    """
    spec = RunSpec.from_dict(spec_dict)
    out = Path(out_dir)
    final = run_file(out, spec)
    t0 = time.perf_counter()
    try:
        with atomic_path(final) as tmp:
            result = _resolve(spec.kind)(spec, tmp, out) or {}
            if not tmp.exists():
                raise RuntimeError(f"run function for {spec.kind!r} wrote no file")
            digest = sha256_file(tmp)
        return {"run_id": spec.run_id, "status": "done", "wall_time_s": time.perf_counter() - t0,
                "sha256": digest, "error": None, "result": result}
    except Exception as exc:  # a failed run is recorded, never fatal to the campaign
        tb = traceback.format_exc(limit=6)
        return {"run_id": spec.run_id, "status": "failed", "wall_time_s": time.perf_counter() - t0,
                "sha256": None, "error": f"{type(exc).__name__}: {exc}\n{tb}", "result": {}}


# --- the coordinator ---------------------------------------------------------------------------

class Campaign:
    """A campaign folder: its manifest and run files.

    Args:
        out_dir: campaign folder (created). ``runs/`` holds one file per run.
        specs: the planned runs. If a manifest exists, planned runs are merged into it (new
            runs added; a planned run whose parameters differ from the manifest's is an error,
            since the folder then belongs to another campaign).
        meta: campaign-level metadata written into the manifest (scene, profile, seed ...).
    """

    def __init__(self, out_dir: str | os.PathLike, specs: Iterable[RunSpec], meta: dict | None = None) -> None:
        self.out = Path(out_dir)
        for d in {RUNS_DIR, *FOLDER_OF_KIND.values()}:
            (self.out / d).mkdir(parents=True, exist_ok=True)
            remove_stale_temps(self.out / d)
        self.meta: dict = dict(meta or {})
        self.records: dict[str, RunRecord] = {}
        self._load()
        for spec in specs:
            old = self.records.get(spec.run_id)
            if old is None:
                self.records[spec.run_id] = RunRecord(spec)
            elif old.spec != spec:
                raise ValueError(
                    f"{self.out} holds a different campaign: run {spec.run_id!r} was planned with "
                    f"{old.spec.to_dict()} but now {spec.to_dict()}; use another --out folder")
        self._save()

    @property
    def manifest_path(self) -> Path:
        return self.out / MANIFEST

    def run_path(self, run_id: str) -> Path:
        return run_file(self.out, self.records[run_id].spec)

    def _read_manifest(self) -> tuple[dict, dict[str, RunRecord]]:
        if not self.manifest_path.exists():
            return {}, {}
        data = json.loads(self.manifest_path.read_text())
        recs = {}
        for d in data.get("runs", []):
            rec = RunRecord.from_dict(d)
            recs[rec.spec.run_id] = rec
        return data.get("meta", {}), recs

    def _merge_disk(self) -> None:
        meta, disk = self._read_manifest()
        self.meta = {**meta, **self.meta}
        for rid, rec in disk.items():
            mine = self.records.get(rid)
            if mine is None or (mine.status == "pending" and rec.status != "pending"):
                self.records[rid] = rec

    def refresh(self) -> None:
        """Take over what other processes recorded in the manifest (see :meth:`_save`)."""
        with _manifest_lock(self.out):
            self._merge_disk()

    def _load(self) -> None:
        with _manifest_lock(self.out):
            old_meta, recs = self._read_manifest()
        self.meta = {**old_meta, **self.meta}
        self.records.update(recs)

    def _save(self) -> None:
        """Write the manifest, merged with what other processes wrote meanwhile (a second
        campaign command on the same folder, e.g. another seed): runs only they know are added,
        runs they finished are taken over. Serialised by a lock file."""
        with _manifest_lock(self.out):
            self._merge_disk()
            data = {"meta": self.meta, "runs": [r.to_dict() for r in self.records.values()],
                    "summary": self.summary()}
            atomic_write_text(self.manifest_path, json.dumps(data, indent=1, sort_keys=True))

    def summary(self) -> dict:
        st = [r.status for r in self.records.values()]
        wall = [r.wall_time_s for r in self.records.values() if r.status == "done" and r.wall_time_s]
        return {"runs": len(st), "done": st.count("done"), "failed": st.count("failed"),
                "pending": st.count("pending"), "wall_time_s_total": float(sum(wall))}

    def is_done(self, run_id: str) -> bool:
        """A run is done when the manifest says so and its file exists with the recorded hash."""
        rec = self.records[run_id]
        path = self.run_path(run_id)
        if rec.status != "done" or not path.exists():
            return False
        return rec.sha256 is None or sha256_file(path) == rec.sha256

    def todo(self, phase: int | None = None) -> list[RunSpec]:
        """Runs still to do (optionally of one phase), in plan order."""
        out = []
        for rec in self.records.values():
            if phase is not None and rec.spec.phase != phase:
                continue
            if not self.is_done(rec.spec.run_id):
                out.append(rec.spec)
        return out

    def record(self, res: dict) -> RunRecord:
        rec = self.records[res["run_id"]]
        rec.status, rec.wall_time_s, rec.sha256 = res["status"], res["wall_time_s"], res["sha256"]
        rec.error, rec.result = res["error"], res.get("result") or {}
        self._save()
        return rec

    def done_files(self) -> list[Path]:
        return [self.run_path(r) for r in self.records if self.is_done(r)]

    # -- execution --------------------------------------------------------------------------
    def needs(self, spec: RunSpec) -> set[str]:
        """Run ids that must be done before ``spec`` starts.

        A run that names its inputs (``params["initial"]`` or ``params["needs"]``: a run id or a
        list of them) waits for those runs only; a run of phase k > 0 that names none waits for
        every run of the phases before k.
        """
        named: list[str] = []
        for key in ("initial", "needs"):
            v = spec.params.get(key)
            if isinstance(v, str):
                named.append(v)
            elif isinstance(v, (list, tuple)):
                named.extend(str(x) for x in v)
        known = [r for r in named if r in self.records]
        if known:
            return set(known)
        if spec.phase == 0:
            return set()
        return {rid for rid, rec in self.records.items() if rec.spec.phase < spec.phase}

    def run(self, workers: int | None = None, scheduler: Any = None, progress: bool = True,
            max_failures_per_phase: int | None = None) -> dict:
        """Execute every run that is not done yet; returns :meth:`summary`.

        A run starts as soon as the runs it :meth:`needs` are done (a discharge right after its
        own initial state, not after all of them). Among the runs that are ready, later phases
        go first, then plan order: an interrupted campaign leaves finished sample runs rather
        than initial states nobody has discharged yet. A run whose input failed is not started
        (it stays pending and runs when a later command redoes its input).

        Args:
            workers: local worker processes (default: core count). Ignored with a scheduler.
            scheduler: ``"tcp://host:port"`` of a dask.distributed scheduler, or a
                ``distributed.Client``; None runs locally.
            progress: tqdm progress bar with ETA.
            max_failures_per_phase: stop starting a phase's runs after this many of them failed
                (default: never stop).
        """
        from tqdm.auto import tqdm

        self.refresh()
        todo = self.todo()
        if not todo:
            return self.summary()
        order = {rid: i for i, rid in enumerate(self.records)}
        waiting = sorted(todo, key=lambda s: (-s.phase, order[s.run_id]))
        failures: dict[int, int] = {}
        stopped: set[int] = set()
        bar = tqdm(total=len(todo), desc="runs", unit="run", disable=not progress, smoothing=0.1)
        todo_ids = {t.run_id for t in todo}
        done_now: set[str] = {rid for rid in self.records if rid not in todo_ids}
        deps = {spec.run_id: self.needs(spec) for spec in waiting}

        def ready() -> list[RunSpec]:
            return [spec for spec in waiting
                    if spec.phase not in stopped and deps[spec.run_id] <= done_now]

        def take(n: int) -> list[RunSpec]:
            got = ready()[:n]
            for spec in got:
                waiting.remove(spec)  # handed out: no longer waiting
            return got

        try:
            for res in self._results(take, workers, scheduler):
                rec = self.record(res)
                bar.update(1)
                if rec.status == "done":
                    done_now.add(rec.spec.run_id)
                else:
                    ph = rec.spec.phase
                    failures[ph] = failures.get(ph, 0) + 1
                    first = (rec.error or "").splitlines()[0] if rec.error else ""
                    bar.write(f"run {rec.spec.run_id} failed: {first}")
                    if max_failures_per_phase is not None and failures[ph] >= max_failures_per_phase:
                        bar.write(f"phase {ph}: {failures[ph]} failures, starting no more of its runs")
                        stopped.add(ph)
                bar.set_postfix(done=self.summary()["done"], failed=sum(failures.values()))
        finally:
            bar.close()
        if waiting:
            blocked = [s.run_id for s in waiting if s.phase not in stopped]
            if blocked:
                print(f"{len(blocked)} run(s) not started: an input run failed "
                      f"({', '.join(blocked[:5])}{' ...' if len(blocked) > 5 else ''})")
        return self.summary()

    def _results(self, take: Callable[[int], list[RunSpec]], workers, scheduler):
        """Yield the result dict of every run ``take(n)`` hands out (up to n new runs whenever
        a worker is free; an empty list when none is ready), until none is in flight."""
        out = str(self.out)
        if scheduler is not None:
            yield from _dask_results(take, out, scheduler)
            return
        workers = workers or os.cpu_count() or 1
        if workers == 1:
            while batch := take(1):
                yield execute_run(batch[0].to_dict(), out)
            return
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            pending = {pool.submit(execute_run, s.to_dict(), out): s for s in take(workers)}
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    spec = pending.pop(fut)
                    try:
                        yield fut.result()
                    except Exception as exc:  # the worker process died (killed, out of memory)
                        yield {"run_id": spec.run_id, "status": "failed", "wall_time_s": None,
                               "sha256": None, "error": f"worker died: {type(exc).__name__}: {exc}", "result": {}}
                for s in take(workers - len(pending)):
                    pending[pool.submit(execute_run, s.to_dict(), out)] = s


@contextmanager
def _manifest_lock(folder: Path):
    """An exclusive advisory lock (fcntl) on ``folder/.manifest.lock``."""
    import fcntl

    with open(Path(folder) / ".manifest.lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _dask_results(take: Callable[[int], list[RunSpec]], out: str, scheduler):
    from distributed import Client, as_completed

    client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
    width = max(1, sum(client.nthreads().values()))

    def submit(specs):
        return {client.submit(execute_run, s.to_dict(), out, key=f"granrom-run-{s.run_id}-{time.time_ns()}",
                              pure=False): s for s in specs}

    try:
        futs = submit(take(width))
        if not futs:
            return
        queue = as_completed(list(futs))
        for fut in queue:
            spec = futs.pop(fut)
            try:
                yield fut.result()
            except Exception as exc:
                yield {"run_id": spec.run_id, "status": "failed", "wall_time_s": None, "sha256": None,
                       "error": f"dask task failed: {type(exc).__name__}: {exc}", "result": {}}
            new = submit(take(width - len(futs)))
            futs.update(new)
            for f in new:
                queue.add(f)
    finally:
        if client is not scheduler:
            client.close()


def latin_hypercube(n: int, bounds: list[tuple[float, float]], seed: int) -> list[list[float]]:
    """``n`` points of a Latin hypercube (scipy.stats.qmc) over the box ``bounds`` [(lo, hi), ...].

    A dimension with ``lo == hi`` is constant.
    """
    import numpy as np
    from scipy.stats import qmc

    if n <= 0:
        return []
    for lo, hi in bounds:
        if not hi >= lo:
            raise ValueError(f"bad bounds {bounds}: need lo <= hi")
    u = qmc.LatinHypercube(d=len(bounds), seed=seed).random(n)
    lo = np.array([b[0] for b in bounds], dtype=float)
    hi = np.array([b[1] for b in bounds], dtype=float)
    return (lo + u * (hi - lo)).tolist()
