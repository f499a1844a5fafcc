"""bench: a smoke test of `seamsim bench` on its tiny preset (seconds), plus its helpers.

Benchmarks print numbers, they do not pass or fail on them: this only checks that every section
runs, writes its tables and plots, and that the numbers in them are finite where they must be.
"""

from __future__ import annotations

import csv
import json
import math
import sys

import numpy as np
import pytest

from seamsim import cli
from bench import TINY, run_bench
from bench.common import near_seam_strain, surface_distance_mm, write_table
from bench.pareto import pareto_mask
from bench.throughput import link_count_formula, sheet_arrays


def _rows(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _finite(rows, col):
    vals = [float(r[col]) for r in rows if r.get(col) not in (None, "")]
    assert vals, f"no values in column {col}"
    assert all(math.isfinite(v) for v in vals), col
    return vals


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    return out, run_bench(TINY, out, log=lambda s: None)


def test_tiny_bench_writes_every_table_and_plot(tiny_run):
    out, res = tiny_run
    assert set(res) == set(TINY.sections)
    for name in ("machine.json", "machine.txt", "summary.txt", "summary.json", "pareto.csv", "pareto.json",
                 "pareto_default.csv", "pareto.png", "join.csv", "join_match.csv", "join.png", "stability.csv",
                 "stability_map.png", "energy_drift.csv", "energy_drift.png", "throughput_kernel.csv",
                 "throughput_step.csv", "throughput_threads.csv", "throughput_bodies.csv", "passes.csv",
                 "throughput.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    machine = json.loads((out / "machine.json").read_text())
    assert machine["cores"] >= 1 and machine["numba"] and machine["numpy"] and machine["cpu"]
    assert "section failed" not in (out / "summary.txt").read_text()


def test_tiny_bench_numbers(tiny_run):
    out, _ = tiny_run
    pareto = _rows(out / "pareto.csv")
    assert {"garment", "cell_cm", "safety", "wall_s", "dist_mean_mm", "dist_p95_mm", "seam_gap_max_mm",
            "seam_length_error_max", "outline_deviation_max_mm", "penetration_max_mm", "backoffs"} <= set(pareto[0])
    assert all(r["status"] == "ok" for r in pareto)
    for col in ("wall_s", "dist_p95_mm", "seam_gap_max_mm", "outline_deviation_max_mm", "penetration_max_mm"):
        _finite(pareto, col)
    assert all(r["finite"] == "True" for r in pareto)
    join = _rows(out / "join.csv")
    _finite(join, "bonding_outline_deviation_max_mm")
    _finite(join, "naive_outline_deviation_max_mm")
    _finite(join, "naive_near_seam_strain_p95")
    stab = _rows(out / "stability.csv")
    assert {r["outcome"] for r in stab} <= {"stable", "recovered", "failed"}
    assert {r["map"] for r in stab} == {"A", "B", "C"}
    _finite(stab, "bound_dt_us")
    energy = _rows(out / "energy_drift.csv")[0]
    assert energy["status"] == "ok" and math.isfinite(float(energy["drift_per_1e5_steps_rel"]))
    kern = _rows(out / "throughput_kernel.csv")
    assert min(_finite(kern, "link_evals_per_s")) > 0
    assert min(_finite(kern, "cpu_main_us_per_call")) > 0
    _finite(kern, "load_1min")
    threads = _rows(out / "throughput_threads.csv")
    assert [r["threads_option"] for r in threads] == ["1", "2", "0"]
    assert threads[0]["status"] == "ok" and threads[0]["threads"] == "1"
    # 2 threads (where the host has them) and the automatic choice end where 1 thread did, bit for bit
    assert all(r["same_x_as_1_thread"] == "True" for r in threads[1:] if r["status"] == "ok")
    assert threads[2]["status"] == "ok"
    _finite(_rows(out / "throughput_step.csv"), "us_per_step")
    _finite(_rows(out / "throughput_bodies.csv"), "us_per_step")
    passes = {r["variant"]: r for r in _rows(out / "passes.csv")}
    assert passes["all on"]["status"] == "ok"
    assert passes["sleeping"]["status"] in ("ok", "error")  # "not available" is recorded, not raised


def test_cli_bench_subcommand_parses():
    args = cli.build_parser().parse_args(["bench", "--quick", "--out", "x", "--sections", "pareto", "join"])
    assert args.fn is cli.cmd_bench and args.quick and args.out == "x" and args.sections == ["pareto", "join"]


def test_pareto_mask():
    t = np.array([1.0, 2.0, 3.0, 2.5])
    e = np.array([5.0, 1.0, 0.5, 2.0])
    assert pareto_mask(t, e).tolist() == [True, True, True, False]


def test_sheet_link_count_matches_formula():
    for n in (4, 9):
        assert sheet_arrays(n)["links"] == link_count_formula(n)


def test_surface_distance_of_a_plane():
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    d = surface_distance_mm(np.array([[0.5, 0.5, 0.001], [0.2, 0.3, -0.002]]), V, F)
    assert d["dist_mean_mm"] == pytest.approx(1.5) and d["dist_max_mm"] == pytest.approx(2.0)


def test_near_seam_strain_is_zero_at_rest():
    from bench.common import build
    from bench.stability import two_panels
    model = build(two_panels(2.0))
    s = near_seam_strain(model, model.x0.reshape(-1, 3))
    assert s["near_seam_links"] > 0 and s["near_seam_strain_p95"] == pytest.approx(0.0, abs=1e-12)


def test_write_table_keeps_every_column_and_clears_non_finite(tmp_path):
    write_table(tmp_path, "t", [{"a": 1, "b": float("nan")}, {"a": 2, "c": "x"}])
    rows = _rows(tmp_path / "t.csv")
    assert list(rows[0]) == ["a", "b", "c"] and rows[0]["b"] == ""
    assert json.loads((tmp_path / "t.json").read_text())[0]["b"] is None


@pytest.mark.slow
def test_warp_side_by_side(tmp_path):
    pytest.importorskip("warp")
    from bench import warp_compare
    res = warp_compare.run(TINY, tmp_path, log=lambda s: None)
    row = res["rows"][0]
    assert row["seamsim_status"] == "ok" and row["warp_status"] == "ok", row
    assert row["warp_links"] == row["links"] and row["warp_over_seamsim"] > 0


def test_bench_without_matplotlib_writes_every_table(tmp_path, monkeypatch):
    """A plain install (no `bench` extra): every table is written, no plot, and the summary says which extra."""
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # `import matplotlib` raises ImportError, as when absent
    lines: list[str] = []
    res = run_bench(TINY, tmp_path, log=lines.append)
    assert set(res) == set(TINY.sections)
    for name in ("pareto.csv", "pareto_default.csv", "join.csv", "join_match.csv", "stability.csv",
                 "energy_drift.csv", "throughput_kernel.csv", "throughput_step.csv", "throughput_bodies.csv",
                 "passes.csv", "summary.txt"):
        assert (tmp_path / name).is_file() and (tmp_path / name).stat().st_size > 0, name
    assert not list(tmp_path.glob("*.png"))
    summary = (tmp_path / "summary.txt").read_text()
    assert "section failed" not in summary and "[bench]" in summary and "matplotlib is not installed" in summary
    assert json.loads((tmp_path / "summary.json").read_text())["plots"] is False


def test_a_run_of_some_sections_keeps_the_whole_runs_summary(tmp_path):
    """`seamsim bench --sections X` writes summary_X / machine_X beside the preset's whole run and
    leaves its summary.* and machine.* as they were (a batch-only run once overwrote them)."""
    (tmp_path / "summary.txt").write_text("the whole run\n")
    (tmp_path / "machine.json").write_text("{}\n")
    res = run_bench(TINY, tmp_path, sections=["pareto"], log=lambda s: None)
    assert set(res) == {"pareto"}
    assert (tmp_path / "summary.txt").read_text() == "the whole run\n"
    assert (tmp_path / "machine.json").read_text() == "{}\n"
    assert "1. run time against error" in (tmp_path / "summary_pareto.txt").read_text()
    assert json.loads((tmp_path / "machine_pareto.json").read_text())["sections"] == ["pareto"]
    assert json.loads((tmp_path / "summary_pareto.json").read_text())["sections"].keys() == {"pareto"}
