"""bench/realpatterns.py (section 7) and tools/corpus.py: one row per design with its outcome; failures grouped by cause."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

import corpus  # noqa: E402

GC = ROOT / "tests" / "data" / "garmentcode"


def test_build_only_rows_and_tables(tmp_path):
    ok = corpus.build_one(GC / "gc_skirt_2panel_gathered_wb.json")
    bad = corpus.build_one(GC / "sampled" / "s028_dress_manypanel_specification.json")
    assert ok["design"] == "gc_skirt_2panel_gathered_wb" and ok["outcome"] == "built" and ok["error"] == ""
    assert bad["design"] == "s028_dress_manypanel" and bad["outcome"] == "convert"
    assert "GarmentCode panel 'skirt_panel_0' edge 0" in bad["error"]
    corpus.write_tables([ok, bad], tmp_path)
    rows = list(csv.DictReader((tmp_path / "corpus.csv").open()))
    assert [r["outcome"] for r in rows] == ["built", "convert"] and list(rows[0]) == corpus.COLUMNS + corpus.EXTRA
    md = (tmp_path / "corpus.md").read_text()
    assert "| convert: error: GarmentCode panel '*' edge #: the circle edge # crosses" in md


def test_category_ignores_numbers_and_names():
    a = {"outcome": "build", "error": "seam 'a.e1 <-> a.e2' bonding particle 3 on piece 'a': no edge particle within 1.5 cells"}
    b = {"outcome": "build", "error": "seam 'b.e7 <-> b.e6' bonding particle 12 on piece 'b': no edge particle within 1.5 cells"}
    assert corpus.category(a) == corpus.category(b)
    assert corpus.category(a) != corpus.category({"outcome": "unstable", "error": a["error"]})


def test_bench_section_rows_previous_run_and_cap(tmp_path):
    """Section 7 on two designs: one refused at conversion, one assembled under a 1 s CPU cap (so it is
    capped with the metrics of where it stopped); a second run reads the first as its previous run."""
    from dataclasses import replace
    from bench import TINY
    from bench.config import RealPatternsConfig
    from bench.realpatterns import run
    cfg = replace(TINY, real=RealPatternsConfig(only=("s028", "s004"), cap_s=1.0, workers=2))
    first = run(cfg, tmp_path, log=lambda s: None)
    rows = {r["design"]: r for r in first["rows"]}
    assert rows["s028_dress_manypanel"]["outcome"] == "convert"
    capped = rows["s004_top_sleeveless"]
    assert capped["outcome"] == "capped" and "CPU-time cap of 1 s" in capped["error"]
    assert capped["steps"] > 0 and capped["seam_gap_max_mm"] > 0 and capped["cpu_s"] >= 1.0
    assert (tmp_path / "real_patterns.md").read_text().startswith("# Real patterns on garmentcode_mean_all.obj")
    again = run(replace(cfg, real=replace(cfg.real, build_only=True)), tmp_path, log=lambda s: None)
    row = {r["design"]: r for r in again["rows"]}["s004_top_sleeveless"]
    assert row["outcome"] == "built" and row["prev_outcome"] == "capped"
    assert any(s.startswith("previous run: ") for s in again["summary"])
    assert "changed: " in again["summary"][-1] and "s004_top_sleeveless capped -> built" in again["summary"][-1]


def test_judge_names_the_limits_missed_and_the_travel():
    """A finished run's error says which pass limits it missed; a garment sewn far from where it was
    placed, dragged down the body (sew_travel_mm < -PASS_TRAVEL_MM), is not a pass even with every other
    limit met; one lifted up it (onto the waist or the shoulders) is."""
    from bench.realpatterns import PASS_TRAVEL_MM, judge
    good = dict(converged=True, stop_reason="equilibrium", seam_gap_max_mm=0.5, seam_length_error_max=0.004,
                penetrating_particles=0, self_crossings=0, backoffs=0, sew_travel_mm=59.0)
    assert judge(good) == ("pass", "")
    outcome, error = judge({**good, "seam_length_error_max": 0.0826, "self_crossings": 20})
    assert outcome == "finished" and error == ("equilibrium; misses seam_length_error_max 0.0826 > 0.01, "
                                               "self_crossings 20 > 5")
    outcome, error = judge({**good, "sew_travel_mm": -(PASS_TRAVEL_MM + 414)})
    assert outcome == "finished" and error == "equilibrium; misses sewn -61 cm from its placement"
    assert judge({**good, "sew_travel_mm": PASS_TRAVEL_MM + 139})[0] == "pass"
    assert judge({**good, "converged": False, "stop_reason": "CPU-time cap of 60 s reached"})[0] == "capped"
    # a length miss that the body forces (engine.seamrings' warnings) says so
    tight = {**good, "seam_length_error_max": 0.0283, "seam_length_fit_min": 0.0419, "warnings": ["fit: the ring"]}
    assert judge(tight)[1] == ("equilibrium; misses seam_length_error_max 0.0283 > 0.01, the pattern is too small for "
                               "the body (1 seam ring(s) or band(s) in the warnings, seam_length_fit_min 0.0419)")
    assert judge({**tight, "seam_length_error_max": 0.004})[0] == "pass"
    # capped with a seam the body holds open (a cuff round an arm, engine.limbfit): still capped, and says so
    cuff = {**tight, "converged": False, "stop_reason": "CPU-time cap of 60 s reached", "seam_gap_max_mm": 40.8,
            "seam_length_error_max": 0.004}
    assert judge(cuff) == ("capped", "CPU-time cap of 60 s reached; the pattern is too small for the body (1 seam "
                                     "ring(s) or band(s) in the warnings, seam_length_fit_min 0.0419)")
    assert judge({**cuff, "warnings": []}) == ("capped", "CPU-time cap of 60 s reached")



def test_corpus_set_refuses_an_unknown_option_and_sets_the_runs_options(capsys):
    """tools/corpus.py --set: an unknown key is a usage error naming it; known ones, typed, are the
    workers' SimOptions (bench.realpatterns.run_options) on top of the cap's; an Assembly option is
    accepted too (bench.realpatterns.assemble_one gives it to AssembleOptions)."""
    from bench.realpatterns import run_options
    from engine.options import SimOptions
    with pytest.raises(SystemExit) as e:
        corpus.main([str(GC), "--set", "seam_line_psh=0.25"])
    assert e.value.code == 2 and "unknown option 'seam_line_psh'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        corpus.main([str(GC), "--set", "seam_line_push=-1"])
    assert "seam_line_push: -1 is outside [0, 10]" in capsys.readouterr().err
    assert corpus.parse_setting("retie_corners=true", sim_only=False) == ("retie_corners", True)
    sets = dict(corpus.parse_setting(t) for t in ("seam_line_push=0.5", "skin_drape=none"))
    opt = run_options(60.0, True, sets)
    assert (opt.seam_line_push, opt.skin_drape, opt.wall_cap_s) == (0.5, None, None)
    assert run_options(60.0, False) == SimOptions(wall_cap_s=60.0)  # no --set: the defaults
