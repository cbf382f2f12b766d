"""The functions behind docs/results (``granrom bench rom``) on small cases: each experiment runs
end to end on a tiny scene and reports what the table, the JSON and the plots need. The numbers
themselves are pinned in tests/regression/test_pinned_numbers.py."""
from __future__ import annotations

import json

import numpy as np
import pytest

from granrom.core import experiments as X
from granrom.core.rom.modelfile import load_model
from granrom.core.rom.train import train_synthetic_model
from granrom.core.scene.spec import load_scene_spec

SCALE = 0.25



def _row_ok(r, name, mode):
    row = r.row()
    assert row["name"] == name and row["mode"] == mode
    for k in ("t_res_over_t_real", "t_red_over_t_real", "speedup", "reduction", "accuracy", "error"):
        assert np.isfinite(row[k]), k
    assert row["t_res"] > 0 and row["t_red"] > 0 and 0.0 <= row["reduction"] <= 1.0
    json.dumps(row, default=float)


def test_pile_discharge_small(pile_model, pile_state):
    r = X.pile_discharge(pile_model, scale=SCALE, j=0.5, duration=0.6, sample_dt=0.3, state=pile_state)
    _row_ok(r, "pile-discharge", "reduced")
    assert r.n_particles == 300 and r.reduction == 0.0
    assert len(r.series["t"]) == len(r.series["E_v"]) == 2
    assert {"n_common", "mad", "duration_relative_mad"} <= set(r.extra["exit"])
    assert r.extra["predictions"] >= 3


@pytest.mark.slow
def test_pile_fill_small(pile_model):
    r = X.pile_fill(pile_model, scale=SCALE, duration=0.4, sample_dt=0.2)
    _row_ok(r, "pile-fill", "adaptive")
    assert r.series["t"] == [0.2, 0.4] and len(r.series["N_A"]) == len(r.series["N"]) == r.extra["reduced_steps"]
    assert set(r.extra["parking"]) == {"epochs", "parked_steps", "parked_row_steps"}
    assert set(r.extra["release"]) == {"moved", "kept_reduced", "max_move"}
    assert r.settings["interleaved"] is True


@pytest.mark.slow
def test_pile_fill_interleaved_and_sequential_runs_are_the_same_runs(pile_model, tmp_path):
    """The resolved and adaptive halves advancing in turns (the default) give the trajectories
    of the two run one after the other: the same surfaces, counts and errors."""
    kw = dict(scale=SCALE, duration=0.6, sample_dt=0.2, reference_dir=tmp_path)
    a = X.pile_fill(pile_model, **kw)
    b = X.pile_fill(pile_model, interleave=False, **kw)
    assert a.settings["interleaved"] is True and b.settings["interleaved"] is False
    assert a.series["E_h"] == b.series["E_h"] and a.series["N_resolved"] == b.series["N_resolved"]
    assert a.series["N_A"] == b.series["N_A"] and a.error == b.error and a.n_particles == b.n_particles
    assert a.t_res > 0 and a.t_red > 0



@pytest.mark.slow
def test_pile_fill_saves_its_resolved_run_and_reuses_only_the_same_one(pile_model, tmp_path):
    """Every resolved pile-fill run is saved as a reference; with reuse_resolved a later run with
    the same scene, schedule and seed takes it (same surfaces, hence the same errors, and the
    saved timing), and says so; another seed runs its own resolved run."""
    from granrom.core.experiments import reference as R

    kw = dict(scale=SCALE, duration=0.4, sample_dt=0.2, reference_dir=tmp_path)
    first = X.pile_fill(pile_model, **kw)
    info = first.settings["resolved_reference"]
    assert info["reused"] is False and len(list(tmp_path.glob("pile-fill-*.npz"))) == 1
    again = X.pile_fill(pile_model, reuse_resolved=True, **kw)
    assert again.settings["resolved_reference"]["reused"] is True
    assert again.settings["resolved_reference"]["file"] == info["file"]
    assert again.t_res == first.t_res and again.series["N_resolved"] == first.series["N_resolved"]
    assert again.series["E_h"] == pytest.approx(first.series["E_h"], rel=1e-6, abs=1e-9)
    other = X.pile_fill(pile_model, reuse_resolved=True, seed=1, **kw)
    assert other.settings["resolved_reference"]["reused"] is False
    assert len(list(tmp_path.glob("pile-fill-*.npz"))) == 2
    # a cache that cannot be written costs the reference, not the run
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where the folder would be")
    r = X.pile_fill(pile_model, **{**kw, "reference_dir": blocked})
    assert r.settings["resolved_reference"]["file"] is None and "error" in r.settings["resolved_reference"]
    # a resolved twin of another seed: taken from its saved reference (seed 1 above), E_h between
    # the two resolved runs reported as the floor; the same seed is refused
    tw = X.pile_fill(pile_model, reuse_resolved=True, twin_seed=1, **kw)
    fl = tw.extra["floor"]
    assert fl["twin_seed"] == 1 and fl["reference"]["reused"] is True and fl["samples_used"] >= 1
    assert len(tw.series["E_h_floor"]) == len(tw.series["E_h"]) and tw.extra["accuracy_floor"] <= 1.0
    assert len(list(tmp_path.glob("pile-fill-*.npz"))) == 2
    with pytest.raises(ValueError):
        X.pile_fill(pile_model, reuse_resolved=True, twin_seed=0, **kw)
    # a key that differs in anything (here the engine code) finds nothing
    key = R.reference_key(load_scene_spec("pile", scale=SCALE), x=1)
    assert R.load("pile-fill", {**key, "engine_code": "0" * 16}, tmp_path) is None

@pytest.mark.slow
def test_blade_small(tmp_path):
    grid = load_scene_spec("blade", scale=0.5).grid()
    model = train_synthetic_model(tmp_path / "blade.h5", scene="blade", grid=grid, seed=0)
    r = X.blade(model, scale=0.5, duration=0.2)
    _row_ok(r, "blade", "reduced")
    assert len(r.series["force_resolved"]) == len(r.series["t"]) >= 1
    assert len(r.series["force_reduced"]) >= 10 and r.n_particles > 1000


def test_table_json_and_plots(pile_model, pile_state, tmp_path):
    r = X.pile_discharge(pile_model, scale=SCALE, j=0.5, duration=0.6, sample_dt=0.3, state=pile_state)
    text = X.table([r])
    assert "pile-discharge" in text and "speed-up" in text
    doc = json.loads(X.write_json(tmp_path / "rom.json", [r], {"synthetic": True}).read_text())
    assert doc["synthetic"] is True and doc["experiments"][0]["name"] == "pile-discharge"
    (png,) = X.plot([r], tmp_path / "plots")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cpu_speedup_in_row_and_table():
    """The CPU-time speed-up sits beside the wall-time one: from ``extra`` where the run recorded
    its CPU times, "-" (None in the JSON) where it did not."""
    from granrom.core.experiments.common import ExperimentResult

    kw = dict(mode="adaptive", t_real=10.0, t_res=40.0, t_red=4.0, reduction=0.1, error=0.2, error_measure="E_h")
    timed = ExperimentResult(name="timed", extra={"cpu_res_s": 30.0, "cpu_red_s": 5.0}, **kw)
    given = ExperimentResult(name="given", extra={"speedup_cpu": 7.5, "cpu_res_s": 1.0, "cpu_red_s": 1.0}, **kw)
    bare = ExperimentResult(name="bare", **kw)
    assert timed.speedup == pytest.approx(10.0) and timed.speedup_cpu == pytest.approx(6.0)
    assert given.speedup_cpu == pytest.approx(7.5) and bare.speedup_cpu is None
    assert timed.row()["speedup_cpu"] == pytest.approx(6.0) and bare.row()["speedup_cpu"] is None
    from granrom.core.experiments.heldout import ProfilesResult

    over = ProfilesResult(name="over", summary={"speedup": 400.0, "speedup_cpu": 380.0}, **kw)
    assert over.speedup_cpu == pytest.approx(380.0) and over.row()["speedup_cpu"] == pytest.approx(380.0)
    assert " 380 " in X.table([over]).splitlines()[2]
    lines = X.table([timed, bare]).splitlines()
    assert "(CPU)" in lines[0]
    assert " 10 " in lines[2] and " 6 " in lines[2]
    assert lines[3].split()[6] == "-"  # experiment mode N t_res t_red speed-up (CPU)


def test_sim_progress_counts_simulated_seconds(capsys):
    from granrom.core.experiments.common import sim_progress

    with sim_progress("run", 2.0, enabled=True) as bar:
        bar.update(1.5)
        assert bar.n == pytest.approx(1.5) and bar.total == pytest.approx(2.0)
    with sim_progress("quiet", 2.0, enabled=False) as bar:
        bar.update(2.0)
    assert "quiet" not in capsys.readouterr().err


def test_step_throughput_small(tmp_path):
    model = train_synthetic_model(tmp_path / "pile-full-box.h5", scene="pile", seed=0)  # the scale-1 box
    (row,) = X.step_throughput(model, counts=(2_000,), steps=2)
    assert row["n"] == 2_000 and row["steps"] == 2 and row["ms_per_step"] > 0 and row["threads"] >= 1


def test_quick_pile_model_is_trained_from_accumulated_samples(pile_state, tmp_path):
    out = X.quick_pile_model(tmp_path / "quick.h5", scale=SCALE, js=(0.2, 0.4), duration=0.8, sample_dt=0.4,
                             snapshots_per_sample=2, skip=0.3, state=pile_state, alphas=(1.0, 10.0))
    m = load_model(out, expect_scene="pile")
    assert m.grid == load_scene_spec("pile", scale=SCALE).grid()
    assert "quick_pile_model" in m.provenance
    assert m.provenance["n_samples"] == 4 and m.provenance["n_runs"] == 2  # 2 windows of 0.4 s per discharge


def test_fill_schedule_and_hopper_floor():
    from granrom.core.experiments.pile_fill import hopper_floor

    spec = load_scene_spec("pile", scale=SCALE)
    sched = X.fill_schedule(spec, 10.0)
    assert sched(0.0)["emitter_rate"] > 0 and sched(0.0)["outlet_velocity"] == 0.0
    assert sched(9.0)["emitter_rate"] == 0.0 and sched(9.0)["outlet_velocity"] == 1.0
    lo, hi = spec.emitter_x_range
    assert all(lo <= sched(t)["emitter_x"] <= hi for t in np.linspace(0, 10, 21))
    h0 = hopper_floor(spec, spec.grid())
    assert h0.shape == spec.grid().shape[:2] and h0.min() == 0.0 and h0.max() <= spec.hopper_height


def test_blade_paper_aggregates_the_beds(monkeypatch):
    """blade-paper sums the wall times over its beds and averages the surface and force errors."""
    import importlib

    B = importlib.import_module("granrom.core.experiments.blade")  # the module, not the function

    calls = []

    def fake_blade(model_path, scale, duration, seed, overrides, name, progress=False):
        calls.append((scale, seed, dict(overrides), name, progress))
        fx_res = 1000.0 * (1 + seed)
        return X.ExperimentResult(
            name=name, mode="reduced", t_real=9.0, t_res=90.0 * (1 + seed), t_red=1.0, reduction=0.0,
            error=0.1 * (1 + seed), error_measure="final-surface relative E_h (eq. 13)", n_particles=12000 + seed,
            settings={"dt": 6.7e-5}, extra={"E_v_mean": 0.2, "cpu_res_s": 80.0 * (1 + seed), "cpu_red_s": 2.0,
                                            "force": {
                "reduced": {"fx_mean_resolved": fx_res, "fx_mean_model": 0.9 * fx_res, "fx_mean_relative_error": -0.1},
                "model_on_resolved": {"fx_mean_relative_error": 0.05 * (seed - 1)}}})

    monkeypatch.setattr(B, "blade", fake_blade)
    r = X.blade_paper("m.h5", beds=(0, 1, 2))
    assert [c[1] for c in calls] == [0, 1, 2]
    assert all(c[0] == 1.0 and c[2] == {"bed_front_margin": 2.5} and c[3] == "blade-paper" for c in calls)
    assert r.t_res == pytest.approx(90 + 180 + 270) and r.t_red == pytest.approx(3.0) and r.t_real == 27.0
    assert r.speedup == pytest.approx(180.0) and r.speedup_cpu == pytest.approx(80.0)
    assert r.error == pytest.approx(0.2) and r.extra["force_rel_error"] == pytest.approx(-0.1)
    assert r.extra["force_rel_error_model_on_resolved"] == pytest.approx(0.0)
    row = r.row()
    assert row["mean_particles"] == pytest.approx(12001) and row["peak_particles"] == 12002
    assert len(r.extra["per_bed"]) == 3
    with pytest.raises(ValueError):
        X.blade_paper("m.h5", beds=())


def test_reduced_runs_are_warmed_once_per_process_and_leave_the_predictor_as_it_was():
    """The timed reduced run of pile-discharge, the held-out profiles and the adaptive pile-fill
    follows a throwaway two-step run (numba compiles there on a cold cache), once per scene key; the predictor's
    extrapolation counts and cached occupancy are put back."""
    from granrom.core.experiments.common import warm_once

    class Pred:
        def __init__(self):
            self.extrapolation = {"predictions": 3, "extrapolating": 1}
            self.resets = 0

        def reset(self):
            self.resets += 1

    steps = []

    class Scene:
        def step(self, dt, controls):
            steps.append((dt, dict(controls)))
            pred.extrapolation["predictions"] += 1

    pred = Pred()
    key = ("test-warm", object())
    warm_once(pred, Scene, {"outlet_velocity": 0.2}, 0.17, key)
    assert steps == [(0.17, {"outlet_velocity": 0.2})] * 2
    assert pred.extrapolation == {"predictions": 3, "extrapolating": 1} and pred.resets == 1
    warm_once(pred, Scene, {"outlet_velocity": 0.2}, 0.17, key)
    assert len(steps) == 2 and pred.resets == 1


def test_pile_fill_paper_and_the_cli_pass_the_adaptive_thresholds(monkeypatch, tmp_path, capsys):
    """``bench rom --surface-depth D --eps E`` reach the adaptive split of pile-fill-paper (the
    paper's 120 s schedule otherwise unchanged), and bad values are refused before any run."""
    import importlib

    from granrom.core.cli import main

    PF = importlib.import_module("granrom.core.experiments.pile_fill")
    seen = []

    def fake_pile_fill(model_path, **kw):
        seen.append(kw)
        return X.ExperimentResult(name=kw["name"], mode="adaptive", t_real=kw["duration"], t_res=10.0, t_red=1.0,
                                  reduction=0.1, error=0.1, error_measure="E_h", n_particles=10)

    monkeypatch.setattr(PF, "pile_fill", fake_pile_fill)
    X.pile_fill_paper("m.h5")
    X.pile_fill_paper("m.h5", surface_depth=0.4, eps=0.02)
    assert seen[0]["surface_depth"] == 0.15 and seen[0]["eps"] == 0.01 and seen[0]["duration"] == 120.0
    assert seen[0]["packing"] == "settle" and seen[1]["packing"] == "settle"
    assert seen[1]["surface_depth"] == 0.4 and seen[1]["eps"] == 0.02 and seen[1]["scale"] == 0.5
    model = tmp_path / "m.h5"
    train_synthetic_model(model, "pile", load_scene_spec("pile", scale=0.5).grid(), seed=0, n_runs=3)
    rc = main(["bench", "rom", "--json", str(tmp_path / "r.json"), "--experiments", "pile-fill-paper",
               "--pile-model", str(model), "--surface-depth", "0.35", "--eps", "0.02", "--threads", "1"])
    assert rc == 0 and seen[2]["surface_depth"] == 0.35 and seen[2]["eps"] == 0.02
    assert seen[2]["twin_seed"] is None and seen[2]["interleave"] is True
    assert main(["bench", "rom", "--json", str(tmp_path / "r.json"), "--experiments", "pile-fill-paper",
                 "--pile-model", str(model), "--noise-floor", "--seed", "3", "--threads", "1"]) == 0
    assert seen[3]["twin_seed"] == 1003 and seen[3]["seed"] == 3
    assert main(["bench", "rom", "--json", str(tmp_path / "r.json"), "--experiments", "pile-fill-paper",
                 "--pile-model", str(model), "--sequential", "--threads", "1"]) == 0
    assert seen[4]["interleave"] is False and seen[4]["packing"] == "settle"
    assert main(["bench", "rom", "--json", str(tmp_path / "r.json"), "--experiments", "pile-fill-paper",
                 "--pile-model", str(model), "--packing", "none", "--threads", "1"]) == 0
    assert seen[5]["packing"] is None and seen[5]["surface_depth"] == 0.15
    del seen[3:]
    for bad in (["--eps", "0"], ["--surface-depth", "-0.1"]):
        assert main(["bench", "rom", "--json", str(tmp_path / "x.json"), "--experiments", "pile-fill-paper",
                     "--pile-model", str(model), *bad]) == 2
        assert "must be" in capsys.readouterr().err
    assert len(seen) == 3 and not (tmp_path / "x.json").exists()


def test_a_numerical_failure_stops_its_experiment_and_keeps_the_others(monkeypatch, tmp_path, capsys):
    """An experiment that goes non-finite (UnstableTimeStepError) is reported in the JSON's
    ``failed`` list and on the console; the bench goes on with the next experiment, writes its
    row, and exits 1. The JSON is written after every experiment, so what ran is never lost."""
    from granrom.core.cli import main
    from granrom.core.dem.timestep import UnstableTimeStepError

    def boom(model_path, **kw):
        raise UnstableTimeStepError("non-finite particle state at t = 35.0248 s (step 644165)")

    def fine(model_path, **kw):
        return X.ExperimentResult(name="pile-discharge", mode="reduced", t_real=30.0, t_res=10.0, t_red=0.1,
                                  reduction=0.0, error=0.1, error_measure="exit-time MAD", n_particles=10)

    monkeypatch.setattr(X, "pile_fill_paper", boom)
    monkeypatch.setattr(X, "pile_discharge", fine)
    model = tmp_path / "m.h5"
    train_synthetic_model(model, "pile", load_scene_spec("pile", scale=0.5).grid(), seed=0, n_runs=3)
    out = tmp_path / "r.json"
    rc = main(["bench", "rom", "--json", str(out), "--experiments", "pile-fill-paper,pile-discharge",
               "--pile-model", str(model), "--threads", "1"])
    assert rc == 1
    doc = json.loads(out.read_text())
    assert [e["name"] for e in doc["experiments"]] == ["pile-discharge"]
    assert doc["failed"] == [{"name": "pile-fill-paper",
                              "error": "UnstableTimeStepError: non-finite particle state at t = 35.0248 s (step 644165)"}]
    text = capsys.readouterr().out
    assert "pile-fill-paper: FAILED" in text and "FAILED: pile-fill-paper" in text
