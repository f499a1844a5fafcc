"""engine.limbfit: a sewn seam ring round a limb (a cuff round an arm) and the length error a limb too
big for it forces, as far along the limb as the garment lets the ring go."""

import math

import numpy as np
import pytest

from body_util import revolution_mesh, sewn
from engine.body import body_from_arrays
from engine.limbfit import LIMB_REACH_SLACK, limb_axis
from engine.model import build_model
from engine.pattern import load_pattern
from engine.seamrings import ring_fits, ring_warnings

SEGMENTS = 48
ARM_X = 0.4  # m: the arm's axis, parallel to the trunk's
ARM_R = 0.04  # m: its radius from y 1.0 m up
WRIST_R = 0.025  # m: its radius at y 0.8 m (the wrist: it tapers linearly from 1.0 m down)
SKIN = 0.001


def arm_radius(y):
    return np.where(np.asarray(y) >= 1.0, ARM_R, WRIST_R + (ARM_R - WRIST_R) * (np.asarray(y) - 0.8) / 0.2)


def girth(r: float) -> float:
    """The convex girth of a SEGMENTS-gon of radius r at the skin."""
    return 2 * SEGMENTS * r * math.sin(math.pi / SEGMENTS) + 2 * math.pi * SKIN


@pytest.fixture(scope="module")
def body():
    """A trunk (a column 12 cm in radius, y 0.3-1.5 m) and, apart from it at x 0.4 m, an arm (4 cm
    in radius, tapering below y 1.0 m to a 2.5 cm wrist at y 0.8 m)."""
    Vt, Ft = revolution_mesh(lambda y: np.full_like(y, 0.12), SEGMENTS)
    Va, Fa = revolution_mesh(arm_radius, SEGMENTS, 0.8, 1.5)
    V = np.vstack([Vt, Va + [ARM_X, 0.0, 0.0]])
    return body_from_arrays(V, np.vstack([Ft, Fa + len(Vt)]), name="arm", spacing=0.02, use_cache=False)


def _tube(name: str, width: float, height: float, y: float) -> tuple[list, list]:
    """Two rectangles width x height cm round the arm (front at z +7 cm, back at -7 cm turned to
    face it), sewn at both sides, bottom at y cm."""
    rect = [[-width / 2, 0], [width / 2, 0], [width / 2, height], [-width / 2, height]]
    pieces = [{"name": f"{name}_front", "outline": rect, "placement": {"translation": [ARM_X * 100, y, 7]}},
              {"name": f"{name}_back", "outline": rect,
               "placement": {"translation": [ARM_X * 100, y, -7], "rotation_deg": [0, 180, 0]}}]
    seams = [{"name": f"{name}_right", "a": {"piece": f"{name}_front", "from": 1, "to": 2, "dir": "+"},
              "b": {"piece": f"{name}_back", "from": 0, "to": 3, "dir": "-"}},
             {"name": f"{name}_left", "a": {"piece": f"{name}_front", "from": 0, "to": 3, "dir": "-"},
              "b": {"piece": f"{name}_back", "from": 1, "to": 2, "dir": "+"}}]
    return pieces, seams


def _join(lower: str, upper: str, name: str) -> list:
    """The seams sewing lower's top edge to upper's bottom edge, front to front and back to back."""
    return [{"name": f"{name}_{k}", "a": {"piece": f"{lower}_{k}", "from": 3, "to": 2, "dir": "-"},
             "b": {"piece": f"{upper}_{k}", "from": 0, "to": 1, "dir": "+"}} for k in ("front", "back")]


def sleeve(cuff: float, sleeve_w: float = 14.0, held: bool = True) -> dict:
    """A cuff tube (cuff cm wide each side, 4 cm tall, bottom at y 116 cm) sewn to a sleeve tube
    (sleeve_w each side, 10 cm tall) above it; held: the sleeve's top sewn to a yoke tube above
    (what an armhole seam does: it holds the sleeve, and the cuff, on the upper arm)."""
    p1, s1 = _tube("cuff", cuff, 4, 116)
    p2, s2 = _tube("sleeve", sleeve_w, 10, 120)
    pieces, seams = p1 + p2, s1 + s2 + _join("cuff", "sleeve", "cuff")
    if held:
        p3, s3 = _tube("yoke", sleeve_w, 4, 130)
        pieces, seams = pieces + p3, seams + s3 + _join("sleeve", "yoke", "armhole")
    return {"units": "cm", "cell_size": 2.0, "pieces": pieces, "seams": seams}


def cuff_fits(p: dict, body) -> list:
    m = build_model(load_pattern(p))
    names = [m.seam_names.index(f"cuff_{k}") for k in ("front", "back")]
    return m, [f for f in ring_fits(m, sewn(m), body, SKIN) if sorted(f.ring.seams) == sorted(names)]


def test_a_cuff_smaller_than_the_arm_it_is_held_on_is_named_with_the_strain_it_forces(body):
    m, fits = cuff_fits(sleeve(10.0), body)  # 20 cm round on a 25.2 cm arm, held 10 cm above the wrist's taper
    assert len(fits) == 1
    f = fits[0]
    assert f.limb == "arm" and f.ring.length == pytest.approx(0.20, abs=0.005)
    assert f.girth_min == pytest.approx(girth(ARM_R), rel=5e-3)
    assert f.forced == pytest.approx(f.girth_min / f.ring.length - 1, rel=1e-9) and f.forced > 0.2
    # the taut 10 cm sleeve holds it: LIMB_REACH_SLACK of that further down the arm, its length and that up
    assert f.reach == pytest.approx((-0.10 * (2 + LIMB_REACH_SLACK), 0.10 * LIMB_REACH_SLACK), abs=0.003)
    w = [x for x in ring_warnings(m, fits) if "round an arm" in x]
    assert len(w) == 1 and w[0].startswith("fit: ") and f"{f.forced * 100:.2f} %" in w[0]
    assert "'cuff_front'" in w[0] and "too small for this body" in w[0]


def test_a_cuff_nothing_holds_slides_down_to_where_the_arm_fits_it(body):
    _, fits = cuff_fits(sleeve(10.0, held=False), body)  # the wrist is 16.0 cm round: the cuff fits there
    assert len(fits) == 1 and fits[0].forced < 0
    assert fits[0].girth_min < girth(ARM_R) - 0.03


def test_a_cuff_larger_than_the_arm_is_not_named(body):
    m, fits = cuff_fits(sleeve(14.0), body)
    assert len(fits) == 1 and fits[0].forced < 0
    assert ring_warnings(m, fits) == []


def test_the_limbs_axis_is_the_least_round_cut_through_the_ring():
    """A ring tilted 15 degrees on a vertical cylinder: the axis found is the cylinder's, its cut
    the cylinder's girth (a tilted cut is 1.7 % longer)."""
    V, F = revolution_mesh(lambda y: np.full_like(y, ARM_R), SEGMENTS, 0.8, 1.5)
    a = np.linspace(0, 2 * math.pi, 40, endpoint=False)
    t = math.radians(15)
    P = np.column_stack([0.05 * np.cos(a), 1.2 + 0.05 * np.cos(a) * math.tan(t), 0.05 * np.sin(a)])
    sl = limb_axis(V, F, P, np.array([0.0, 2.0, 0.0]))
    assert sl is not None and sl.frame[1] @ [0, -1, 0] > math.cos(math.radians(3))  # away from the origin: down
    cut = sl.at(float(P.mean(axis=0) @ sl.frame[1]), (P.mean(axis=0) @ sl.frame.T)[[0, 2]])
    assert cut[0] == pytest.approx(girth(ARM_R) - 2 * math.pi * SKIN, rel=2e-3)
