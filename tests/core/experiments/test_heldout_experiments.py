"""The held-out experiments (``bench rom --experiments heldout-pile heldout-blade``) and a
user's ``--profile`` on tiny cases with synthetic models: the rows carry the fields issue 15
asks for; every experiment reports its extrapolation; the scale follows the model."""
from __future__ import annotations

import json

import numpy as np
import pytest

from granrom.core import experiments as X
from granrom.core.experiments import heldout as H
from granrom.core.profiles import Profile, phases_profile
from granrom.core.rom.train import train_synthetic_model
from granrom.core.scene.spec import load_scene_spec

SCALE = 0.25



PILE_KEYS = {"speedup", "accuracy", "error_measure", "profiles", "extrapolated_fraction", "per_profile",
             "exit_mad_over_mean_exit", "exit_mad_over_discharge_duration", "E_v", "E_v_weighted"}


def test_heldout_pile_small(pile_model, pile_state, tmp_path):
    r = H.heldout_pile(pile_model, k=3, duration=0.4, sample_dt=0.2, state=pile_state)
    row = json.loads(json.dumps(r.row(), default=float))
    assert PILE_KEYS <= set(row) and row["profiles"] == 3 and row["name"] == "heldout-pile"
    assert [p["kind"] for p in row["per_profile"]] == ["smooth", "step", "fill-discharge"]
    assert row["per_profile"][2]["emitter"] is True
    assert row["speedup"] == pytest.approx(float(np.median([p["speedup"] for p in row["per_profile"]])))
    ex = row["extrapolation"]
    assert ex["predictions"] == sum(p["extrapolation"]["predictions"] for p in row["per_profile"]) > 0
    assert 0.0 <= row["extrapolated_fraction"] <= 1.0
    for p in row["per_profile"]:
        assert p["E_h_samples"] >= 1 and np.isfinite(p["E_h_mean"])
    s = r.series["profiles"][0]
    assert len(s["t"]) == len(s["E_h"]) == 2
    (png,) = H.plot_profiles_result(r, tmp_path / "plots")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_heldout_pile_noise_floor_is_the_same_experiment_resolved_twice(pile_model, pile_state, tmp_path,
                                                                        monkeypatch):
    """noise_floor runs a resolved twin per profile from the state with the positions moved: with
    the move switched off the twin is the resolved run itself (floor exactly 0: the same experiment,
    deterministic); with a move the floor is reported per profile and as the median
    accuracy_floor, and drawn in the plot."""
    import importlib

    PD = importlib.import_module("granrom.core.experiments.pile_discharge")  # the module, not the function

    moved = H.heldout_pile(pile_model, k=1, duration=0.4, sample_dt=0.2, state=pile_state, noise_floor=1e-6)
    fl = moved.per_profile[0]["floor"]
    assert fl["E_h_samples"] == moved.per_profile[0]["E_h_samples"] == 2
    assert np.isfinite(fl["E_h_mean"]) and fl["E_h_mean"] >= 0.0
    assert moved.summary["accuracy_floor"] == pytest.approx(1.0 - fl["E_h_mean"])
    assert moved.summary["noise_floor_perturbation_m"] == 1e-6
    assert len(moved.series["profiles"][0]["E_h_floor"]) == 2
    (png,) = H.plot_profiles_result(moved, tmp_path / "plots")
    assert png.exists()
    monkeypatch.setattr(PD, "perturb_positions", lambda p, amplitude, seed=0: None)
    same = H.heldout_pile(pile_model, k=1, duration=0.4, sample_dt=0.2, state=pile_state, noise_floor=1e-6)
    assert same.per_profile[0]["floor"]["E_h_mean"] == 0.0 and same.summary["accuracy_floor"] == 1.0
    assert same.per_profile[0]["floor"]["exit_bias_s"] in (0.0, None)
    with pytest.raises(ValueError):  # refused before any run
        H.heldout_pile(pile_model, k=1, duration=0.4, sample_dt=0.2, state=pile_state, noise_floor=0.0)
    spec = load_scene_spec("pile", scale=SCALE)
    with pytest.raises(ValueError):
        PD.pile_twin_run(X.common.load_predictor(pile_model), spec, pile_state,
                         Profile("c", [0.0], {"outlet_velocity": [0.3]}), 0.2, amplitude=0.0)


def test_a_constant_profile_is_the_built_in_discharge(pile_model, pile_state):
    """pile_profile_run under a constant profile exits the particles at the times
    pile-discharge's resolved run does (the same machinery)."""
    from granrom.core.experiments.pile_discharge import pile_profile_run

    spec = load_scene_spec("pile", scale=SCALE)
    pred = X.common.load_predictor(pile_model)
    prof = Profile("c", [0.0], {"outlet_velocity": [0.5]})
    run = pile_profile_run(pred, spec, pile_state, prof, 0.4, sample_dt=0.2, surfaces=False)
    ref = X.pile_discharge(pile_model, scale=SCALE, j=0.5, duration=0.4, sample_dt=0.2, state=pile_state)
    assert len(run["t"]) == len(ref.series["t"]) == 2
    np.testing.assert_allclose(run["E_v"], ref.series["E_v"], rtol=1e-9)
    assert ref.extrapolated_fraction is not None and ref.row()["extrapolated_fraction"] == ref.extrapolated_fraction


@pytest.mark.slow
def test_heldout_blade_small(tmp_path):
    grid = load_scene_spec("blade", scale=SCALE).grid()
    model = train_synthetic_model(tmp_path / "blade.h5", scene="blade", grid=grid, seed=0)
    profs = [phases_profile([(0.2, 1.0, -0.5), (0.2, 1.0, 0.0), (0.1, 0.0, 0.5)], "p1")]
    r = H.heldout_blade(model, profiles=profs)
    row = r.row()
    assert {"speedup", "accuracy", "force_rel_error", "E_v", "per_profile", "extrapolated_fraction"} <= set(row)
    p = row["per_profile"][0]
    assert p["t_push"] == [pytest.approx(0.2), pytest.approx(0.4)] and p["duration_s"] == pytest.approx(0.5)
    assert p["extrapolation"]["predictions"] >= 2
    assert "floor" not in p and "accuracy_floor" not in r.summary
    (png,) = H.plot_profiles_result(r, tmp_path / "plots")
    assert png.exists()


def test_heldout_blade_noise_floor(tmp_path, monkeypatch):
    """The blade's resolved twin is the same bed and trajectory resolved again: with its move of
    the particles switched off it is the resolved run itself (final-surface E_h and push fx error
    exactly 0); the move itself is a seeded normal deviate of the given size."""
    import importlib

    from granrom.core.dem.state import Particles
    from granrom.core.experiments.common import perturb_positions

    B = importlib.import_module("granrom.core.experiments.blade")  # the module, not the function
    grid = load_scene_spec("blade", scale=SCALE).grid()
    model = train_synthetic_model(tmp_path / "blade.h5", scene="blade", grid=grid, seed=0)
    profs = [phases_profile([(0.2, 1.0, -0.5), (0.5, 1.0, 0.0), (0.1, 0.0, 0.5)], "p1")]  # 2 push samples
    monkeypatch.setattr(B, "perturb_positions", lambda p, amplitude, seed=0: None)
    same = H.heldout_blade(model, profiles=profs, noise_floor=1e-6)
    fl = same.per_profile[0]["floor"]
    assert fl["perturbation_m"] == 1e-6 and fl["E_h_final"] == 0.0 and fl["force_rel_error"] == 0.0
    assert same.summary["accuracy_floor"] == 1.0 and same.summary["force_rel_error_floor"] == 0.0
    p = Particles.from_arrays(np.zeros((2000, 3)), np.full(2000, 0.05), 2500.0)
    perturb_positions(p, 1e-6, seed=3)
    assert np.std(p.x[: p.n]) == pytest.approx(1e-6, rel=0.05)
    q = Particles.from_arrays(np.zeros((2000, 3)), np.full(2000, 0.05), 2500.0)
    perturb_positions(q, 1e-6, seed=3)
    assert np.array_equal(p.x[: p.n], q.x[: q.n])
    with pytest.raises(ValueError):
        B.blade(model, scale=SCALE, trajectory=profs[0], twin=-1.0)
    with pytest.raises(ValueError):
        H.heldout_blade(model, profiles=profs, noise_floor=float("nan"))


def test_bench_rom_without_matplotlib_writes_the_json_and_skips_the_plots(pile_model, pile_state, tmp_path,
                                                                         monkeypatch, capsys):
    """A long bench run must not end in an error for want of the plot extra: the JSON is written,
    the plots are skipped, and it says so before the runs start."""
    from granrom.core.cli import main
    from granrom.core.experiments import commands as EC

    monkeypatch.setattr(EC, "_plots_available", lambda: False)
    out = tmp_path / "r.json"
    rc = main(["bench", "rom", "--json", str(out), "--experiments", "heldout-pile", "--pile-model", str(pile_model),
               "--profiles", "1", "--heldout-time", "0.3", "--pile-state", str(pile_state), "--threads", "1"])
    assert rc == 0
    assert json.loads(out.read_text())["experiments"][0]["name"] == "heldout-pile"
    assert not (tmp_path / "r-plots").exists()
    text = capsys.readouterr().out
    assert text.index("matplotlib is not installed") < text.index("heldout-pile") and "and 0 plots" in text

def test_bench_rom_cli_heldout_pile_and_profile_file(pile_model, pile_state, tmp_path):
    from granrom.core.cli import main

    prof = tmp_path / "mine.csv"
    prof.write_text("# interp: step\nt,outlet_velocity\n0,0.2\n0.1,0.4\n0.3,0.4\n")
    out = tmp_path / "r.json"
    rc = main(["bench", "rom", "--json", str(out), "--experiments", "heldout-pile,", "--pile-model", str(pile_model),
               "--profiles", "1", "--heldout-time", "0.3", "--pile-state", str(pile_state), "--profile", str(prof),
               "--threads", "1"])
    assert rc == 0
    doc = json.loads(out.read_text())
    names = [e["name"] for e in doc["experiments"]]
    assert names == ["heldout-pile", "profile-pile"]
    for e in doc["experiments"]:
        assert "extrapolated_fraction" in e
    assert doc["experiments"][0]["profiles"] == 1 and doc["experiments"][1]["per_profile"][0]["duration_s"] == 0.3
    assert doc["experiments"][1]["per_profile"][0]["profile"] == str(prof)
    assert (tmp_path / "r-plots" / "heldout-pile.png").exists()


def test_bench_rom_refuses_bad_input(tmp_path, capsys):
    from granrom.core.cli import main
    from granrom.core.experiments.commands import _shipped

    blade = _shipped("blade")
    if blade is None:
        pytest.skip("no shipped blade model")
    assert H.model_scale(blade) == pytest.approx(0.25)
    assert main(["bench", "rom", "--json", str(tmp_path / "x.json"), "--experiments", "blade",
                 "--blade-scale", "0.5"]) == 2
    assert "does not match the blade model" in capsys.readouterr().err
    assert main(["bench", "rom", "--json", str(tmp_path / "x.json"), "--experiments", "nope"]) == 2
    assert "unknown experiment" in capsys.readouterr().err
    assert main(["bench", "rom", "--json", str(tmp_path / "x.json"), "--experiments", "heldout-pile",
                 "--noise-floor", "-1"]) == 2
    assert "--noise-floor must be" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("t,outlet_velocity,shovel\n0,1,2\n")
    assert main(["bench", "rom", "--json", str(tmp_path / "x.json"), "--profile", str(bad)]) == 2
    assert "unknown control(s) ['shovel']" in capsys.readouterr().err


def test_bench_rom_sweep_places_the_levers_on_the_heldout_profiles(pile_model, pile_state, tmp_path, monkeypatch):
    """--sweep with heldout-pile: one point per reduced setting on the same held-out profiles, each
    resolved profile run done once, and the speed-against-error plot."""
    import importlib

    from granrom.core.cli import main

    PD = importlib.import_module("granrom.core.experiments.pile_discharge")
    PD._RESOLVED_CACHE.clear()
    calls = []
    real = PD._pile_discharge_resolved

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(PD, "_pile_discharge_resolved", counting)
    out = tmp_path / "s.json"
    rc = main(["bench", "rom", "--json", str(out), "--experiments", "heldout-pile", "--pile-model", str(pile_model),
               "--profiles", "2", "--heldout-time", "0.3", "--pile-state", str(pile_state), "--sweep",
               "--threads", "1"])
    assert rc == 0
    doc = json.loads(out.read_text())
    settings = [p["setting"] for p in doc["sweep"]]
    assert len(settings) == 11 and all(s.startswith("heldout-pile dt_red=") for s in settings)
    assert settings[-6].endswith("divergence-free field") and settings[-5].endswith("walls closed")
    assert settings[-4].endswith("piston outflow") and settings[-3].endswith("packing relax")
    assert settings[-2].endswith("packing settle")
    assert settings[-1].endswith("outlet boundary off")  # the default is on: the sweep shows the other
    assert all(np.isfinite(p["speedup"]) and np.isfinite(p["accuracy"]) and p["accuracy"] <= 1.0 for p in doc["sweep"])
    assert len(calls) == 2  # two profiles, resolved once each for the experiment and all eleven sweep points
    assert (tmp_path / "s-plots" / "sweep.png").exists()


@pytest.mark.slow
def test_heldout_blade_release_exits_and_reused_resolved_runs(tmp_path, monkeypatch):
    """``exits="release"`` runs the same experiment with the leaving particles resolved (recorded
    in the settings; the reduced run differs, the resolved one is the same); ``reuse_resolved``
    resolves each profile once per process."""
    import importlib

    B = importlib.import_module("granrom.core.experiments.blade")
    B._RESOLVED_CACHE.clear()
    grid = load_scene_spec("blade", scale=SCALE).grid()
    model = train_synthetic_model(tmp_path / "blade.h5", scene="blade", grid=grid, seed=0)
    profs = [phases_profile([(0.3, 1.0, -0.3), (0.3, 1.0, 0.3)], "p1")]
    calls = []
    real = B.blade

    def counting(*a, **k):
        calls.append(k.get("exits"))
        return real(*a, **k)

    monkeypatch.setattr(B, "blade", counting)
    frz = H.heldout_blade(model, profiles=profs, reuse_resolved=True)
    rel = H.heldout_blade(model, profiles=profs, exits="release", reuse_resolved=True)
    assert calls == ["freeze", "release"] and len(B._RESOLVED_CACHE) == 1
    assert frz.settings["exits"] == "freeze" and rel.settings["exits"] == "release"
    assert rel.t_res == frz.t_res  # the resolved run (and its timing) reused
    a, b = frz.per_profile[0], rel.per_profile[0]
    assert np.isfinite(b["E_h_final"]) and b["E_h_final"] != a["E_h_final"]
    with pytest.raises(ValueError, match="needs the engine"):
        from granrom.core.rom.scene import ReducedScene
        from granrom.core.experiments.common import load_predictor

        ReducedScene(load_scene_spec("blade", scale=SCALE), load_predictor(model), "reduced", exits="release")


def _fake_blade_result(k: dict):
    """A stand-in heldout-blade result for the CLI wiring tests (no simulation)."""
    return H.ProfilesResult(name="heldout-blade", mode="reduced", t_real=1.0, t_res=10.0, t_red=0.1, reduction=0.0,
                            error=0.25, error_measure="final-surface E_h", n_particles=10,
                            settings={"dt_red": k.get("dt_red", 1 / 60)}, summary={"speedup": 100.0},
                            per_profile=[], series={})


def _blade_sweep_cli(tmp_path, expect_rc: int):
    """``bench rom --experiments heldout-blade --sweep`` on a synthetic blade model (heldout_blade
    patched by the caller); returns the JSON path."""
    from granrom.core.cli import main

    grid = load_scene_spec("blade", scale=SCALE).grid()
    model = train_synthetic_model(tmp_path / "blade.h5", scene="blade", grid=grid, seed=0)
    out = tmp_path / "s.json"
    assert main(["bench", "rom", "--json", str(out), "--experiments", "heldout-blade", "--blade-model", str(model),
                 "--profiles", "2", "--sweep", "--threads", "1"]) == expect_rc
    return out


def test_bench_rom_sweep_places_the_blade_levers(tmp_path, monkeypatch):
    """--sweep with heldout-blade: the reduced step, the other exits and the packing corrections,
    each a point on the same held-out profiles with the resolved runs reused."""
    seen = []

    def fake(model_path, **k):
        seen.append(k)
        return _fake_blade_result(k)

    monkeypatch.setattr(H, "heldout_blade", fake)
    out = _blade_sweep_cli(tmp_path, expect_rc=0)
    settings = [p["setting"] for p in json.loads(out.read_text())["sweep"]]
    assert settings == ["heldout-blade as run (dt_red=0.0167, exits freeze)", "heldout-blade dt_red=0.0333", "heldout-blade dt_red=0.1", "heldout-blade exits release",
                        "heldout-blade packing relax", "heldout-blade packing settle"]
    assert all(k["reuse_resolved"] for k in seen) and seen[0]["exits"] == "freeze"
    assert seen[3]["exits"] == "release" and seen[4]["packing"] == "relax"


def test_bench_rom_sweep_after_a_failed_heldout_blade_is_skipped(tmp_path, monkeypatch):
    """A heldout-blade that fails numerically is reported in ``failed``; its --sweep, which
    needs the experiment's own run, is skipped instead of ending the bench."""
    from granrom.core.dem.timestep import UnstableTimeStepError

    def boom(model_path, **k):
        raise UnstableTimeStepError("a particle moved 0.2 m in one step")

    monkeypatch.setattr(H, "heldout_blade", boom)
    out = _blade_sweep_cli(tmp_path, expect_rc=1)
    doc = json.loads(out.read_text())
    assert doc["failed"][0]["name"] == "heldout-blade" and doc["sweep"] == []


def test_bench_rom_sweep_point_that_fails_is_listed_and_the_others_run(tmp_path, monkeypatch):
    """A sweep point that fails numerically (the full-width blade with --exits release once moved
    a particle beyond the skin) is written as ``{"setting", "failed"}``; the other points still
    run, the JSON and the plot are written, the command exits 1."""
    from granrom.core.dem.timestep import UnstableTimeStepError

    def fake(model_path, **k):
        if k.get("dt_red") == 1 / 30:
            raise UnstableTimeStepError("a particle moved 0.0252 m in one step (> skin 0.02 m)")
        return _fake_blade_result(k)

    monkeypatch.setattr(H, "heldout_blade", fake)
    out = _blade_sweep_cli(tmp_path, expect_rc=1)
    sweep = json.loads(out.read_text())["sweep"]
    assert sweep[1] == {"setting": "heldout-blade dt_red=0.0333",
                        "failed": "UnstableTimeStepError: a particle moved 0.0252 m in one step (> skin 0.02 m)"}
    assert len(sweep) == 6 and all("speedup" in p for i, p in enumerate(sweep) if i != 1)
    assert (tmp_path / "s-plots" / "sweep.png").exists()
