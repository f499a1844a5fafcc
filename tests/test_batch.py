"""seamsim.batch and its local pool: inputs and manifests, job names, resume, summary, progress,
a real pool run where one worker is killed, and Ctrl-C (a real SIGINT) with what a re-run does.

The pool runs use the smallest garments there are (two 10-12 cm squares sewn along one side, 2 cm
cells, in free space, a fraction of a simulated second): the pool is under test, not the physics.
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import os
import signal
from pathlib import Path

import pytest

from conftest import PATTERNS_DIR, two_rects
from seamsim import batch, cli
from seamsim.batch import BatchError, BatchProgress, Job, collect_jobs, job_id, needs_run, plan, run_batch

FAST = {"body": "none", "sew_time_max": 0.1, "drape_time_max": 0.05, "drape_time_min": 0.0}
SLOW = {"body": "none", "sew_time_max": 0.1, "drape_time_max": 60.0, "eq_speed": 0.0, "wall_cap_s": 90.0}


def _pattern(tmp_path: Path, name: str, w: float = 10.0, h: float = 10.0) -> Path:
    p = tmp_path / f"{name}.json"
    p.write_text(json.dumps(two_rects(w, h, 2.0, name=name)))
    return p


def _jobs(*items: tuple[Path, dict]) -> list[Job]:
    return [Job(source=str(p), pattern=p, options=dict(o)) for p, o in items]


# ------------------------------------------------------------------------------------------------
# names


def test_job_name_follows_pattern_body_and_options_but_not_the_wall_cap(tmp_path):
    data = json.dumps(two_rects(10, 10, 2.0)).encode()
    base = job_id(data, FAST)
    assert len(base) == 20 and base == job_id(data, dict(FAST))
    assert job_id(data + b" ", FAST) != base  # the pattern's bytes
    assert job_id(data, dict(FAST, seed=1)) != base  # any option
    assert job_id(data, dict(FAST, fabric="denim")) != base
    assert job_id(data, dict(FAST, wall_cap_s=5.0)) == base  # a cap decides whether, not what
    mesh = tmp_path / "body.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with_body = job_id(data, dict(FAST, body=str(mesh)))
    moved = tmp_path / "moved.obj"
    moved.write_bytes(mesh.read_bytes())
    assert with_body != base and job_id(data, dict(FAST, body=str(moved))) == with_body  # content, not path
    batch.jobs._file_sha.cache_clear()
    mesh.write_text("v 0 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\n")
    assert job_id(data, dict(FAST, body=str(mesh))) != with_body
    import engine
    assert batch.engine_build().startswith(engine.__version__ + "+")


def test_a_failed_job_is_kept_unless_retried_or_its_wall_cap_was_raised():
    job = Job(source="p", pattern=Path("p"), options={"wall_cap_s": 60.0})
    done = {"outcome": "done"}
    capped = {"outcome": "failed", "failure": "wall_cap", "options": {"wall_cap_s": 30.0}}
    broken = {"outcome": "failed", "failure": "invalid", "options": {}}
    assert needs_run(None, job, False)
    assert not needs_run(done, job, True)
    assert not needs_run(broken, job, False) and needs_run(broken, job, True)
    assert needs_run(capped, job, False)  # 30 s then, 60 s now
    assert not needs_run(capped, Job("p", Path("p"), {"wall_cap_s": 20.0}), False)
    assert needs_run(capped, Job("p", Path("p"), {}), False)  # no cap now


# ------------------------------------------------------------------------------------------------
# inputs


def test_inputs_are_files_names_folders_and_globs(tmp_path):
    d = tmp_path / "designs"
    (d / "s1").mkdir(parents=True)
    _pattern(d, "ours")
    (d / "s1" / "gc_specification.json").write_text("{}")  # a GarmentCode spec: taken by its name
    (d / "s1" / "gc_design_params.json").write_text('{"meta": 1}')  # not a pattern: left out
    (d / "broken.json").write_text("{not json")  # taken: its failure is a row, not a silent skip
    jobs = collect_jobs([str(d), "tube", str(tmp_path / "designs" / "*.json")], {"seed": 2})
    got = sorted((Path(j.source).name, j.options["seed"]) for j in jobs)
    assert got == sorted([("ours.json", 2), ("gc_specification.json", 2), ("broken.json", 2), ("tube", 2),
                          ("ours.json", 2), ("broken.json", 2)])
    assert next(j for j in jobs if j.source == "tube").pattern == (PATTERNS_DIR / "tube.json").resolve()
    with pytest.raises(BatchError, match="no such file"):
        collect_jobs([str(tmp_path / "nope.json")], {})
    with pytest.raises(BatchError, match="no file matches"):
        collect_jobs([str(tmp_path / "*.nothing")], {})


def test_manifest_rows_carry_their_own_options_and_errors(tmp_path):
    _pattern(tmp_path, "a")
    (tmp_path / "m.obj").write_text("v 0 0 0\n")
    man = tmp_path / "batch.csv"
    with open(man, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["pattern", "body", "fabric", "cell_cm", "seed", "self_collision"])
        w.writerow(["a.json", "", "denim", "3", "7", "false"])
        w.writerow(["a.json", "m.obj", "", "", "", ""])
        w.writerow(["a.json", "", "", "0", "", ""])  # out of bounds
        w.writerow(["a.json", "", "", "abc", "", ""])  # not a number
        w.writerow(["", "", "", "", "", ""])
    rows = collect_jobs([str(man)], {"body": "none", "cell_cm": 2.0})
    assert [r.row for r in rows] == [2, 3, 4, 5, 6]
    r0, r1, r2, r3, r4 = rows
    assert r0.pattern == (tmp_path / "a.json").resolve() and r0.error is None
    assert r0.options == {"body": "none", "cell_cm": 3.0, "fabric": "denim", "seed": 7, "self_collision": False}
    assert r1.options["body"] == str((tmp_path / "m.obj").resolve()) and r1.options["cell_cm"] == 2.0
    assert r2.error.startswith("manifest row 4: option cell_cm: 0 is outside")
    assert r3.error == "manifest row 5: option cell_cm: not a number: 'abc'"
    assert "row 6: the pattern cell is empty" in r4.error
    (tmp_path / "bad.csv").write_text("pattern,colour\na.json,red\n")
    with pytest.raises(BatchError, match="unknown column.*colour"):
        collect_jobs([str(tmp_path / "bad.csv")], {})


# ------------------------------------------------------------------------------------------------
# progress and summary


def test_progress_line_counts_and_eta():
    import io
    import time
    bar = BatchProgress(10, earlier_done=2, earlier_failed=1, stream=io.StringIO())
    bar.t0 = time.monotonic() - 100
    bar.done, bar.failed, bar.running = 3, 1, 2
    line = bar.line()
    # 4 finished in 100 s, 3 left (10 - 3 earlier - 4 now): 75 s; 144 garments an hour
    assert line.startswith("batch: 5/10 done (2 earlier), 2 failed, 2 running, 1 waiting | 144 garments/h")
    assert line.endswith("1m40s elapsed, ETA 1m15s")
    assert BatchProgress(4, stream=io.StringIO()).line().endswith("ETA --")


def test_summary_writes_csv_and_parquet_when_pyarrow_is_there(tmp_path):
    rows = [{"id": "a", "outcome": "done", "wall_s": 1.5, "converged": True, "passes": "stretch seams"},
            {"id": "b", "outcome": "failed", "error": "simulation failed: unstable", "wall_s": None}]
    written = batch.write_summary(tmp_path, rows)
    got = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert [r["id"] for r in got] == ["a", "b"] and got[1]["error"] == "simulation failed: unstable"
    assert list(got[0]) == list(batch.SUMMARY_COLUMNS) and got[1]["wall_s"] == ""
    try:
        import pyarrow.parquet as pq
    except ImportError:
        assert written == [tmp_path / "summary.csv"]
    else:
        t = pq.read_table(tmp_path / "summary.parquet").to_pylist()
        assert [r["outcome"] for r in t] == ["done", "failed"] and t[0]["wall_s"] == 1.5


# ------------------------------------------------------------------------------------------------
# real pool runs


def test_pool_runs_every_job_and_a_killed_worker_fails_only_its_job(tmp_path):
    """Two worker processes: finished garments, an invalid file, an unstable run, one stopped by the
    wall-time cap and a job whose worker is killed (SIGKILL) are each a row; a re-run runs only the
    killed one (and the capped one once its cap is raised)."""
    a, b = _pattern(tmp_path, "a"), _pattern(tmp_path, "b", 12.0)
    broken = tmp_path / "broken.json"
    broken.write_text('{"pieces": [}')
    slow = _pattern(tmp_path, "slow")
    blowup = dict(FAST, dt=0.005, max_backoffs=0)  # a step far over the stability bound: a real blow-up
    jobs = _jobs((slow, SLOW), (a, FAST), (b, FAST), (broken, FAST), (a, blowup), (b, dict(SLOW, wall_cap_s=0.3)))
    out = tmp_path / "out"
    seen = []

    def on_record(rec):
        seen.append(rec["id"])
        if len(seen) == 5:  # all but the slow one: kill the worker still running (and the idle one)
            for child in mp.active_children():
                os.kill(child.pid, signal.SIGKILL)

    res = run_batch(jobs, out, workers=2, quiet=True, on_record=on_record)
    rows = dict(zip(["slow", "a", "b", "broken", "blowup", "capped"], res.rows))
    assert rows["a"]["outcome"] == rows["b"]["outcome"] == "done"
    assert rows["broken"]["error"].startswith("invalid input: error: JSON")
    assert rows["blowup"]["outcome"] == "failed" and rows["blowup"]["error"].startswith("simulation failed: unstable")
    assert rows["slow"]["outcome"] == "failed" and "SIGKILL" in rows["slow"]["error"]
    capped = rows["capped"]  # the engine stops at the wall cap with a result of where it got to
    assert capped["error"].startswith("stopped by the wall-time cap of 0.3 s") and (out / capped["glb"]).is_file()
    assert res.failed == 4 and not res.interrupted and not mp.active_children()
    for key in ("a", "b"):
        r = rows[key]
        assert (out / r["glb"]).read_bytes()[:4] == b"glTF" and r["particles"] > 0 and r["steps"] > 0
        rec = json.loads((out / r["record"]).read_text())
        assert rec["outcome"] == "done" and rec["id"] == r["id"] and rec["metrics"]["steps"] == r["steps"]
    assert not list(out.glob(".*.part"))
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert [s["outcome"] for s in summary] == ["failed", "done", "done", "failed", "failed", "capped"]
    # a re-run: the recorded jobs are kept; the killed one (not recorded) is the only one to run, and
    # the capped one too once its cap is raised
    todo, records = plan(jobs, out)
    assert [j.pattern for j in todo] == [slow] and len(records) == 5
    jobs[-1].options["wall_cap_s"] = 5.0
    assert [j.pattern for j in plan(jobs, out)[0]] == [slow, b]
    again = run_batch(jobs[1:5], out, workers=2, quiet=True)
    assert again.ran == 0 and again.reused == 2 and again.failed == 2
    assert [r["outcome"] for r in again.rows] == ["done", "done", "failed", "failed"]


def test_ctrl_c_stops_the_workers_and_a_rerun_resumes(tmp_path):
    """A real SIGINT to the driver after the first result: workers stopped, summary written with
    the jobs not run, no temporary files left; the re-run's plan is exactly the unfinished jobs."""
    a, slow, c = _pattern(tmp_path, "a"), _pattern(tmp_path, "slow"), _pattern(tmp_path, "c", 12.0)
    jobs = _jobs((a, FAST), (slow, SLOW), (c, FAST))
    out = tmp_path / "out"
    # Ctrl-C as in a `seamsim batch` process: Python's own handler raises KeyboardInterrupt. An earlier
    # test in this pytest worker may have left another handler (seen in fresh-clone runs of the suite).
    prev = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        res = run_batch(jobs, out, workers=1, quiet=True,
                        on_record=lambda rec: os.kill(os.getpid(), signal.SIGINT))
    finally:
        signal.signal(signal.SIGINT, prev)
    assert res.interrupted and [r["outcome"] for r in res.rows] == ["done", "not run", "not run"]
    assert not mp.active_children() and not list(out.glob(".*.part"))
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == sorted(
        [f"{res.rows[0]['id']}.glb", f"{res.rows[0]['id']}.json", "summary.csv"] +
        (["summary.parquet"] if len(res.summary) == 2 else []))
    todo, records = plan(jobs, out)
    assert [j.pattern for j in todo] == [slow, c] and list(records) == [res.rows[0]["id"]]


def test_cli_batch_refuses_bad_arguments_before_running(tmp_path, capsys):
    f = _pattern(tmp_path, "a")
    assert cli.main(["batch", str(f), "--out", str(f)]) == 2
    assert "is a file; give a folder" in capsys.readouterr().err
    assert cli.main(["batch", str(f), "--out", str(tmp_path / "o"), "--body", "nope.obj"]) == 2
    assert "--body nope.obj: no such mesh file" in capsys.readouterr().err
    assert cli.main(["batch", str(tmp_path / "missing.json"), "--out", str(tmp_path / "o")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["batch", str(f), "--out", str(tmp_path / "o"), "--cell-cm", "0"])
    assert "--cell-cm: 0 is outside" in capsys.readouterr().err


def test_ray_missing_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    import sys
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as without the extra
    f = _pattern(tmp_path, "a")
    assert cli.main(["batch", str(f), "--out", str(tmp_path / "o"), "--ray", "auto", "--body", "none"]) == 2
    assert "pip install 'seamsim[cluster]'" in capsys.readouterr().err
    from server import Settings
    from server.rayqueue import RayQueue
    with pytest.raises(RuntimeError, match=r"pip install 'seamsim\[cluster\]'"):
        RayQueue(Settings(data_dir=tmp_path / "data")).open()
