"""engine.pattern: the schema, loading, and every validation rule of patterns/FORMAT.md.

One test per bad input, each checking that its message names the piece / seam / vertex at fault;
several errors in one file are all reported; every bundled pattern validates.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import PATTERNS_DIR, errors_of, geom_of, pattern, rect, seam, side, two_rects
from engine.pattern import (DEFAULT_MAX_PARTICLES, Pattern, PatternError, check_pattern, interior_angle_at,
                            load_pattern, read_pattern_json, seam_end_corners)

BUNDLED = sorted(PATTERNS_DIR.glob("*.json"))
EXPECTED_PATTERNS = ["tube", "skirt", "dress", "tshirt", "trousers"]


# ------------------------------------------------------------------------------------------------
# bundled patterns

@pytest.mark.parametrize("path", BUNDLED, ids=[p.stem for p in BUNDLED])
def test_bundled_pattern_validates(path):
    g, probs = check_pattern(path)
    errors = [str(p) for p in probs if p.level == "error"]
    assert g is not None and not errors, errors
    assert g.pieces
    assert not g.warnings, [str(p) for p in g.warnings]  # the bundled patterns are drafted cleanly
    # the file is also plain schema-valid JSON
    Pattern.model_validate(json.loads(path.read_text()))


def test_expected_bundled_patterns_exist():
    have = {p.stem for p in BUNDLED}
    missing = [n for n in EXPECTED_PATTERNS if n not in have]
    assert not missing, f"patterns/ lacks {missing} (has {sorted(have)})"


# ------------------------------------------------------------------------------------------------
# valid inputs

def test_two_rectangles_geometry_in_metres():
    g = geom_of(two_rects(40, 60))
    assert [p.name for p in g.pieces] == ["front", "back"]
    f = g.pieces[0]
    assert f.polygon.area == pytest.approx(0.24)
    assert f.outline.length == pytest.approx(2.0)
    assert np.allclose(f.outline.vertex_s, [0, 0.4, 1.0, 1.4])
    assert f.cell == pytest.approx(0.01)
    assert f.grain == pytest.approx(math.pi / 2)
    assert f.fabric.name == "cotton"
    (s,) = g.seams
    assert (s.a.piece, s.b.piece) == (0, 1)
    assert s.a.length == pytest.approx(0.6) and s.b.length == pytest.approx(0.6)
    assert (s.a.s0, s.a.direction) == (pytest.approx(0.4), 1)
    assert (s.b.s0, s.b.direction) == (0.0, -1)
    assert g.warnings == []


def test_vertex_range_direction_and_wrap():
    d = pattern([rect("a"), rect("b")], [seam("s", side("a", 3, 1, "+"), side("b", 0, 3, "-"))])
    g = geom_of(d)
    s = g.seams[0]
    assert s.a.length == pytest.approx(1.0)  # 3 -> 0 -> 1 across vertex 0: 60 + 40 cm
    assert s.a.direction == 1 and s.a.s0 == pytest.approx(1.4)
    assert s.b.length == pytest.approx(0.6)  # 0 -> 3 backwards: the left edge
    assert s.b.direction == -1 and s.b.s0 == pytest.approx(0.0)


def test_arc_length_sides():
    d = pattern([rect("a"), rect("b")],
                [seam("s", {"piece": "a", "start": 45, "end": 95}, {"piece": "b", "start": 195, "end": 145}),
                 seam("t", {"piece": "a", "start": 190, "end": 10, "dir": "+"}, {"piece": "b", "start": 10, "end": 30})])
    g = geom_of(d)
    s, t = g.seams
    assert s.a.length == pytest.approx(0.5) and s.a.direction == 1
    assert s.b.length == pytest.approx(0.5) and s.b.direction == -1
    assert t.a.length == pytest.approx(0.2) and t.a.s0 == pytest.approx(1.9)


@pytest.mark.parametrize("units,scale", [("mm", 10.0), ("cm", 1.0), ("m", 0.01)])
def test_units_are_converted_at_the_edge(units, scale):
    pc = rect("a", 40 * scale, 60 * scale)
    pc["placement"] = {"translation": [10 * scale, 0, 0], "wrap": {"radius": 18 * scale, "at": 20 * scale}}
    g = geom_of(pattern([pc], units=units, cell_size=1.0 * scale))
    p = g.pieces[0]
    assert p.polygon.area == pytest.approx(0.24)
    assert p.cell == pytest.approx(0.01)
    assert p.translation[0] == pytest.approx(0.1)
    assert p.wrap_radius == pytest.approx(0.18) and p.wrap_at == pytest.approx(0.2)


def test_clockwise_outline_is_accepted_and_keeps_file_numbering():
    cw = {"name": "a", "outline": [[0, 0], [0, 60], [40, 60], [40, 0]]}
    g = geom_of(pattern([cw, rect("b")], [seam("s", side("a", 2, 3, "+"), side("b", 1, 2, "+"))]))
    p = g.pieces[0]
    assert not p.ccw
    assert np.allclose(p.outline.points[:4], [[0, 0], [0, 0.6], [0.4, 0.6], [0.4, 0]])  # file order
    assert g.seams[0].a.length == pytest.approx(0.6)  # vertex 2 (40,60) -> 3 (40,0)


def test_curves_are_flattened_and_vertex_numbers_kept():
    pc = rect("a", curves=[{"edge": 2, "kind": "quadratic", "control": [[20, 70]]},
                           {"edge": 0, "kind": "cubic", "control": [[10, -5], [30, 5]]}])
    g = geom_of(pattern([pc]))
    ol = g.pieces[0].outline
    assert len(ol.points) >= 4 + 2 * 7
    assert len(ol.vertex_s) == 4
    # vertex positions survive flattening
    for k, xy in enumerate([[0, 0], [40, 0], [40, 60], [0, 60]]):
        assert np.allclose(ol.point_at(np.array([ol.vertex_s[k]]))[0], np.array(xy) * 0.01)
    # the curved top edge is longer than its chord
    assert ol.vertex_s[3] - ol.vertex_s[2] > 0.4


def test_ratio_over_1_5_warns_but_validates():
    d = pattern([rect("a", 40, 61), rect("b", 40, 61)],
                [seam("gather", side("a", 1, 2, "+"), side("b", 0, 1, "+"))])  # 61 vs 40 cm: 1.525x
    g, probs = check_pattern(d)
    assert g is not None
    warn = [p for p in probs if p.level == "warning"]
    assert len(warn) == 1 and "gather" in warn[0].where and "1.52" in warn[0].message
    assert g.warnings == warn


@pytest.mark.parametrize("ccw", [True, False])
def test_interior_angle_of_the_outline(ccw):
    ol = [[0, 0], [40, 0], [40, 60], [0, 60]]
    g = geom_of(pattern([rect("a") | {"outline": ol if ccw else ol[::-1]}]))
    pg = g.pieces[0]
    for k in range(4):
        assert interior_angle_at(pg, pg.outline.vertex_s[k]) == pytest.approx(90.0, abs=1e-6)
    assert interior_angle_at(pg, 0.2) == pytest.approx(180.0, abs=1e-6)  # mid-edge


def test_blunt_corners_at_a_seam_end_warn():
    """A seam that ends where both pieces' free edges turn 45 deg off it (135 + 135 deg) leaves the
    edge across the seam 90 deg too long: the corners can only meet as a cone."""
    a = {"name": "a", "outline": [[0, 0], [20, 0], [20, 20], [4, 36], [0, 36]]}
    b = {"name": "b", "outline": [[0, 0], [20, 0], [20, 36], [16, 36], [0, 20]]}
    g, probs = check_pattern(pattern([a, b], [seam("side", side("a", 1, 2, "+"), side("b", 0, 4, "-"))]))
    assert g is not None
    ends = {w: (x, y) for _, w, x, y in seam_end_corners(g.pieces, g.seams)}
    assert ends["start"] == (pytest.approx(90.0), pytest.approx(90.0))
    assert ends["end"] == (pytest.approx(135.0), pytest.approx(135.0))
    warn = [p for p in probs if p.level == "warning"]
    assert len(warn) == 1 and warn[0].where == "seam 'side' end" and "270 deg" in warn[0].message
    assert "cone" in warn[0].message


@pytest.mark.parametrize("lean", [0.0, 4.0])
def test_vent_at_a_seam_end_is_no_corner(lean):
    """A side seam that stops part way up (a 17 cm vent): both free edges run on in line with the seam
    (180 + 180 deg), or open slightly (lean 4 in 20: 169 + 169 deg). They are the two lips of the
    vent, not one edge: no corner is reported and no warning fires (the other end, 90 + 90, is one)."""
    a = {"name": "a", "outline": [[0, -17], [20 - lean, -17], [20, 0], [20, 40], [0, 40]]}
    b = {"name": "b", "outline": [[lean, -17], [20, -17], [20, 40], [0, 40], [0, 0]]}
    d = pattern([a, b], [seam("side", side("a", 3, 2, "-"), side("b", 3, 4, "+"))])
    g, probs = check_pattern(d)
    assert g is not None, [str(p) for p in probs]
    corners = seam_end_corners(g.pieces, g.seams)
    assert [w for _, w, _, _ in corners] == ["start"]  # the top: 90 + 90
    assert not [p for p in probs if p.level == "warning"]
    assert interior_angle_at(g.pieces[0], g.pieces[0].outline.vertex_s[2]) == pytest.approx(
        180 - math.degrees(math.atan2(lean, 17)))


def test_seam_end_inside_another_seam_is_not_a_corner():
    """Where the outline goes on into another seam (a dart tip, a side seam meeting a sleeve) there is
    no free edge to keep smooth, so no corner is reported."""
    g = geom_of(two_rects())
    assert len(seam_end_corners(g.pieces, g.seams)) == 2  # both ends free
    d = pattern([rect("front"), rect("back")],
                [seam("side", side("front", 1, 2, "+"), side("back", 0, 3, "-")),
                 seam("top", side("front", 2, 3, "+"), side("back", 3, 2, "-"))])
    g = geom_of(d)
    assert [(sm.name, w) for sm, w, _, _ in seam_end_corners(g.pieces, g.seams)] == [("side", "start"), ("top", "end")]


def test_overrides_cell_and_fabric():
    g = geom_of(two_rects(), cell_override_m=0.02, fabric_override="11oz-black-denim")
    assert all(p.cell == pytest.approx(0.02) for p in g.pieces)
    assert all(p.fabric.name == "11oz-black-denim" for p in g.pieces)


def test_inline_fabric():
    fab = {"name": "my jersey", "areal_density": 0.19, "stretch_warp": 40.0, "stretch_weft": 70.0,
           "shear": 70.0, "bending_warp": 2.3e-5, "bending_weft": 1.4e-5}
    g = geom_of(pattern([rect("a", fabric=fab)]))
    f = g.pieces[0].fabric
    assert (f.name, f.areal_density, f.friction, f.source) == ("my jersey", 0.19, 0.5, "inline")


def test_sources_text_bytes_path_dict(tmp_path):
    d = two_rects()
    txt = json.dumps(d)
    f = tmp_path / "mine.json"
    f.write_text(txt)
    for src in (d, txt, txt.encode(), f):
        assert check_pattern(src)[0] is not None
    assert check_pattern(f)[0].name == "mine"  # defaults to the file name
    assert read_pattern_json(d) is d


# ------------------------------------------------------------------------------------------------
# every bad input gets its message

def _one(errs: list[str]) -> str:
    assert len(errs) == 1, errs
    return errs[0]


def test_broken_json():
    e = _one(errors_of('{"units": "cm", "pieces": [ {"name": "a",'))
    assert e.startswith("error: JSON:") and "line 1" in e


def test_broken_json_not_an_object():
    assert "top level must be an object" in _one(errors_of("[1, 2]"))


def test_missing_file(tmp_path):
    assert "file not found" in _one(errors_of(tmp_path / "nope.json"))


def test_directory_instead_of_file(tmp_path):
    assert "cannot read" in _one(errors_of(tmp_path))


def test_missing_units():
    d = two_rects()
    del d["units"]
    e = _one(errors_of(d))
    assert "units" in e and "missing" in e and '"mm", "cm", "m"' in e


def test_non_finite_coordinate():
    text = json.dumps(two_rects()).replace("[40.0, 0.0]", "[NaN, 0.0]", 1)
    assert "NaN" in text
    e = _one(errors_of(text))
    assert "piece 'front'" in e and "outline vertex 1" in e and "finite" in e


def test_infinite_coordinate():
    text = json.dumps(two_rects()).replace("[40.0, 60.0]", "[Infinity, 60.0]", 1)
    e = _one(errors_of(text))
    assert "piece 'front'" in e and "outline vertex 2" in e and "finite" in e


def test_absurd_size():
    e = _one(errors_of(pattern([rect("sail", 10, 1)], units="m")))
    assert "piece 'sail'" in e and "10.00 m" in e and "5 m" in e and "units" in e


def test_self_intersecting_outline():
    bow = {"name": "bowtie", "outline": [[0, 0], [10, 10], [10, 0], [0, 10]]}
    e = _one(errors_of(pattern([bow])))
    assert "piece 'bowtie' outline" in e and "self-intersecting" in e
    assert "edge 0" in e and "edge 2" in e


def test_zero_area_outline():
    line = {"name": "flat", "outline": [[0, 0], [10, 0], [20, 0]]}
    e = _one(errors_of(pattern([line])))
    assert "piece 'flat' outline" in e and "zero-area" in e and "self-intersecting" not in e


def test_zero_area_outline_folded_back():
    line = {"name": "flat", "outline": [[0, 0], [10, 0], [20, 0], [5, 0]]}
    e = _one(errors_of(pattern([line])))
    assert "piece 'flat' outline" in e and "zero-area" in e


def test_duplicate_consecutive_vertices():
    pc = {"name": "dup", "outline": [[0, 0], [10, 0], [10, 0], [10, 10], [0, 10]]}
    e = _one(errors_of(pattern([pc])))
    assert "piece 'dup' outline vertex 2" in e and "duplicates vertex 1" in e


def test_repeated_first_vertex_is_a_duplicate():
    pc = {"name": "closed", "outline": [[0, 0], [10, 0], [10, 10], [0, 0]]}
    e = _one(errors_of(pattern([pc])))
    assert "piece 'closed' outline vertex 0" in e and "duplicates vertex 3" in e


def test_seam_naming_missing_piece():
    d = pattern([rect("front")], [seam("side", side("front", 1, 2), side("back", 0, 3))])
    e = _one(errors_of(d))
    assert "seam 'side' side b" in e and "'back'" in e and "does not exist" in e


def test_seam_naming_missing_vertex():
    d = pattern([rect("front"), rect("back")], [seam("side", side("front", 1, 7), side("back", 0, 3))])
    e = _one(errors_of(d))
    assert "seam 'side' side a" in e and "vertex 7" in e and "'front'" in e and "0..3" in e


def test_zero_length_seam_side():
    d = pattern([rect("front"), rect("back")], [seam("side", side("front", 1, 2), side("back", 3, 3))])
    e = _one(errors_of(d))
    assert "seam 'side' side b" in e and "zero-length" in e and "vertex 3" in e


def test_zero_length_arc_side():
    d = pattern([rect("front"), rect("back")],
                [seam("side", side("front", 1, 2), {"piece": "back", "start": 20, "end": 20})])
    e = _one(errors_of(d))
    assert "seam 'side' side b" in e and "zero-length" in e


def test_arc_length_outside_the_outline():
    d = pattern([rect("front"), rect("back")],
                [seam("side", side("front", 1, 2), {"piece": "back", "start": 10, "end": 250})])
    e = _one(errors_of(d))
    assert "seam 'side' side b" in e and "end 250" in e and "'back'" in e and "perimeter 200 cm" in e


def test_overlapping_seam_stretches():
    d = pattern([rect("a"), rect("b"), rect("c")],
                [seam("s1", side("a", 0, 2), side("b", 0, 2)),
                 seam("s2", side("a", 1, 3), side("c", 1, 3))])
    e = _one(errors_of(d))
    assert "seam 's2' side a" in e and "overlaps seam 's1' side a" in e and "piece 'a'" in e and "60 cm" in e


def test_touching_seam_stretches_are_fine():
    geom_of(pattern([rect("a"), rect("b")],
                    [seam("s1", side("a", 0, 1), side("b", 0, 1)), seam("s2", side("a", 1, 2), side("b", 1, 2)),
                     seam("s3", side("a", 3, 2, "-"), side("b", 2, 3))]))


def test_overlap_within_one_dart():
    d = pattern([rect("a")], [seam("dart", side("a", 0, 2), side("a", 1, 3))])
    e = _one(errors_of(d))
    assert "seam 'dart' side b" in e and "overlaps seam 'dart' side a" in e


def test_ratio_over_3_is_an_error():
    d = pattern([rect("a", 15, 60), rect("b", 15, 60)], [seam("ruffle", side("a", 1, 2), side("b", 0, 1))])
    e = _one(errors_of(d))
    assert "seam 'ruffle'" in e and "4.00x" in e and "3.0x" in e


def test_more_particles_than_the_cap():
    e = _one(errors_of(two_rects(), max_particles=1000))
    assert "particles" in e and "cap of 1,000" in e
    assert check_pattern(two_rects(), max_particles=DEFAULT_MAX_PARTICLES)[0] is not None


def test_unknown_fabric():
    e = _one(errors_of(pattern([rect("a"), rect("b", fabric="silkk")])))
    assert "piece 'b' fabric" in e and "'silkk'" in e and "cotton" in e


def test_unknown_fabric_override_is_reported_once():
    e = _one(errors_of(two_rects(), fabric_override="silkk"))  # not again for each piece
    assert e.startswith("error: options fabric") and "'silkk'" in e and "cotton" in e


def test_unknown_pattern_default_fabric_is_reported_once():
    e = _one(errors_of(two_rects(fabric="silkk")))
    assert e.startswith("error: pattern fabric") and "'silkk'" in e


def test_schema_violation_names_the_piece():
    d = pattern([rect("a", grain="warp")])  # unknown key
    e = _one(errors_of(d))
    assert "piece 'a'" in e and "grain" in e


def test_curve_on_missing_edge_and_wrong_control_count():
    pc = rect("a", curves=[{"edge": 9, "kind": "quadratic", "control": [[1, 1]]},
                           {"edge": 1, "kind": "cubic", "control": [[1, 1]]}])
    errs = errors_of(pattern([pc]))
    assert len(errs) == 2
    assert any("piece 'a' curve on edge 9" in e and "does not exist" in e for e in errs)
    assert any("piece 'a' curve on edge 1" in e and "2 control point" in e for e in errs)


def test_duplicate_piece_name():
    e = _one(errors_of(pattern([rect("a"), rect("a")])))
    assert "piece 'a'" in e and "duplicate piece name" in e


def test_all_geometry_errors_are_reported():
    """Several independent errors in one file: every one is reported, not just the first."""
    d = pattern([
        {"name": "bowtie", "outline": [[0, 0], [10, 10], [10, 0], [0, 10]]},
        {"name": "dup", "outline": [[0, 0], [10, 0], [10, 0], [10, 10], [0, 10]]},
        rect("ok1"), rect("ok2"), rect("silk", fabric="silkk"),
    ], [
        seam("ghost seam", side("ok1", 0, 1), side("ghost", 0, 1)),
        seam("bad vertex", side("ok1", 1, 9), side("ok2", 0, 1)),
        seam("empty", side("ok1", 2, 2), side("ok2", 1, 2)),
        seam("ruffle", {"piece": "ok1", "start": 105, "end": 115}, side("ok2", 2, 3)),
    ])
    errs = errors_of(d)
    wanted = ["piece 'bowtie' outline", "piece 'dup' outline vertex 2", "piece 'silk' fabric",
              "seam 'ghost seam' side b", "seam 'bad vertex' side a", "seam 'empty' side a", "seam 'ruffle'"]
    for w in wanted:
        assert any(w in e for e in errs), (w, errs)
    assert len(errs) == len(wanted), errs


def test_all_schema_errors_are_reported():
    text = json.dumps(pattern([rect("a"), rect("b")])).replace('"units": "cm", ', "")
    text = text.replace("[40.0, 0.0]", "[NaN, 0.0]").replace("[0.0, 60.0]", "[0.0, Infinity]")
    errs = errors_of(text)
    assert any("units" in e and "missing" in e for e in errs)
    for piece, vertex in (("a", 1), ("b", 1), ("a", 3), ("b", 3)):
        assert any(f"piece '{piece}' outline vertex {vertex}" in e and "finite" in e for e in errs), errs


def test_load_pattern_raises_with_every_error():
    d = pattern([{"name": "bowtie", "outline": [[0, 0], [10, 10], [10, 0], [0, 10]]}, rect("x", fabric="silkk")])
    with pytest.raises(PatternError) as ei:
        load_pattern(d)
    assert len(ei.value.problems) == 2
    assert "bowtie" in str(ei.value) and "silkk" in str(ei.value)
    assert load_pattern(two_rects()).pieces[0].name == "front"
