"""engine.garmentcode: GarmentCode specifications read directly (formulas, conventions, the corpus)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from engine import garmentcode as gc
from engine.garmentcode import GarmentCodeError, arc_center, arc_cubics, convert, is_garmentcode, perp, rel_to_abs
from engine.geometry import bezier_point, rotation_xyz
from engine.pattern import PatternError, check_pattern, load_pattern, parse_pattern

DATA = Path(__file__).resolve().parent / "data"
GC_DIR = DATA / "garmentcode"
SPECS = sorted(GC_DIR.glob("*.json")) + sorted((GC_DIR / "sampled").glob("*.json"))
# exact outlines that cross themselves (GarmentCode's sampler misses them: it splits arcs into 11 chords)
SELF_CROSSING = {"s025_dress_levels_specification": ("left_ftorso", "edge 2", "circle edge 4"),
                 "s028_dress_manypanel_specification": ("skirt_panel_0", "edge 0", "straight edge 1")}
GC_BODY = DATA / "bodies" / "garmentcode_mean_all.obj"


def square_panel(w=10.0, cw=False, **kw) -> dict:
    v = [[0, 0], [w, 0], [w, w], [0, w]]
    if cw:
        v = v[::-1]
    return {"translation": [0, 0, 0], "rotation": [0, 0, 0], "vertices": v,
            "edges": [{"endpoints": [k, (k + 1) % 4]} for k in range(4)], **kw}


def spec(panels: dict, stitches=(), uim=100, **props) -> dict:
    return {"pattern": {"panels": panels, "stitches": list(stitches)},
            "properties": {"units_in_meter": uim, "curvature_coords": "relative", **props}}


# ------------------------------------------------------------------------------------- formulas

def test_perp_is_a_left_turn():
    assert perp(np.array([1.0, 0.0])).tolist() == [0.0, 1.0]
    assert perp(np.array([0.0, 2.0])).tolist() == [-2.0, 0.0]


def test_relative_control_points():
    # start + u (end - start) + v perp(end - start)
    assert np.allclose(rel_to_abs([0, 0], [10, 0], [0.5, 0.2]), [5.0, 2.0])
    assert np.allclose(rel_to_abs([1, 1], [1, 3], [0.25, 0.5]), [0.0, 1.5])
    assert np.allclose(rel_to_abs([2, 0], [0, 0], [0.5, -0.1]), [1.0, 0.2])


def test_quadratic_edge_becomes_bezier_with_absolute_control():
    pn = square_panel()
    pn["edges"][0]["curvature"] = {"type": "quadratic", "params": [[0.5, -0.3]]}
    piece = convert(spec({"p": pn}))["pieces"][0]
    assert piece["curves"] == [{"edge": 0, "kind": "quadratic", "control": [[5.0, -3.0]]}]
    pn["edges"][0]["curvature"] = [0.5, -0.3]  # GarmentCode's legacy form: a quadratic
    assert convert(spec({"p": pn}))["pieces"][0]["curves"][0]["control"] == [[5.0, -3.0]]


def test_cubic_edge_and_absolute_coordinates():
    pn = square_panel()
    pn["edges"][2]["curvature"] = {"type": "cubic", "params": [[0.25, 0.1], [0.75, 0.1]]}
    c = convert(spec({"p": pn}))["pieces"][0]["curves"][0]
    # edge 2 runs (10, 10) -> (0, 10): d = (-10, 0), perp(d) = (0, -10)
    assert c["edge"] == 2 and c["kind"] == "cubic"
    assert np.allclose(c["control"], [[7.5, 9.0], [2.5, 9.0]])
    pn["edges"][2]["curvature"] = {"type": "cubic", "params": [[7.5, 9.0], [2.5, 9.0]]}
    c2 = convert(spec({"p": pn}, curvature_coords="absolute"))["pieces"][0]["curves"][0]
    assert np.allclose(c2["control"], c["control"])


def _cubic_points(pieces, n=200):
    return np.vstack([bezier_point(q, np.linspace(0, 1, n)) for q in pieces])


@pytest.mark.parametrize("large_arc", [False, True])
@pytest.mark.parametrize("right", [False, True])
def test_svg_arc_is_exact_keeps_ends_and_direction(large_arc, right):
    p0, p1, r = np.array([0.0, 0.0]), np.array([30.0, 0.0]), 20.0  # cm
    tol = 1e-3  # 0.01 mm in cm
    pieces = arc_cubics(p0, p1, r, large_arc, right, tol)
    assert np.array_equal(pieces[0][0], p0) and np.array_equal(pieces[-1][3], p1)
    for a, b in zip(pieces[:-1], pieces[1:]):
        assert np.allclose(a[3], b[0])
    # the centre: on the chord's bisector, r from both ends; which side is the SVG rule's
    h = math.sqrt(r * r - 15.0 ** 2)
    c_expected = np.array([15.0, h if large_arc != right else -h])
    c, rr, _, da = arc_center(p0, p1, r, large_arc, right)
    assert np.allclose(c, c_expected) and rr == pytest.approx(r)
    pts = _cubic_points(pieces)
    assert np.abs(np.linalg.norm(pts - c_expected, axis=1) - r).max() < 0.01  # < 0.1 mm of the circle
    # right = SVG sweep: counter-clockwise (increasing angle) in the x-right, y-up plane; the
    # centre is then on the left of the direction of travel everywhere
    for q in pieces:
        mid = bezier_point(q, np.array([0.5]))[0]
        tangent = bezier_point(q, np.array([0.51]))[0] - bezier_point(q, np.array([0.49]))[0]
        to_c = c_expected - mid
        cross = tangent[0] * to_c[1] - tangent[1] * to_c[0]
        assert (cross > 0) == right
    small = 2 * math.asin(15.0 / r)
    assert abs(da) == pytest.approx(2 * math.pi - small if large_arc else small)
    assert (da > 0) == right


def test_svg_arc_radius_too_small_grows_to_half_the_chord():
    pieces = arc_cubics(np.array([0.0, 0.0]), np.array([30.0, 0.0]), 10.0, False, True, 1e-3)
    pts = _cubic_points(pieces)
    assert np.abs(np.linalg.norm(pts - [15.0, 0.0], axis=1) - 15.0).max() < 1e-3
    assert pts[:, 1].min() == pytest.approx(-15.0, abs=1e-3)  # a half circle below the chord


def test_svg_arc_of_a_large_radius_within_tolerance():
    r = 300.0  # cm: 90 degree cubics would be 0.8 mm off; the split uses more pieces
    a = math.radians(100)
    p1 = np.array([r * (math.cos(a) - 1), r * math.sin(a)])
    pieces = arc_cubics(np.array([0.0, 0.0]), p1, r, False, True, 1e-3)
    err = np.abs(np.linalg.norm(_cubic_points(pieces, 400) - [-r, 0.0], axis=1) - r).max()
    assert err <= 1e-3 and len(pieces) > 2


def test_circle_edge_in_a_panel_keeps_seams_on_the_whole_arc():
    a = square_panel(20.0)
    a["edges"][1]["curvature"] = {"type": "circle", "params": [12.0, 0, 1]}
    b = square_panel(20.0)
    d = convert(spec({"a": a, "b": b}, [[{"panel": "a", "edge": 1}, {"panel": "b", "edge": 3}],
                                        [{"panel": "a", "edge": 2}, {"panel": "b", "edge": 0}]]))
    pa = d["pieces"][0]
    n_extra = len(pa["outline"]) - 4
    assert n_extra >= 1 and len(pa["curves"]) == n_extra + 1
    s1, s2 = d["seams"]
    assert s1["a"] == {"piece": "a", "from": 1, "to": 2 + n_extra, "dir": "+"}
    assert s2["a"] == {"piece": "a", "from": 2 + n_extra, "to": 3 + n_extra, "dir": "+"}
    g = load_pattern(d)
    arc = 12.0 * 2 * math.asin(10.0 / 12.0)  # the small arc of radius 12 over a 20 cm chord
    # the engine flattens curves to chords within 0.1 mm: inscribed, a little short
    assert g.seams[0].a.length == pytest.approx(arc / 100, rel=5e-4)
    assert g.seams[0].a.length <= arc / 100


# ------------------------------------------------------------------------------------- stitches

def test_stitch_orientation_end_of_first_meets_start_of_second():
    d = convert(spec({"A": square_panel(), "B": square_panel()},
                     [[{"panel": "A", "edge": 1}, {"panel": "B", "edge": 3}]]))
    (sm,) = d["seams"]
    assert sm["name"] == "A.e1 <-> B.e3"
    assert sm["a"] == {"piece": "A", "from": 1, "to": 2, "dir": "+"}
    assert sm["b"] == {"piece": "B", "from": 0, "to": 3, "dir": "-"}  # B.e3 (3 -> 0) walked backwards
    g = load_pattern(d)
    s = g.seams[0]
    # our rule: start meets start. A.e1 starts at A's vertex 1; B's side starts where B.e3 ends (vertex 0)
    assert s.a.s0 == pytest.approx(g.pieces[0].outline.vertex_s[1])
    assert s.b.s0 == pytest.approx(g.pieces[1].outline.vertex_s[0]) and s.b.direction == -1


def test_stitch_right_wrong_joins_start_to_start():
    d = convert(spec({"A": square_panel(), "B": square_panel()},
                     [[{"panel": "A", "edge": 1}, {"panel": "B", "edge": 3}, "right_wrong"]]))
    assert d["seams"][0]["b"] == {"piece": "B", "from": 3, "to": 0, "dir": "+"}


def test_stitch_within_one_panel_is_a_dart():
    d = convert(json.loads((GC_DIR / "gc_dress_pencil.json").read_text()))
    darts = [s for s in d["seams"] if s["a"]["piece"] == s["b"]["piece"]]
    assert darts and darts[0]["name"].split(" <-> ")[0].split(".e")[0] == darts[0]["a"]["piece"]


def test_orientation_rule_matches_garmentcode_placement():
    """Over the corpus, the ends our seams join are (almost always) the nearer pairing in 3D as
    GarmentCode placed them; the opposite rule would lose on nearly every seam."""
    near = total = 0
    for f in SPECS[::3]:
        try:
            g = load_pattern(f)
        except PatternError:
            continue
        for s in g.seams:
            pa, pb = g.pieces[s.a.piece], g.pieces[s.b.piece]
            ends = [pg.to_world(pg.outline.point_at(np.array([sd.s0, sd.s0 + sd.direction * sd.length])))
                    for pg, sd in ((pa, s.a), (pb, s.b))]
            d = np.linalg.norm(ends[0][:, None] - ends[1][None], axis=2)  # a end i <-> b end j
            near += d[0, 0] + d[1, 1] <= d[0, 1] + d[1, 0] + 1e-9
            total += 1
    assert total > 250 and near / total > 0.9


# ------------------------------------------------------------------------------------- panels

def test_clockwise_panel_stays_in_place_and_its_outside_faces_out():
    rot, tr = [20.0, -35.0, 50.0], [3.0, 100.0, -15.0]
    pn = square_panel(10.0, cw=True, rotation=rot, translation=tr)
    pn["edges"][0]["curvature"] = {"type": "quadratic", "params": [[0.5, 0.2]]}
    d = convert(spec({"back": pn}))
    g = load_pattern(d)
    pg = g.pieces[0]
    assert pg.ccw  # mirrored: counter-clockwise in our file
    # GarmentCode's world points: R (x, y, 0) + t, R = Rz Ry Rx (independently built here)
    rx, ry, rz = (math.radians(a) for a in rot)
    Rx = np.array([[1, 0, 0], [0, math.cos(rx), -math.sin(rx)], [0, math.sin(rx), math.cos(rx)]])
    Ry = np.array([[math.cos(ry), 0, math.sin(ry)], [0, 1, 0], [-math.sin(ry), 0, math.cos(ry)]])
    Rz = np.array([[math.cos(rz), -math.sin(rz), 0], [math.sin(rz), math.cos(rz), 0], [0, 0, 1]])
    R = Rz @ Ry @ Rx
    V = np.array(pn["vertices"], dtype=float)
    gc_world = (np.c_[V, np.zeros(4)] @ R.T + tr) / 100
    assert np.allclose(pg.to_world(np.asarray(d["pieces"][0]["outline"]) / 100), gc_world, atol=1e-12)
    # the quadratic's control point lands where GarmentCode puts it
    ctrl = rel_to_abs(V[0], V[1], [0.5, 0.2])
    assert np.allclose(pg.to_world(np.asarray(d["pieces"][0]["curves"][0]["control"]) / 100),
                       (R @ np.r_[ctrl, 0] + tr) / 100)
    # outside: GarmentCode's normal of a clockwise loop is -R z; ours is +z of the piece, rotated
    assert np.allclose(pg.rotation[:, 2], -R[:, 2])


def test_counter_clockwise_panel_is_unchanged():
    pn = square_panel(10.0, rotation=[0, 90, 0], translation=[1, 2, 3])
    piece = convert(spec({"p": pn}))["pieces"][0]
    assert piece["outline"] == pn["vertices"] and piece["placement"]["rotation_deg"] == [0, 90, 0]


def test_rotation_order_is_rz_ry_rx():
    R = rotation_xyz((30.0, 40.0, 50.0))
    a, b, c = (math.radians(x) for x in (30.0, 40.0, 50.0))
    x_axis = R @ [1, 0, 0]
    # Rz Ry Rx applied to x: Rx leaves it, Ry tilts it to (cos b, 0, -sin b), Rz turns that about z
    assert np.allclose(x_axis, [math.cos(c) * math.cos(b), math.sin(c) * math.cos(b), -math.sin(b)])
    pn = square_panel(10.0, rotation=[30.0, 40.0, 50.0])
    g = load_pattern(convert(spec({"p": pn})))
    assert np.allclose(g.pieces[0].rotation, R)


@pytest.mark.parametrize("uim,unit", [(100, "cm"), (1000, "mm"), (1, "m"), (39.37, "cm")])
def test_units_in_meter(uim, unit):
    """The same 40 cm panel (one arc edge) written in each unit converts to the same metres."""
    k = uim / 100  # file numbers per cm
    pn = square_panel(40.0 * k, translation=[40.0 * k, 80.0 * k, 0])
    pn["edges"][0]["curvature"] = {"type": "circle", "params": [40.0 * k, 0, 0]}
    d = convert(spec({"p": pn}, uim=uim))
    assert d["units"] == unit
    # kept as written in a unit we have; any other unit's numbers converted to cm
    assert d["pieces"][0]["outline"][1][0] == pytest.approx(40.0 * k if uim in (100, 1000, 1) else 40.0)
    g = load_pattern(d).pieces[0]
    assert g.translation[0] == pytest.approx(0.40) and g.translation[1] == pytest.approx(0.80)
    arc = 0.40 * 2 * math.asin(0.5)  # radius 40 cm over a 40 cm chord: 60 degrees
    assert g.outline.length == pytest.approx(3 * 0.40 + arc, rel=2e-4)


def test_units_missing_is_an_error():
    d = spec({"p": square_panel()})
    del d["properties"]["units_in_meter"]
    with pytest.raises(GarmentCodeError, match="units_in_meter"):
        convert(d)


# ------------------------------------------------------------------------------------- errors

@pytest.mark.parametrize("edit,where,msg", [
    (lambda p: p["edges"][2].update(curvature={"type": "spline", "params": []}), "panel 'p' edge 2",
     "unknown curvature type 'spline'"),
    (lambda p: p["edges"][1].update(curvature={"type": "cubic", "params": [[0.5, 0.1]]}), "panel 'p' edge 1",
     "cubic curve needs 2"),
    (lambda p: p["edges"][3].update(curvature={"type": "circle", "params": [-3, 0, 1]}), "panel 'p' edge 3",
     "radius > 0"),
    (lambda p: p["edges"][0].update(weight=3), "panel 'p' edge 0", "unknown edge field"),
    (lambda p: p["edges"][1].update(endpoints=[1, 7]), "panel 'p' edge 1", "vertex 7 does not exist"),
    (lambda p: p["edges"][1].update(endpoints=[1, 3]), "panel 'p' edge 1", "closed loop"),
    (lambda p: p.update(colour="red"), "panel 'p'", "unknown panel field"),
])
def test_unknown_or_broken_edges_are_named_errors(edit, where, msg):
    pn = square_panel()
    edit(pn)
    with pytest.raises(GarmentCodeError) as e:
        convert(spec({"p": pn}))
    assert any(where in p.where and msg in p.message for p in e.value.problems), str(e.value)


@pytest.mark.parametrize("stitch,msg", [
    ([{"panel": "q", "edge": 0}, {"panel": "p", "edge": 1}], "names panel 'q'"),
    ([{"panel": "p", "edge": 9}, {"panel": "p", "edge": 1}], "has no edge 9"),
    ([{"panel": "p", "edge": 0}, {"panel": "p", "edge": 2}, "wrong_right"], "right_wrong"),
])
def test_bad_stitches_are_named_errors(stitch, msg):
    with pytest.raises(GarmentCodeError, match=msg):
        convert(spec({"p": square_panel()}, [stitch]))


def test_errors_reach_check_pattern_as_problems():
    pn = square_panel()
    pn["edges"][2]["curvature"] = {"type": "spline", "params": []}
    geom, probs = check_pattern(spec({"p": pn}))
    assert geom is None and "GarmentCode panel 'p' edge 2" in probs[0].where


# ------------------------------------------------------------------------------------- detection, corpus

def test_detection():
    assert is_garmentcode(json.loads(SPECS[0].read_text()))
    assert is_garmentcode({"properties": {"units_in_meter": 100}})
    for p in (Path(__file__).resolve().parent.parent / "patterns").glob("*.json"):
        assert not is_garmentcode(json.loads(p.read_text()))


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_every_spec_converts_to_our_schema(path):
    data = json.loads(path.read_text())
    if path.stem in SELF_CROSSING:
        panel, edge, other = SELF_CROSSING[path.stem]
        with pytest.raises(GarmentCodeError) as e:
            convert(data)
        assert any(f"panel {panel!r} {edge}" in p.where and other in p.message for p in e.value.problems)
        return
    d = convert(data)
    pat, probs = parse_pattern(d)
    assert pat is not None and not probs
    assert len(d["seams"]) == len(data["pattern"]["stitches"])
    assert {p["name"] for p in d["pieces"]} == set(data["pattern"]["panels"])


def _gc_edge_length(panel: dict, k: int, scale: float) -> float:
    """Length of GarmentCode edge k, computed here independently (dense sampling / arc formula)."""
    V = np.asarray(panel["vertices"], dtype=float) * scale
    e = panel["edges"][k]
    s, t = V[e["endpoints"][0]], V[e["endpoints"][1]]
    cv = e.get("curvature")
    if cv is None:
        return float(np.linalg.norm(t - s))
    if cv["type"] == "circle":
        r, large, _ = cv["params"]
        c = np.linalg.norm(t - s)
        r = max(r * scale, c / 2)
        small = 2 * math.asin(min(1.0, c / (2 * r)))
        return r * (2 * math.pi - small if large else small)
    d = t - s
    n = np.array([-d[1], d[0]])
    ctrl = [s] + [s + u * d + v * n for u, v in cv["params"]] + [t]
    ts = np.linspace(0, 1, 4001)[:, None]
    k_ = len(ctrl) - 1
    pts = sum(math.comb(k_, i) * ts ** i * (1 - ts) ** (k_ - i) * ctrl[i] for i in range(k_ + 1))
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


@pytest.mark.parametrize("path", [GC_DIR / "gc_dress_pencil.json", GC_DIR / "gc_skirt_2panel_gathered_wb.json",
                                  GC_DIR / "sampled" / "s000_dress_levels_specification.json",
                                  GC_DIR / "sampled" / "s012_skirt_circle_specification.json"], ids=lambda p: p.stem)
def test_seam_sides_are_the_stitched_edges(path):
    data = json.loads(path.read_text())
    g = load_pattern(path)
    for st, sm in zip(data["pattern"]["stitches"], g.seams):
        for side, sg in ((st[0], sm.a), (st[1], sm.b)):
            want = _gc_edge_length(data["pattern"]["panels"][side["panel"]], side["edge"], 0.01)
            assert sg.length == pytest.approx(want, rel=2e-4, abs=2e-5), (sm.name, side)


def test_gather_ratios_match_the_manifest():
    rows = {r["name"]: r for r in csv.DictReader((GC_DIR / "sampled" / "MANIFEST.csv").open())}
    for name in ("s000_dress_levels", "s001_jumpsuit", "s012_skirt_circle"):
        data = json.loads((GC_DIR / "sampled" / f"{name}_specification.json").read_text())
        ratios = [max(a, b) / min(a, b) for _, a, b in gc.stitch_ratios(data)]
        want = float(rows[name]["max_seam_len_ratio"])  # GarmentCode curves sampled at 24 points
        assert max(ratios) == pytest.approx(want, rel=0.01)
        assert max(ratios) < 3.0


def test_read_pattern_json_converts_and_names_from_the_file():
    g = load_pattern(GC_DIR / "sampled" / "s003_top_sleeveless_specification.json")
    assert g.name == "s003_top_sleeveless" and len(g.pieces) == 8


def test_cli_convert_writes_a_valid_pattern(tmp_path, capsys):
    from seamsim.cli import main
    out = tmp_path / "skirt.json"
    assert main(["convert", str(GC_DIR / "gc_skirt_2panel_gathered_wb.json"), str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["format"] == "seamsim-pattern/1" and d["name"] == "gc_skirt_2panel_gathered_wb"
    assert check_pattern(out)[0] is not None
    assert main(["convert", str(GC_DIR / "sampled" / "s028_dress_manypanel_specification.json"),
                 str(tmp_path / "x.json")]) == 2
    assert "skirt_panel_0" in capsys.readouterr().err


# ------------------------------------------------------------------------------------- fit

def test_garmentcode_body_frame_constant_is_measured():
    import trimesh

    from engine.garmentcode_fit import GARMENTCODE_MEAN_ALL, body_frame
    m = trimesh.load(GC_BODY, process=False)
    f = body_frame(m.vertices, m.faces)
    for k in ("y0", "height", "xc", "width", "zc", "depth"):
        assert getattr(f, k) == pytest.approx(getattr(GARMENTCODE_MEAN_ALL, k), abs=1e-3), k


def test_map_point_per_axis():
    from engine.garmentcode_fit import BodyFrame, map_point
    src = BodyFrame(y0=0.0, height=2.0, xc=0.0, width=0.4, zc=0.0, depth=0.2)
    dst = BodyFrame(y0=1.0, height=1.0, xc=0.1, width=0.2, zc=0.05, depth=0.4)
    assert np.allclose(map_point(np.array([0.2, 1.0, 0.1]), src, dst), [0.1 + 0.1, 1.5, 0.05 + 0.2])
    assert np.allclose(map_point(np.array([0.3, 0.7, -0.2]), src, src), [0.3, 0.7, -0.2])


def test_fit_to_the_default_mannequin_moves_panels_off_the_skin():
    from engine.body import load_body
    from engine.garmentcode_fit import CLEARANCE_M, _piece_points, fit_placement
    body = load_body("default")
    data = json.loads((GC_DIR / "sampled" / "s022_dress_levels_specification.json").read_text())
    plain = convert(data)
    fitted = fit_placement(plain, body)
    assert [p["outline"] for p in plain["pieces"]] == [p["outline"] for p in fitted["pieces"]]
    assert plain["seams"] == fitted["seams"]
    for a, b in zip(plain["pieces"], fitted["pieces"]):
        assert a["placement"]["rotation_deg"] == b["placement"]["rotation_deg"]
        P, *_ = _piece_points(b, 0.01)
        phi, _ = body.sample(P)
        assert phi.min() > 0.5 * CLEARANCE_M, b["name"]
    # (GarmentCode's skirt_back starts 2 cm inside its own body.) The panels land lower on the
    # 1.666 m mannequin than on the 1.72 m body, by about the height ratio
    y0 = next(p for p in plain["pieces"] if p["name"] == "skirt_back")["placement"]["translation"][1]
    y1 = next(p for p in fitted["pieces"] if p["name"] == "skirt_back")["placement"]["translation"][1]
    assert y1 < y0 and y1 == pytest.approx(y0 * 1.666 / 1.72, abs=3.0)


# ------------------------------------------------------------------------------------- REST API

def test_rest_api_accepts_a_specification_as_it_is(tmp_path):
    from fastapi.testclient import TestClient

    from server import Settings, create_app
    from server_util import BASE
    path = GC_DIR / "gc_skirt_2panel_gathered_wb.json"
    app = create_app(Settings(data_dir=tmp_path, start_worker=False))
    with TestClient(app, base_url=BASE) as c:
        r = c.post("/api/validate", json={"pattern": json.loads(path.read_text()), "options": {"body": "none"}})
        assert r.status_code == 200, r.text
        assert r.json()["valid"] and "piece 'wb_front'" in r.json()["summary"]
        # the upload page sends the file as multipart
        r = c.post("/api/validate", files={"pattern": (path.name, path.read_bytes(), "application/json")})
        assert r.status_code == 200 and r.json()["valid"], r.text
        bad = json.loads(path.read_text())
        bad["pattern"]["panels"]["wb_front"]["edges"][1]["curvature"] = {"type": "spline", "params": []}
        r = c.post("/api/validate", json={"pattern": bad})
        assert r.status_code == 422 and "GarmentCode panel 'wb_front' edge 1" in r.json()["problems"][0]["text"]


def test_two_arc_panel_and_degenerate_edges():
    lens = {"translation": [0, 0, 0], "rotation": [0, 0, 0], "vertices": [[0, 0], [20, 0]],
            "edges": [{"endpoints": [0, 1], "curvature": {"type": "circle", "params": [15, 0, 1]}},
                      {"endpoints": [1, 0], "curvature": {"type": "circle", "params": [15, 0, 1]}}]}
    g = load_pattern(convert(spec({"lens": lens})))
    half = 15 * 2 * math.asin(10 / 15)
    assert g.pieces[0].outline.length == pytest.approx(2 * half / 100, rel=5e-4)
    flat = dict(lens, edges=[{"endpoints": [0, 1]}, {"endpoints": [1, 0]}])
    with pytest.raises(GarmentCodeError, match="no area"):
        convert(spec({"flat": flat}))
    pn = square_panel()
    pn["vertices"][2] = pn["vertices"][1]
    with pytest.raises(GarmentCodeError, match="zero-length edge") as e:
        convert(spec({"p": pn}))
    assert e.value.problems[0].where == "GarmentCode panel 'p' edge 1"


def test_normalize_panel_translation_centres_the_vertices():
    pn = square_panel(10.0, translation=[1.0, 2.0, 3.0])
    d = convert(spec({"p": pn}, normalize_panel_translation=True))
    piece = d["pieces"][0]
    assert np.allclose(np.mean(piece["outline"], axis=0), 0.0)
    assert piece["placement"]["translation"] == [6.0, 7.0, 3.0]
