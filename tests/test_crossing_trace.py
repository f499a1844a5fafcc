"""tools/crossing_trace.py's summary: the classified crossings counted by kind."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

import crossing_trace  # noqa: E402


def _line(ep: str, tp: str, ex: int, kind: str) -> str:
    return (f"edge 1-2 [{ep}] x tri [{tp}]  grid dist 3  excluded {ex}/6  seam 4.0 mm  {kind}  at [0. 0. 0.]")


def test_summary_counts_by_pieces_kind_and_exclusion_left_and_right_together():
    lines = [_line("left_ftorso", "left_collar_front/left_ftorso", 0, "grid edge x band(seam) tri"),
             _line("right_ftorso", "right_collar_front/right_ftorso", 0, "grid edge x band(seam) tri"),
             _line("right_ftorso", "right_collar_front/right_ftorso", 2, "grid edge x band(seam) tri"),
             _line("wb_front", "skirt_front", 0, "grid edge x grid tri"), "not a crossing line"]
    assert crossing_trace.summary(lines) == [
        (2, "ftorso x collar_front/ftorso: grid edge x band(seam) tri, not excluded"),
        (1, "ftorso x collar_front/ftorso: grid edge x band(seam) tri, excluded"),
        (1, "wb_front x skirt_front: grid edge x grid tri, not excluded")]
