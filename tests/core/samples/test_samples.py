"""Samples: accumulator (eq. 17 time averages), HDF5 write/append/read, directories, hash."""
from __future__ import annotations

import json
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from granrom.core.cg.fields import coarse_grain
from granrom.core.samples import (SampleAccumulator, SampleSet, append_samples, dataset_hash, iter_chunks,
                                  open_samples, read_samples, write_samples)
from granrom.core.grid import GridSpec

GRID = GridSpec((0.0, 0.0, 0.0), (2.0, 1.0, 1.0), (4, 2, 2))
BLADE = GridSpec((-0.5, -0.5, 0.0), (1.0, 1.0, 1.0), (2, 2, 2), frame="body:blade")


def _particles(rng, n=60, grid=GRID, origin=None):
    o = np.asarray(grid.origin if origin is None else origin)
    x = o + rng.uniform(0.05, 0.95, (n, 3)) * np.asarray(grid.extent)
    return x, rng.normal(size=(n, 3)), rng.uniform(1, 2, n), np.full(n, 0.05)


def _random_set(rng, n, run=0, grid=GRID, nf=1):
    nv = grid.n_voxels
    return SampleSet(grid, ["j"], ["m/s"], ["fx"][:nf], ["N"][:nf],
                     P=rng.uniform(0, 1500, (n, nv)), U=rng.normal(size=(n, nv, 3)),
                     T=rng.uniform(0, 1, (n, nv)), J=rng.uniform(0, 0.5, (n, 1)),
                     F=rng.normal(size=(n, nf)), run=np.full(n, run), t=np.arange(n, dtype=float),
                     attrs={"scene_spec": {"name": "test", "n": 3}, "scale": 0.5, "seed": run},
                     runs={run: {"j": 0.1 * run, "seed": run}})


def test_accumulator_averages_snapshots_as_eq17():
    rng = np.random.default_rng(0)
    acc = SampleAccumulator(GRID, n_tau=3, control_names=["j"], force_names=["fx", "fz"], run=7)
    snaps = [_particles(rng) for _ in range(7)]
    done = [acc.add(*s, controls={"j": 0.1 * k}, forces=[k, -k], t=0.5 * k)
            for k, s in enumerate(snaps)]
    assert done == [False, False, True, False, False, True, False]
    assert acc.pending == 1 and acc.n_samples == 2
    ss = acc.pop()
    assert len(ss) == 2 and acc.n_samples == 0 and acc.pending == 1
    fields = [coarse_grain(*s, GRID) for s in snaps]
    for n in range(2):
        w = fields[3 * n:3 * n + 3]
        np.testing.assert_allclose(ss.P[n], np.mean([f.mass_density for f in w], 0), rtol=1e-6)
        np.testing.assert_allclose(ss.U[n], np.mean([f.velocity for f in w], 0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(ss.T[n], np.mean([f.temperature for f in w], 0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ss.J[:, 0], [0.1, 0.4], rtol=1e-6)
    np.testing.assert_allclose(ss.F, [[1, -1], [4, -4]])
    np.testing.assert_array_equal(ss.t, [0.0, 1.5])
    np.testing.assert_array_equal(ss.run, [7, 7])
    assert ss.P.dtype == np.float32 and ss.U.shape == (2, GRID.n_voxels, 3)
    assert ss.attrs["n_tau"] == 3 and ss.attrs["cg_method"] == "heaviside"


def test_accumulator_uniform_motion_and_mass_weighted_velocity():
    rng = np.random.default_rng(1)
    c = np.array([0.3, 0.0, -0.2])
    x, _, m, r = _particles(rng, 200)
    v = np.tile(c, (200, 1))
    for avg in ("snapshot", "mass"):
        acc = SampleAccumulator(GRID, 2, ["j"], velocity_average=avg)
        acc.add(x, v, m, r, [0.0])
        acc.add(x, v, m, r, [0.0])
        ss = acc.pop()
        occ = ss.P[0] > 0
        np.testing.assert_allclose(ss.U[0][occ], np.tile(c, (occ.sum(), 1)), rtol=1e-6)
        assert np.abs(ss.T).max() < 1e-10
    # one snapshot with material, one empty: eq. 17 halves U, the mass-weighted mean does not
    res = {}
    for avg in ("snapshot", "mass"):
        acc = SampleAccumulator(GRID, 2, ["j"], velocity_average=avg)
        acc.add(x, v, m, r, [0.0])
        acc.add(np.zeros((0, 3)), np.zeros((0, 3)), [], [], [0.0])
        res[avg] = acc.pop()
    occ = res["mass"].P[0] > 0
    np.testing.assert_allclose(res["snapshot"].U[0][occ], 0.5 * res["mass"].U[0][occ], rtol=1e-6)


def test_accumulator_body_frame_and_snapshot_objects():
    rng = np.random.default_rng(2)
    acc = SampleAccumulator(BLADE, 1, ["vx", "depth"], ["fx"], control_units=["m/s", "m"])
    body = np.array([3.0, 0.0, 0.5])
    x, v, m, r = _particles(rng, 40, BLADE, origin=BLADE.world_origin(body))
    with pytest.raises(ValueError, match="origin"):
        acc.add(x, v, m, r, [1.0, 0.1], [5.0])
    snap = SimpleNamespace(t=2.0, x=x, v=v, mass=m, radius=r, controls={"vx": 1.0, "depth": 0.1})
    assert acc.add_snapshot(snap, forces={"fx": 5.0}, origin=BLADE.world_origin(body))
    ss = acc.pop()
    np.testing.assert_allclose(ss.P[0].sum() * BLADE.voxel_volume, m.sum(), rtol=1e-6)
    assert ss.t[0] == 2.0 and ss.control_units == ["m/s", "m"]


def test_accumulator_bad_input():
    acc = SampleAccumulator(GRID, 2, ["j"], ["fx"])
    x, v, m, r = _particles(np.random.default_rng(3))
    with pytest.raises(ValueError, match="missing"):
        acc.add(x, v, m, r, {"k": 1.0}, [0.0])
    with pytest.raises(ValueError, match="forces"):
        acc.add(x, v, m, r, [1.0], None)
    with pytest.raises(ValueError):
        SampleAccumulator(GRID, 0, ["j"])
    with pytest.raises(ValueError):
        SampleAccumulator(GRID, 1, ["j"], velocity_average="median")


def test_write_read_round_trip_with_h5py_alone(tmp_path):
    rng = np.random.default_rng(4)
    ss = _random_set(rng, 5, run=2)
    p = write_samples(tmp_path / "a.h5", ss)
    with pytest.raises(FileExistsError):
        write_samples(p, ss)
    back = read_samples(p)
    for name in ("P", "U", "T", "J", "F", "run", "t"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ss, name))
    assert back.grid == GRID and back.control_names == ["j"] and back.force_units == ["N"]
    assert back.attrs["scene_spec"] == {"name": "test", "n": 3} and back.attrs["scale"] == 0.5
    assert "granrom_version" in back.attrs and back.runs == {2: {"j": 0.2, "seed": 2}}
    # the documented layout, with h5py only
    with h5py.File(p, "r") as h5:
        assert h5.attrs["format"] == "granrom.samples"
        assert GridSpec.from_json(h5.attrs["grid"]) == GRID
        assert json.loads(h5.attrs["control_names"]) == ["j"]
        d = h5["samples/U"]
        assert d.dtype == np.float32 and d.shape == (5, GRID.n_voxels, 3)
        assert d.compression == "gzip" and d.maxshape[0] is None and d.attrs["units"] == "m/s"
        assert json.loads(h5["runs/params"][0]) == {"j": 0.2, "seed": 2}
    assert not list(tmp_path.glob("*.tmp"))


def test_append_grows_one_file_and_checks_compatibility(tmp_path):
    rng = np.random.default_rng(5)
    p = tmp_path / "all.h5"
    sets = [_random_set(rng, k + 1, run=k) for k in range(3)]
    for s in sets:
        append_samples(p, s)
    back = read_samples(p)
    assert len(back) == 6
    np.testing.assert_array_equal(back.run, [0, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(back.P, np.concatenate([s.P for s in sets]).astype(np.float32))
    assert sorted(back.runs) == [0, 1, 2]
    other = _random_set(rng, 1, grid=GridSpec((0, 0, 0), (1, 1, 1), (2, 2, 2)))
    with pytest.raises(ValueError, match="grids differ"):
        append_samples(p, other)
    with pytest.raises(ValueError, match="force names"):
        append_samples(p, _random_set(rng, 1, nf=0))


def test_directory_of_runs_keeps_runs_distinct_and_hash_is_layout_independent(tmp_path):
    rng = np.random.default_rng(6)
    d = tmp_path / "runs"
    d.mkdir()
    a, b, c = _random_set(rng, 3, run=0), _random_set(rng, 2, run=1), _random_set(rng, 4, run=0)
    write_samples(d / "run_000.h5", a)
    write_samples(d / "run_001.h5", b, compression="lzf")
    (d / "manifest.json").write_text("{}")
    (d / "run_002.h5.123.tmp").write_bytes(b"partial")
    ab = read_samples(d)
    np.testing.assert_array_equal(ab.run, [0, 0, 0, 1, 1])
    # one file holding the same samples has the same content hash
    one = tmp_path / "one.h5"
    append_samples(one, a)
    append_samples(one, b)
    assert dataset_hash(d) == dataset_hash(one)
    assert dataset_hash(d).startswith("sha256:")
    # a third file reusing run 0 is shifted so the runs stay distinct
    write_samples(d / "run_002.h5", c)
    abc = read_samples(d)
    np.testing.assert_array_equal(abc.run, [0, 0, 0, 1, 1, 2, 2, 2, 2])
    assert abc.runs[2] == c.runs[0] and abc.attrs["source_files"][2] == "run_002.h5"
    assert dataset_hash(d) != dataset_hash(one)
    # changing one value changes the hash
    with h5py.File(d / "run_002.h5", "a") as h5:
        h5["samples/P"][0, 0] += 1.0
    h1 = dataset_hash(d)
    assert h1 != dataset_hash(one)


def test_lazy_reads_and_chunks(tmp_path):
    rng = np.random.default_rng(7)
    d = tmp_path / "runs"
    d.mkdir()
    sets = [_random_set(rng, n, run=k) for k, n in enumerate((5, 3, 4))]
    for k, s in enumerate(sets):
        write_samples(d / f"r{k}.h5", s)
    full = read_samples(d)
    reader = open_samples(d)
    assert len(reader) == 12 and reader.grid == GRID
    part = reader.read(fields=("P", "J"), start=4, stop=9)
    assert part.U is None and len(part) == 5
    np.testing.assert_array_equal(part.P, full.P[4:9])
    chunks = list(iter_chunks(d, chunk_size=2, fields=("U", "run")))
    assert [len(c) for c in chunks] == [2, 2, 1, 2, 1, 2, 2]  # never spanning files
    np.testing.assert_array_equal(np.concatenate([c.U for c in chunks]), full.U)
    np.testing.assert_array_equal(np.concatenate([c.run for c in chunks]), full.run)
    with pytest.raises(ValueError, match="unknown fields"):
        reader.read(fields=("X",))


def test_empty_and_invalid_sets(tmp_path):
    e = SampleSet.empty(GRID, ["j"], [])
    p = write_samples(tmp_path / "e.h5", e)
    back = read_samples(p)
    assert len(back) == 0 and back.F.shape == (0, 0) and back.U.shape == (0, GRID.n_voxels, 3)
    append_samples(p, _random_set(np.random.default_rng(8), 2, nf=0))
    assert len(read_samples(p)) == 2 and read_samples(p).F.shape == (2, 0)
    with pytest.raises(ValueError, match="shape"):
        SampleSet(GRID, ["j"], [""], [], [], P=np.zeros((2, 3)), U=None, T=None, J=None, F=None,
                  run=None, t=None)
    with pytest.raises(ValueError, match="rows"):
        SampleSet(GRID, ["j"], [""], [], [], P=np.zeros((2, 16)), U=None, T=None,
                  J=np.zeros((3, 1)), F=None, run=None, t=None)
    with pytest.raises(FileNotFoundError):
        read_samples(tmp_path / "missing.h5")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(ValueError):
        read_samples(tmp_path / "junk.h5")


def test_accumulator_for_scene_uses_scene_names_state_and_body_origin():
    rng = np.random.default_rng(9)
    n = 30
    body = np.array([2.0, 0.0, 0.3])
    x, v, m, r = _particles(rng, n, BLADE, origin=BLADE.world_origin(body))
    flags = np.zeros(n + 5, np.uint8)
    flags[:5] = 8  # excluded below
    pad = lambda a: np.concatenate([a, np.zeros((5,) + a.shape[1:])])  # capacity rows beyond n
    parts = SimpleNamespace(x=pad(x), v=pad(v), mass=pad(m), radius=pad(r), flags=flags, n=n)
    scene = SimpleNamespace(
        grid=BLADE, name="blade", seed=3, control_names=("blade_velocity",),
        control_units={"blade_velocity": "m/s"}, force_names=("fx", "fy", "fz"),
        force_units=("N", "N", "N"), sim=SimpleNamespace(particles=parts, t=1.25),
        spec_dict=lambda: {"scene": "blade", "scale": 0.2}, control_vector=lambda: np.array([0.8]),
        forces=lambda: np.array([1.0, 2.0, 3.0]), body_position=lambda: body)
    acc = SampleAccumulator.for_scene(scene, n_tau=1, run=4)
    assert acc.add_scene(scene, exclude_flags=8)
    ss = acc.pop()
    ref = coarse_grain(x[5:], v[5:], m[5:], r[5:], BLADE, origin=BLADE.world_origin(body))
    np.testing.assert_allclose(ss.P[0], ref.mass_density, rtol=1e-6)
    np.testing.assert_allclose(ss.F[0], [1, 2, 3])
    assert ss.J[0, 0] == pytest.approx(0.8) and ss.t[0] == 1.25 and ss.run[0] == 4
    assert ss.control_units == ["m/s"] and ss.force_names == ["fx", "fy", "fz"]
    assert ss.attrs["scene_spec"] == {"scene": "blade", "scale": 0.2}
    assert ss.attrs["scale"] == 0.2 and ss.attrs["seed"] == 3
