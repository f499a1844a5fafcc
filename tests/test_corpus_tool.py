"""tools/corpus.py: one row per design with its outcome; failures grouped by cause."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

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
    assert [r["outcome"] for r in rows] == ["built", "convert"] and list(rows[0]) == corpus.COLUMNS
    md = (tmp_path / "corpus.md").read_text()
    assert "| convert: error: GarmentCode panel '*' edge #: the circle edge # crosses" in md


def test_category_ignores_numbers_and_names():
    a = {"outcome": "build", "error": "seam 'a.e1 <-> a.e2' bonding particle 3 on piece 'a': no edge particle within 1.5 cells"}
    b = {"outcome": "build", "error": "seam 'b.e7 <-> b.e6' bonding particle 12 on piece 'b': no edge particle within 1.5 cells"}
    assert corpus.category(a) == corpus.category(b)
    assert corpus.category(a) != corpus.category({"outcome": "unstable", "error": a["error"]})
