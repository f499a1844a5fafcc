"""engine.ringfit: loops of fabric round the body, the body's convex girth, and the move of a
garment whose top ring is too tight where it is placed."""

import dataclasses
import math

import numpy as np
import pytest

from body_util import revolution_mesh
from engine.body import body_from_arrays
from engine.pattern import load_pattern
from engine.options import SimOptions
from engine.ringfit import (RING_HOLD_BAND, RING_SEW_GRAVITY, BodyGirth, fit_rings, garment_loops, misfit,
                            ring_loops, ring_shift, round_trunk, sew_options, top_ring)

SEGMENTS = 48  # sides of the test body's cross-sections


def radius(y: np.ndarray) -> np.ndarray:
    """The test body: a column of revolution, 15 cm round-radius at the 'hips' (y 0.8 m), 12 cm
    at the 'waist' (y 1.0 m), a cosine between and constant beyond (y 0.3-1.5 m)."""
    t = np.clip((np.asarray(y) - 0.8) / 0.2, 0.0, 1.0)
    return 0.15 - 0.03 * (1 - np.cos(math.pi * t)) / 2


def column():
    """The test body's closed mesh (SEGMENTS-sided rings every cm, capped)."""
    return revolution_mesh(radius, SEGMENTS)


@pytest.fixture(scope="module")
def body():
    V, F = column()
    return body_from_arrays(V, F, name="column", spacing=0.02, use_cache=False)


def band(girth_cm: float, y_cm: float, height_cm: float = 10.0, above: bool = False) -> dict:
    """A waistband of two rectangles (front at z +20 cm, back at -20 cm) sewn at both sides, its
    bottom at y_cm; `above`: a third piece sewn to its top edge reaching 40 cm higher (a bodice)."""
    w = girth_cm / 4
    rect = [[-w, 0], [w, 0], [w, height_cm], [-w, height_cm]]
    pieces = [{"name": "wb_front", "outline": rect, "placement": {"translation": [0, y_cm, 20]}},
              {"name": "wb_back", "outline": rect, "placement": {"translation": [0, y_cm, -20],
                                                                 "rotation_deg": [0, 180, 0]}}]
    seams = [{"a": {"piece": "wb_front", "from": 1, "to": 2, "dir": "+"},
              "b": {"piece": "wb_back", "from": 0, "to": 3, "dir": "-"}},
             {"a": {"piece": "wb_front", "from": 0, "to": 3, "dir": "-"},
              "b": {"piece": "wb_back", "from": 1, "to": 2, "dir": "+"}}]
    if above:
        pieces.append({"name": "bodice", "outline": [[-w, 0], [w, 0], [w, 40], [-w, 40]],
                       "placement": {"translation": [0, y_cm + height_cm, 20]}})
        seams.append({"a": {"piece": "wb_front", "from": 2, "to": 3, "dir": "+"},
                      "b": {"piece": "bodice", "from": 1, "to": 0, "dir": "-"}})
    return {"units": "cm", "cell_size": 2.0, "pieces": pieces, "seams": seams}


def test_body_girth_is_the_convex_perimeter_plus_skin(body):
    """The column's cross-section is a regular SEGMENTS-gon: perimeter 2 n r sin(pi / n); the skin
    adds 2 pi skin; the axis is the column's (0, 0)."""
    g = BodyGirth(body.vertices, body.faces, skin=0.004)
    n = SEGMENTS
    for y in (0.5, 0.9, 1.0, 1.3):
        want = 2 * n * float(radius(y)) * math.sin(math.pi / n) + 2 * math.pi * 0.004
        assert g.girth(y) == pytest.approx(want, abs=1e-6)
    assert np.abs(g.axis).max() < 1e-3
    assert g.girth(1.8) == 0.0  # above the body: nothing to wrap


def test_band_loops_are_found_with_their_girth_and_height(body):
    """Two 21 cm rectangles sewn at both sides: one loop per cm of height, 84 cm of fabric round,
    round the trunk; a loop that is not closed (no side seams) is none."""
    geom = load_pattern(band(84.0, 80.0))
    loops = round_trunk(garment_loops(geom), np.zeros(2))
    assert len(loops) == 10
    assert all(lp.girth == pytest.approx(0.84, abs=1e-9) for lp in loops)
    assert sorted(set(lp.pieces) for lp in loops)[0] == {0, 1}
    assert [round(lp.y, 3) for lp in sorted(loops, key=lambda lp: lp.y)] == pytest.approx(
        [0.805 + 0.01 * k for k in range(10)])
    open_band = band(84.0, 80.0)
    open_band["seams"] = open_band["seams"][:1]
    assert garment_loops(load_pattern(open_band)) == []


def test_misfit_of_a_band_against_the_column(body):
    """misfit = body girth / fabric girth - 1 at the band's worst level, shifted by dy."""
    g = BodyGirth(body.vertices, body.faces)
    loops = top_ring(round_trunk(garment_loops(load_pattern(band(84.0, 80.0))), g.axis))
    worst = max(g.girth(lp.y) for lp in loops)
    assert misfit(loops, g, 0.0) == pytest.approx(worst / 0.84 - 1)
    assert misfit(loops, g, 0.0) > 0.1  # ~94 cm of hips against 84 cm of band
    assert misfit(loops, g, 0.2) < 0.0  # at the waist (75 cm round) it is loose


def test_a_tight_band_is_moved_up_to_where_it_fits(body):
    """An 84 cm band at the 94 cm hips moves up to the first height where the column is at most
    84 cm round; its pieces keep their shapes and relative places; the warning names them."""
    geom = load_pattern(band(84.0, 80.0))
    moved = fit_rings(geom, body, 0.004, 0.1)
    dy = moved.pieces[0].translation[1] - geom.pieces[0].translation[1]
    assert 0.05 < dy < 0.2
    assert moved.pieces[1].translation[1] - geom.pieces[1].translation[1] == pytest.approx(dy)
    g = BodyGirth(body.vertices, body.faces, 0.004)
    loops = top_ring(round_trunk(garment_loops(geom), g.axis))
    assert misfit(loops, g, dy) <= 0.0 < misfit(loops, g, dy - 0.01)
    (w,) = moved.placement_warnings
    assert "pieces wb_front, wb_back is 84.0 cm round" in w and f"moved {dy * 100:.0f} cm up the body, where it fits" in w
    # sewn held at its new height (unless the caller chose a band); an unmoved garment sews as asked
    assert moved.ring_shift == pytest.approx(dy) and geom.ring_shift == 0.0
    assert sew_options(moved, SimOptions()).sew_height_band == RING_HOLD_BAND
    assert sew_options(moved, SimOptions(sew_height_band=0.3)).sew_height_band == 0.3
    # opt-in, under a fraction of gravity, so that its flared panels hang from the band (sew_gravity wins)
    assert sew_options(moved, SimOptions()).sew_gravity == 0.0
    ring = SimOptions(ring_sew_gravity=RING_SEW_GRAVITY)
    assert sew_options(moved, ring).sew_gravity == RING_SEW_GRAVITY > 0.0
    assert sew_options(moved, dataclasses.replace(ring, sew_gravity=1.0)).sew_gravity == 1.0
    assert sew_options(geom, ring) is ring
    opt = SimOptions()
    assert sew_options(geom, opt) is opt


def test_a_band_that_fits_or_hangs_from_pieces_above_is_not_moved(body):
    """A band that fits is untouched (the same geometry, no warning); so is a tight one with a
    bodice above it (the bodice places the garment), though alone it would move."""
    geom = load_pattern(band(100.0, 80.0))
    assert fit_rings(geom, body, 0.004, 0.1) is geom
    hung = load_pattern(band(84.0, 80.0, above=True))
    assert ring_shift(hung, body, 0.004, 0.1) == (0.0, [])
    g = BodyGirth(body.vertices, body.faces, 0.004)
    ring = ring_loops(hung, g.axis)
    assert {frozenset(lp.pieces) for lp in ring} == {frozenset({0, 1})} and misfit(ring, g, 0.0) > 0.1


def curved_band(sag_cm: float = 6.0, height_cm: float = 4.0, w: float = 21.0, n: int = 12) -> dict:
    """A two-piece band like GarmentCode's curved waistbands: the front a trapezoid, the back a
    'smile' whose edges dip sag_cm at its centre, more than its height; both with short slanted
    side seams (4 cm tall, 1 cm out), sewn at both sides; its bottom at y 90 cm."""
    xs = np.linspace(-w, w, n + 1)
    dip = sag_cm * ((xs / w) ** 2 - 1.0)
    bottom = [[float(x), float(y)] for x, y in zip(xs, dip)]
    top = [[float(x * (w + 1) / w), float(y + height_cm)] for x, y in zip(xs, dip)][::-1]
    front = [[-w, 0], [w, 0], [w + 1, height_cm], [-w - 1, height_cm]]
    pieces = [{"name": "wb_front", "outline": front, "placement": {"translation": [0, 90, 20]}},
              {"name": "wb_back", "outline": bottom + top, "placement": {"translation": [0, 90, -20],
                                                                        "rotation_deg": [0, 180, 0]}}]
    seams = [{"a": {"piece": "wb_front", "from": 1, "to": 2, "dir": "+"},
              "b": {"piece": "wb_back", "from": 0, "to": 2 * n + 1, "dir": "-"}},
             {"a": {"piece": "wb_front", "from": 0, "to": 3, "dir": "-"},
              "b": {"piece": "wb_back", "from": n, "to": n + 1, "dir": "+"}}]
    return {"units": "cm", "cell_size": 2.0, "pieces": pieces, "seams": seams}


def test_a_curved_band_with_short_slanted_sides_is_a_loop():
    """No horizontal level joins the curved back's two side seams (every level leaves it by its
    top or bottom edge), yet the band is a closed ring: its loops cross the back along it, side
    seam to side seam, their girth the front's cut plus the back's length between its edges."""
    spec = curved_band()
    geom = load_pattern(spec)
    loops = round_trunk(garment_loops(geom), np.zeros(2))
    assert loops and all(set(lp.pieces) == {0, 1} for lp in loops)
    back = np.asarray(spec["pieces"][1]["outline"]) / 100
    edge = [float(np.linalg.norm(np.diff(e, axis=0), axis=1).sum()) for e in (back[:13], back[13:])]
    for lp in loops:
        front = 0.42 + 0.02 * (lp.y - 0.9) / 0.04  # the trapezoid's width at the loop's height
        assert min(edge) - 0.005 <= lp.girth - front <= max(edge) + 0.005
    flat = load_pattern(curved_band(sag_cm=0.0))  # a flat back: the levels cross it as before
    assert all(lp.girth == pytest.approx(0.42 + 0.42 + 0.04 * (lp.y - 0.9) / 0.04, abs=1e-6)
               for lp in round_trunk(garment_loops(flat), np.zeros(2)))


def _reference_cuts(ct, y: float) -> list[tuple[float, float, float]]:
    """_Cutter.cuts as it was written before its per-piece arrays (the same arithmetic per call)."""
    P = ct.o.points
    h = P @ ct.g + ct.c - y
    h1 = np.roll(h, -1)
    k = np.nonzero((h >= 0.0) != (h1 >= 0.0))[0]
    if len(k) < 2:
        return []
    t = h[k] / (h[k] - h1[k])
    X = P[k] + t[:, None] * (np.roll(P, -1, axis=0)[k] - P[k])
    s = ct.o.cum[k] + t * ct.o.seg_len[k]
    order = np.argsort(X @ np.array([-ct.g[1], ct.g[0]]))
    X, s = X[order], s[order]
    return [(float(s[i]), float(s[i + 1]), float(np.linalg.norm(X[i + 1] - X[i])))
            for i in range(0, len(s) - 1, 2) if np.linalg.norm(X[i + 1] - X[i]) > 1e-6]


def test_cutter_points_heights_and_cuts_are_those_of_the_outline_bit_for_bit():
    from pathlib import Path
    from engine.ringfit import _Cutter
    geom = load_pattern(Path(__file__).parent.parent / "patterns" / "skirt.json")
    rng = np.random.default_rng(3)
    for pg in geom.pieces:
        ct = _Cutter(pg, geom)
        L = ct.o.length
        s = np.concatenate([rng.uniform(-L, 2 * L, 50), ct.o.cum[:5], [0.0, L, -L, 2 * L]])
        ref = ct.o.point_at(s)
        assert np.array_equal(np.array([ct._point(v) for v in s]), ref)
        assert [ct.height(v) for v in s] == [float(ct.g @ ct.o.point_at(np.array([v]))[0] + ct.c) for v in s]
        for y in np.linspace(ct.ylo - 0.01, ct.yhi + 0.01, 40):
            assert ct.cuts(float(y)) == _reference_cuts(ct, float(y))


def test_body_girth_is_built_once_per_body_and_skin(body):
    from engine.ringfit import body_girth
    a = body_girth(body, 0.003)
    assert body_girth(body, 0.003) is a
    b = body_girth(body, 0.004)
    assert b is not a and b.girth(1.0) == pytest.approx(a.girth(1.0) + 2 * math.pi * 0.001)
    assert a.girth(1.0) == BodyGirth(body.vertices, body.faces, 0.003).girth(1.0)


def test_every_ring_counts_and_one_over_a_percent_too_tight_moves_the_garment_with_ring_fit_all(body):
    """AssembleOptions.ring_fit_all: a 92 cm band on the column's 96.7 cm hips (5 % too tight, under
    the 10 % strain cap: not moved by default) moves up to where it fits; so does a garment whose
    top ring is loose (a 120 cm band above) when a ring below it is that tight."""
    geom = load_pattern(band(92.0, 60.0))
    assert ring_shift(geom, body, 0.004, 0.1) == (0.0, [])
    dy, (w,) = ring_shift(geom, body, 0.004, 0.1, all_rings=True)
    g = BodyGirth(body.vertices, body.faces, 0.004)
    loops = round_trunk(garment_loops(geom), g.axis)
    assert misfit(loops, g, dy) <= 0.0 < misfit(loops, g, dy - 0.01) and 0.01 < misfit(loops, g, 0.0) < 0.1
    assert "92.0 cm round" in w and "where it fits" in w
    assert fit_rings(geom, body, 0.004, 0.1, all_rings=True).ring_shift == pytest.approx(dy)
    two = band(92.0, 60.0)
    top = band(120.0, 75.0)
    for p in top["pieces"]:
        p["name"] = "top_" + p["name"]
    for s in top["seams"]:
        s["a"]["piece"], s["b"]["piece"] = "top_" + s["a"]["piece"], "top_" + s["b"]["piece"]
    two["pieces"] += top["pieces"]
    two["seams"] += top["seams"]
    geom = load_pattern(two)
    assert ring_shift(geom, body, 0.004, 0.1) == (0.0, [])  # its top ring (the loose band) fits
    assert ring_shift(geom, body, 0.004, 0.1, all_rings=True)[0] == pytest.approx(dy)
