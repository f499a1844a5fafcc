"""engine.crotchfit: a trouser's crotch (centre front and back seams below a waistband ring) against
the body's length from front to back under it."""

import math

import numpy as np
import pytest

from body_util import revolution_mesh, sewn
from engine.body import body_from_arrays
from engine.model import build_model
from engine.pattern import load_pattern
from engine.seamrings import ring_fits, ring_warnings

SEGMENTS = 48  # a multiple of 4: the section by the plane x = 0 passes through vertices (z = +-r)
WAIST_Y = 1.0
BOTTOM_Y = 0.8  # the body's flat bottom: its 'crotch'


def radius(y):
    """12 cm at the waist (y 1.0 m), wider by 30 cm per metre above and below (rounded over 2 cm)."""
    d = np.asarray(y, float) - WAIST_Y
    return 0.12 + 0.3 * (np.sqrt(d * d + 0.02 ** 2) - 0.02)


@pytest.fixture(scope="module")
def body():
    V, F = revolution_mesh(radius, SEGMENTS, BOTTOM_Y, 1.5)
    return body_from_arrays(V, F, name="trunk", spacing=0.02, use_cache=False)


def _rect(w: float, h: float) -> list:
    return [[0, 0], [w, 0], [w, h], [0, h]]


def trousers(rise: float) -> dict:
    """A waistband (front and back, 40 cm each, 4 cm tall, sewn at its sides; its bottom edge in two
    halves) sewn to four 20 cm wide, `rise` cm tall panels hanging from it, front at z +20 cm and
    back at -20 cm: their centre edges sewn (centre front, centre back), their bottom edges front to
    back (two 'inseams': all four meet at the crotch point), their outer edges front to back."""
    top = WAIST_Y * 100
    band = [[-20, 0], [0, 0], [20, 0], [20, 4], [-20, 4]]
    pieces = [{"name": "wb_front", "outline": band, "placement": {"translation": [0, top, 20]}},
              {"name": "wb_back", "outline": band, "placement": {"translation": [0, top, -20], "rotation_deg": [0, 180, 0]}}]
    for k, z, rot in (("front", 20, 0), ("back", -20, 180)):
        for side, x in (("r", -20), ("l", 0)):  # world x -20..0 (r) and 0..20 (l); the back is turned
            pieces.append({"name": f"{k}_{side}", "outline": _rect(20, rise),
                           "placement": {"translation": [x + (20 if rot else 0), top - rise, z],
                                         "rotation_deg": [0, rot, 0]}})

    def e(piece: str, a: int, b: int, d: str = "+") -> dict:
        return {"piece": piece, "from": a, "to": b, "dir": d}
    left, right, bottom, top_edge = (0, 3, "-"), (1, 2, "+"), (0, 1, "+"), (3, 2, "-")  # a panel's edges, local
    seams = [{"name": "wb_side_r", "a": e("wb_front", 0, 4, "-"), "b": e("wb_back", 2, 3)},
             {"name": "wb_side_l", "a": e("wb_front", 2, 3), "b": e("wb_back", 0, 4, "-")},
             {"name": "waist_front_r", "a": e("wb_front", 0, 1), "b": e("front_r", *top_edge)},
             {"name": "waist_front_l", "a": e("wb_front", 1, 2), "b": e("front_l", *top_edge)},
             {"name": "waist_back_r", "a": e("wb_back", 1, 2), "b": e("back_r", *top_edge)},
             {"name": "waist_back_l", "a": e("wb_back", 0, 1), "b": e("back_l", *top_edge)},
             {"name": "centre_front", "a": e("front_r", *right), "b": e("front_l", *left)},
             {"name": "centre_back", "a": e("back_r", *left), "b": e("back_l", *right)},
             {"name": "inseam_r", "a": e("front_r", *bottom), "b": e("back_r", 1, 0, "-")},
             {"name": "inseam_l", "a": e("front_l", *bottom), "b": e("back_l", 1, 0, "-")},
             {"name": "outseam_r", "a": e("front_r", *left), "b": e("back_r", *right)},
             {"name": "outseam_l", "a": e("front_l", *right), "b": e("back_l", *left)}]
    return {"units": "cm", "cell_size": 2.0, "pieces": pieces, "seams": seams}


def under_expected(y_top: float) -> float:
    """The body's convex section by x = 0 below y_top less its top chord: down its straight hull
    sides to the flat bottom and across it."""
    r0, r1 = float(radius(BOTTOM_Y)), float(radius(y_top))
    return 2 * math.hypot(y_top - BOTTOM_Y, r0 - r1) + 2 * r0


def crotches(rise: float, body):
    """The model and its crotch fits through the centre seams (the toy's inseams, its panels' whole
    bottom edges, also join the outseams' ends into a path from side to side: it fits)."""
    m = build_model(load_pattern(trousers(rise)))
    centre = {m.seam_names.index("centre_front"), m.seam_names.index("centre_back")}
    return m, [f for f in ring_fits(m, sewn(m), body, 0.0) if f.limb == "crotch" and set(f.ring.seams) == centre]


def test_a_crotch_shorter_than_the_body_under_it_is_named_with_the_strain_it_forces(body):
    m, fits = crotches(25.0, body)
    assert len(fits) == 1
    f = fits[0]
    assert sorted(m.seam_names[s] for s in f.ring.seams) == ["centre_back", "centre_front"]
    assert f.ring.length == pytest.approx(0.50, abs=0.005)
    assert f.girth_min == pytest.approx(under_expected(WAIST_Y), rel=0.01)
    assert f.forced == pytest.approx(f.girth_min / f.ring.length - 1, rel=1e-9) and f.forced > 0.4
    assert f.reach[1] == 0.0  # the ring cannot slide down: the body widens below the waist
    w = ring_warnings(m, ring_fits(m, sewn(m), body, 0.0))
    assert len(w) == 1 and w[0].startswith("fit: the crotch 'centre_") and f"{f.forced * 100:.2f} %" in w[0]


def test_a_crotch_longer_than_the_body_under_it_is_not_named(body):
    m, fits = crotches(45.0, body)
    assert len(fits) == 1 and fits[0].forced < 0
    assert ring_warnings(m, ring_fits(m, sewn(m), body, 0.0)) == []
