"""engine.seamrings: closed seam rings round the trunk, and the length error a body too big for them
forces (a ring, a band between two rings, a band with a hem)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from body_util import revolution_mesh
from engine import metrics as M
from engine.body import body_from_arrays
from engine.model import build_model
from engine.pattern import load_pattern
from engine.seamrings import HEM_TOL, ring_fits, ring_warnings, seam_rings

SEGMENTS = 48
WAIST_Y = 1.0
SKIN = 0.001


def radius(y):
    """The test body: a column of revolution 12 cm in radius at the 'waist' (y 1.0 m), wider by
    30 cm per metre above and below it (a narrow waist at one height only, rounded over 2 cm),
    y 0.3-1.5 m."""
    d = np.asarray(y, float) - WAIST_Y
    return 0.12 + 0.3 * (np.sqrt(d * d + 0.02 ** 2) - 0.02)


def girth(y: float) -> float:
    """The body's convex girth at y at the skin: the SEGMENTS-gon's perimeter plus 2 pi skin."""
    return 2 * SEGMENTS * float(radius(y)) * math.sin(math.pi / SEGMENTS) + 2 * math.pi * SKIN


@pytest.fixture(scope="module")
def body():
    V, F = revolution_mesh(radius, SEGMENTS)
    return body_from_arrays(V, F, name="waist", spacing=0.02, use_cache=False)


def _tube(name: str, front: float, back: float, height: float, y: float) -> tuple[list, list]:
    """Two rectangles (front at z +20 cm, back at -20 cm turned to face it) sewn at both sides into
    a tube, widths in cm, bottom at y cm."""
    pieces = [{"name": f"{name}_front", "outline": [[-front / 2, 0], [front / 2, 0], [front / 2, height],
                                                    [-front / 2, height]],
               "placement": {"translation": [0, y, 20]}},
              {"name": f"{name}_back", "outline": [[-back / 2, 0], [back / 2, 0], [back / 2, height],
                                                   [-back / 2, height]],
               "placement": {"translation": [0, y, -20], "rotation_deg": [0, 180, 0]}}]
    seams = [{"name": f"{name}_right", "a": {"piece": f"{name}_front", "from": 1, "to": 2, "dir": "+"},
              "b": {"piece": f"{name}_back", "from": 0, "to": 3, "dir": "-"}},
             {"name": f"{name}_left", "a": {"piece": f"{name}_front", "from": 0, "to": 3, "dir": "-"},
              "b": {"piece": f"{name}_back", "from": 1, "to": 2, "dir": "+"}}]
    return pieces, seams


def skirt(wb: tuple[float, float], sk: tuple[float, float], wb_height: float = 6.0, bodice: bool = False,
          length: float = 5.0) -> dict:
    """A waistband tube (front, back widths wb) sewn at its bottom edge to a skirt tube (sk, `length`
    cm long, placed 5 cm below the band), front to front and back to back; bodice: a third tube as
    wide as the band, 2 cm tall, sewn to its top edge."""
    p1, s1 = _tube("wb", *wb, wb_height, 90)
    p2, s2 = _tube("skirt", *sk, length, 85 - length)
    seams = s1 + s2 + [
        {"name": "waist_front", "a": {"piece": "wb_front", "from": 0, "to": 1, "dir": "+"},
         "b": {"piece": "skirt_front", "from": 3, "to": 2, "dir": "-"}},
        {"name": "waist_back", "a": {"piece": "wb_back", "from": 0, "to": 1, "dir": "+"},
         "b": {"piece": "skirt_back", "from": 3, "to": 2, "dir": "-"}}]
    pieces = p1 + p2
    if bodice:
        p3, s3 = _tube("bodice", *wb, 2, 90 + wb_height)
        pieces += p3
        seams += s3 + [
            {"name": "top_front", "a": {"piece": "wb_front", "from": 3, "to": 2, "dir": "-"},
             "b": {"piece": "bodice_front", "from": 0, "to": 1, "dir": "+"}},
            {"name": "top_back", "a": {"piece": "wb_back", "from": 3, "to": 2, "dir": "-"},
             "b": {"piece": "bodice_back", "from": 0, "to": 1, "dir": "+"}}]
    return {"units": "cm", "cell_size": 2.0, "pieces": pieces, "seams": seams}


def model_of(p: dict):
    return build_model(load_pattern(p))


def sewn_at(model, y: float) -> np.ndarray:
    """The embedded points as if every seam were closed (each pair at its midpoint) and the garment
    moved so that the waist seams' mean height is y (the test's 'end of the run')."""
    pts = model.pts
    xe = np.array(model.emb_x0, dtype=np.float64)
    mid = 0.5 * (xe[pts.pair_a] + xe[pts.pair_b])
    xe[pts.pair_a], xe[pts.pair_b] = mid, mid
    waist = np.isin(pts.pair_seam, [model.seam_names.index(n) for n in ("waist_front", "waist_back")])
    xe[:, 1] += y - float(mid[waist, 1].mean())
    return xe


def test_the_waist_seams_make_one_ring_measured_at_the_shorter_sides():
    m = model_of(skirt((40, 36), (44, 32)))
    rings = seam_rings(m)
    assert [sorted(m.seam_names[s] for s in r.seams) for r in rings] == [["waist_back", "waist_front"]]
    r = rings[0]
    assert r.length == pytest.approx(float(sum(m.pts.seam_ls[s] for s in r.seams)))
    assert r.length == pytest.approx(0.40 + 0.32, abs=0.005)  # front 40 vs 44, back 36 vs 32: the shorter each
    assert sorted(r.sides) == pytest.approx([0.76, 0.76], abs=0.005)  # each side's own edge is 76 cm


def test_a_ring_smaller_than_the_body_everywhere_is_named_with_the_strain_it_forces(body):
    m = model_of(skirt((35, 35), (35, 35)))
    fits = [f for f in ring_fits(m, sewn_at(m, 0.9), body, SKIN) if f.lower is None]
    assert len(fits) == 1
    f = fits[0]
    assert f.y_min == pytest.approx(WAIST_Y, abs=0.006)  # it slides from the hips up to the waist
    assert f.girth_min == pytest.approx(girth(WAIST_Y), rel=2e-3)
    assert f.forced == pytest.approx(f.girth_min / f.ring.length - 1, rel=1e-9) and f.forced > 0.05
    w = ring_warnings(m, fits)
    assert len(w) == 1 and "'waist_front'" in w[0] and "'waist_back'" in w[0] and f"{f.forced * 100:.2f} %" in w[0]


def test_a_ring_that_fits_is_not_named(body):
    m = model_of(skirt((42, 42), (42, 42)))
    fits = ring_fits(m, sewn_at(m, WAIST_Y), body, SKIN)
    assert fits and max(f.forced for f in fits) < 0
    assert ring_warnings(m, fits) == []


def test_sides_split_differently_make_a_ring_too_small_though_each_side_fits(body):
    """s031's case: both sides' edges 80 cm (the waist is 76 cm), stitched front to front and back to
    back, split 40 / 40 and 44 / 36: the ring is 40 + 36 = 76 cm as sewn."""
    m = model_of(skirt((40, 40), (44, 36)))
    fits = [f for f in ring_fits(m, sewn_at(m, WAIST_Y), body, SKIN) if f.lower is None]
    assert fits[0].ring.length == pytest.approx(0.76, abs=0.005) and min(fits[0].ring.sides) > 0.79
    m2 = model_of(skirt((38, 38), (42, 34)))
    w = ring_warnings(m2, ring_fits(m2, sewn_at(m2, WAIST_Y), body, SKIN))
    assert len(w) == 1 and "split differently" in w[0]


def test_a_ring_not_yet_sewn_is_not_judged(body):
    m = model_of(skirt((35, 35), (35, 35)))
    assert ring_fits(m, np.asarray(m.emb_x0, np.float64), body, SKIN) == []
    assert ring_fits(m, sewn_at(m, WAIST_Y), None, SKIN) == []


def test_a_band_whose_two_rings_cannot_both_sit_at_the_waist_is_forced_more(body):
    """A 6 cm band of 77 cm between a bodice and a skirt: either ring alone fits the 75.9 cm waist,
    the band's two edges 6 cm apart cannot (the body widens 30 cm a metre each way: 1.1 cm of
    girth per 6 cm)."""
    m = model_of(skirt((38.5, 38.5), (38.5, 38.5), wb_height=6.0, bodice=True))
    fits = ring_fits(m, sewn_at(m, WAIST_Y), body, SKIN)
    rings = [f for f in fits if f.lower is None]
    bands = [f for f in fits if f.lower is not None and f.lower.seams]
    assert len(rings) == 2 and max(f.forced for f in rings) < 0.0
    assert len(bands) == 1 and bands[0].height == pytest.approx(0.06, abs=0.002)
    b = bands[0]
    # best: the band's edges 3 cm either side of the waist
    want = girth(WAIST_Y + 0.03) / b.ring.length - 1
    assert b.forced == pytest.approx(want, abs=0.004) and b.forced > 0.01
    w = ring_warnings(m, fits)
    assert len(w) == 1 and w[0].startswith("fit: the band between the closed seam rings")


def test_a_band_with_a_hem_is_named_past_its_tolerance_only(body):
    """The band over a skirt, its top edge free: a hem at the band's height from the waist seam."""
    tall = model_of(skirt((38, 38), (45, 45), wb_height=20.0))
    fits = ring_fits(tall, sewn_at(tall, WAIST_Y), body, SKIN)
    wb = {tall.pieces[p].name for p in (0, 1)}
    hems = [f for f in fits if f.lower is not None and not f.lower.seams
            and {tall.pieces[p].name for p in f.lower.pieces[0]} == wb]
    assert len(hems) == 1 and hems[0].height == pytest.approx(0.20, abs=0.01)
    assert hems[0].forced > HEM_TOL
    assert any("its hem" in w for w in ring_warnings(tall, fits))
    short = model_of(skirt((38.5, 38.5), (45, 45), wb_height=2.0))
    assert ring_warnings(short, ring_fits(short, sewn_at(short, WAIST_Y), body, SKIN)) == []


def test_the_metrics_carry_the_forced_error_and_the_warning(body):
    m = model_of(skirt((35, 35), (35, 35)))
    xe = sewn_at(m, WAIST_Y)
    N = m.H * m.W
    res = SimpleNamespace(x=m.x0.reshape(N, 3), xe=xe)
    out = M.compute_metrics(m, res, body, skin=SKIN)
    f = [f for f in ring_fits(m, xe, body, 0.0) if f.lower is None or f.lower.seams]  # the body's surface
    assert out["seam_length_fit_min"] == pytest.approx(max(g.forced for g in f))
    assert any(w.startswith("fit: the closed seam ring") for w in out["warnings"])
