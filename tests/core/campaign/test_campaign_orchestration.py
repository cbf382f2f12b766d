"""Campaign bookkeeping: atomic run files, manifest, resume, failures, local pool and Dask."""
import json
import os
from pathlib import Path

import numpy as np
import pytest

from granrom.core.campaign.runner import Campaign, RunSpec, execute_run, latin_hypercube

KIND = "campaign_kinds:write_value"


def _specs(n, fail=()):
    return [RunSpec(run_id=f"r{i:03d}", kind=KIND, params={"value": i, "fail": i in fail}, seed=i)
            for i in range(n)]


def test_runspec_validation():
    with pytest.raises(ValueError):
        RunSpec(run_id="../x", kind=KIND)
    with pytest.raises(ValueError):
        RunSpec(run_id="a", kind="no-such-kind")


def test_execute_run_atomic_and_failure(tmp_path):
    (tmp_path / "runs").mkdir()
    ok = execute_run(_specs(1)[0].to_dict(), str(tmp_path))
    assert ok["status"] == "done" and len(ok["sha256"]) == 64
    bad = execute_run(RunSpec("r9", KIND, params={"fail": True}).to_dict(), str(tmp_path))
    assert bad["status"] == "failed" and "planned failure" in bad["error"]
    # no temporary or partial files left behind
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["r000.h5"]


def test_campaign_serial_resume_and_failures(tmp_path):
    c = Campaign(tmp_path, _specs(5, fail={3}), meta={"scene": "test"})
    s = c.run(workers=1, progress=False)
    assert s == {**s, "done": 4, "failed": 1, "runs": 5}
    man = json.loads((tmp_path / "manifest.json").read_text())
    rec = {r["spec"]["run_id"]: r for r in man["runs"]}
    assert rec["r003"]["status"] == "failed" and "planned failure" in rec["r003"]["error"]
    assert rec["r001"]["wall_time_s"] > 0
    # resume: finished runs are skipped (their files are untouched), the failed one is retried
    mtime = os.stat(tmp_path / "runs" / "r001.h5").st_mtime_ns
    c2 = Campaign(tmp_path, _specs(5, fail={3}))
    assert [s.run_id for s in c2.todo()] == ["r003"]
    c2.run(workers=1, progress=False)
    assert os.stat(tmp_path / "runs" / "r001.h5").st_mtime_ns == mtime
    # a corrupted file (hash mismatch) is redone
    (tmp_path / "runs" / "r002.h5").write_bytes(b"garbage")
    assert "r002" in [s.run_id for s in Campaign(tmp_path, []).todo()]


def test_campaign_refuses_other_campaign_folder(tmp_path):
    Campaign(tmp_path, _specs(2))
    other = [RunSpec("r000", KIND, params={"value": 99})]
    with pytest.raises(ValueError, match="different campaign"):
        Campaign(tmp_path, other)


def test_campaign_phases_in_order(tmp_path):
    specs = [RunSpec("a", KIND, phase=0, params={"value": 1}),
             RunSpec("b", KIND, phase=1, params={"value": 2, "needs": "a"})]
    Campaign(tmp_path, specs).run(workers=1, progress=False)
    assert (tmp_path / "runs" / "b.h5").read_text() == "2 after 1"


def test_campaign_process_pool(tmp_path):
    s = Campaign(tmp_path, _specs(4)).run(workers=2, progress=False)
    assert s["done"] == 4
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [f"r{i:03d}.h5" for i in range(4)]


def test_campaign_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        s = Campaign(tmp_path, _specs(3, fail={1})).run(scheduler=client, progress=False)
    assert s["done"] == 2 and s["failed"] == 1


def test_latin_hypercube_strata():
    pts = np.array(latin_hypercube(10, [(0.0, 0.5), (0.0, 149.0), (1.0, 1.0)], seed=1))
    assert pts.shape == (10, 3)
    # one point per stratum in each varying dimension
    assert sorted(np.floor(pts[:, 0] / 0.05).astype(int)) == list(range(10))
    assert np.all(pts[:, 2] == 1.0)


def test_second_seed_extends_a_campaign_folder(tmp_path):
    from granrom.core.campaign.plans import plan, profile

    prof = profile("pile", "quick")
    a, b = plan("pile", prof, seed=0), plan("pile", prof, seed=1)
    assert not {s.run_id for s in a} & {s.run_id for s in b}
    assert all(s.params["initial"].startswith("s1-") for s in b if s.kind == "pile-discharge")
    Campaign(tmp_path, a)
    c = Campaign(tmp_path, b)  # same folder, more runs: accepted
    assert len(c.records) == len(a) + len(b)


def test_two_campaign_processes_on_one_folder_keep_each_others_records(tmp_path):
    a = Campaign(tmp_path, _specs(2))
    b = Campaign(tmp_path, [RunSpec("other", KIND, params={"value": 7})])
    a.run(workers=1, progress=False)   # a's saves must not drop b's planned run
    mtime = os.stat(tmp_path / "runs" / "r000.h5").st_mtime_ns
    b.run(workers=1, progress=False)   # b's saves must not forget a's finished runs
    assert os.stat(tmp_path / "runs" / "r000.h5").st_mtime_ns == mtime  # b did not redo a's runs
    c = Campaign(tmp_path, [])
    assert {r: c.records[r].status for r in c.records} == {"r000": "done", "r001": "done", "other": "done"}
    assert c.todo() == []


def test_a_run_starts_when_its_own_input_is_done_and_later_phases_go_first(tmp_path):
    """b needs only a: it runs right after a, before the unrelated phase-0 run c; d needs the
    failed run f and is not started (it stays pending for the next command)."""
    specs = [RunSpec("a", KIND, phase=0, params={"value": 1}),
             RunSpec("c", KIND, phase=0, params={"value": 3}),
             RunSpec("f", KIND, phase=0, params={"value": 5, "fail": True}),
             RunSpec("b", KIND, phase=1, params={"value": 2, "needs": "a"}),
             RunSpec("d", KIND, phase=1, params={"value": 4, "needs": "f"}),
             RunSpec("e", KIND, phase=2, params={"value": 6})]  # names nothing: waits for all of 0 and 1
    c = Campaign(tmp_path, specs)
    assert c.needs(specs[3]) == {"a"} and c.needs(specs[5]) == {"a", "c", "f", "b", "d"}
    s = c.run(workers=1, progress=False)
    assert s == {**s, "done": 3, "failed": 1, "pending": 2}
    t = {r: os.stat(tmp_path / "runs" / f"{r}.h5").st_mtime_ns for r in "abc"}
    assert t["a"] < t["b"] < t["c"]
    assert (tmp_path / "runs" / "b.h5").read_text() == "2 after 1"
    assert {s.run_id for s in Campaign(tmp_path, []).todo()} == {"f", "d", "e"}


def test_process_pool_hands_out_runs_as_their_inputs_finish(tmp_path):
    specs = [RunSpec(f"i{k}", KIND, phase=0, params={"value": k}) for k in range(2)]
    specs += [RunSpec(f"d{k}", KIND, phase=1, params={"value": 10 + k, "needs": f"i{k % 2}"}) for k in range(4)]
    s = Campaign(tmp_path, specs).run(workers=2, progress=False)
    assert s["done"] == 6
    assert (tmp_path / "runs" / "d3.h5").read_text() == "13 after 1"
