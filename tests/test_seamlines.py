"""engine.seamlines (seams that continue one another) and the seam length error over lines
(engine.metrics.seam_line_errors), on hand-placed sewn configurations."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from engine import metrics as M
from engine.model import build_model
from engine.pattern import load_pattern
from engine.seamlines import seam_lines
from pattern_util import stub_pattern

SAMPLED = Path(__file__).resolve().parent / "data" / "garmentcode" / "sampled"


def _sewn(model) -> np.ndarray:
    """Embedded points at rest with piece b moved onto a: the long seam's pairs coincide."""
    xe = model.emb_x0.copy()
    first = model.pts.pair_seam == model.seam_names.index("long")
    xe[model.pts.piece == 1] += xe[model.pts.pair_a[first][0]] - xe[model.pts.pair_b[first][0]]
    return xe


def test_a_stub_continues_the_seam_it_shares_a_vertex_with():
    model = build_model(load_pattern(stub_pattern(0.5)))
    lines = seam_lines(model)
    assert [ln.seams for ln in lines] == [((0, False), (1, False))] and not lines[0].closed


def test_line_error_is_the_whole_lines_midpoint_length_against_the_sum_of_l_s():
    """b's stub is 1 cm, a's 0.5 cm: sewn flat with each side at its designed length, the stub's
    midpoints run 0.75 cm (its own error (0.75 - 0.5) / 0.5 = 50 %); the line runs 10.75 cm
    against l = 10 + 0.5 cm. Stretched 1 % along the seam, the line is 1 % long."""
    model = build_model(load_pattern(stub_pattern(1.0)))
    xe = _sewn(model)
    assert M.seam_length_errors(model, xe) == pytest.approx([0.0, 0.5], abs=1e-9)
    assert M.seam_line_errors(model, xe) == pytest.approx([0.0025 / 0.105], abs=1e-9)
    flat = xe.copy()
    flat[model.pts.pair_b] = flat[model.pts.pair_a]  # both sides on a's outline: every seam at l_s
    y0 = flat[:, 1].min()
    flat[:, 1] = y0 + 1.01 * (flat[:, 1] - y0)  # the seams run along y
    assert M.seam_line_errors(model, flat) == pytest.approx([0.01], abs=1e-9)
    d = M.compute_metrics(model, SimpleNamespace(x=model.x0.reshape(-1, 3), xe=xe))
    assert d["seam_length_error_max"] == pytest.approx(0.0025 / 0.105, abs=1e-9)
    assert d["seam_length_error_seam_max"] == pytest.approx(0.5, abs=1e-9)


def test_garmentcode_side_seam_is_one_line_across_its_dart():
    """s017: the front's side seam is edge 4, a dart (edges 5, 6), then a 1.46 mm edge 7; the back's
    is edges 6 and 5 (0.75 mm). Both stitches are one line; the dart is a line of its own."""
    model = build_model(load_pattern(SAMPLED / "s017_top_sleeveless_specification.json"))
    names = [[model.seam_names[s] for s, _ in ln.seams] for ln in seam_lines(model)]
    side = [n for n in names if "left_ftorso.e7 <-> left_btorso.e5" in n]
    assert side == [["left_ftorso.e4 <-> left_btorso.e6", "left_ftorso.e7 <-> left_btorso.e5"]]
    assert ["left_ftorso.e5 <-> left_ftorso.e6"] in names  # the dart
    assert sorted(s for n in names for s in n) == sorted(model.seam_names)  # each seam in one line
