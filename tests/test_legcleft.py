"""The cleft between a body's thighs (engine.legcleft): where it is, which open pairs lie in it, the
sentence, and the corpus judge naming it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from engine.legcleft import Cleft, cleft_seams, cleft_warnings, in_cleft, leg_cleft


def _body(gap: float) -> trimesh.Trimesh:
    """A trunk (a box, y 0.5-1.0 m) on two vertical legs (cylinders of radius 6 cm, y 0-0.5 m) whose
    inner sides are `gap` apart: the levels below y 0.5 cut the two legs, those above the trunk."""
    parts = [trimesh.creation.box(extents=(0.4, 0.5, 0.3), transform=trimesh.transformations.translation_matrix((0, 0.75, 0)))]
    for s in (-1.0, 1.0):
        c = trimesh.creation.cylinder(radius=0.06, height=0.5, sections=64)
        c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
        c.apply_translation((s * (0.06 + gap / 2), 0.25, 0.0))
        parts.append(c)
    return trimesh.util.concatenate(parts)


def test_legs_closer_than_two_skins_and_a_contact_radius_make_a_cleft_from_the_crotch_down():
    b = _body(0.006)
    c = leg_cleft(b.vertices, b.faces, skin=0.004, radius=0.0085)
    assert c is not None and c.need == pytest.approx(0.0165)
    assert c.y_hi == pytest.approx(0.5, abs=0.006)  # the crotch: the lowest level of the trunk
    assert all(g == pytest.approx(0.006, abs=5e-4) for _, g in c.gaps)
    assert c.y_lo < 0.3  # parallel legs: the cleft runs down to the scan's end (the knees)
    assert abs(c.x) < 1e-3 and c.z_lo == pytest.approx(-0.06, abs=2e-3) and c.z_hi == pytest.approx(0.06, abs=2e-3)
    # legs 2 cm apart: two layers of fabric fit between them
    b = _body(0.02)
    assert leg_cleft(b.vertices, b.faces, skin=0.004, radius=0.0085) is None


def test_the_mean_body_s_thighs_touch_over_the_six_cm_below_its_crotch():
    c = leg_cleft(*_mean_all(), skin=0.004, radius=0.0085)
    assert c is not None
    assert 0.77 <= c.y_hi <= 0.79 and 0.70 <= c.y_lo <= 0.73
    assert min(g for _, g in c.gaps) < 0.008 < 0.0165 < max(g for _, g in c.gaps) + 0.001


def _mean_all():
    from pathlib import Path
    p = Path(__file__).parent / "data" / "bodies" / "garmentcode_mean_all.obj"
    m = trimesh.load(p, process=False)
    return m.vertices, m.faces


CLEFT = Cleft(y_lo=0.72, y_hi=0.78, x=0.0, z_lo=-0.1, z_hi=0.09, need=0.0165, gaps=[(0.775, 0.009), (0.72, 0.016)])


def test_open_pairs_with_both_sides_between_the_thighs_are_counted_per_seam():
    mid = np.array([[0.0, 0.75, 0.0], [0.02, 0.70, 0.05], [0.15, 0.75, 0.0], [0.0, 0.60, 0.0],
                    [0.0, 0.76, 0.3], [0.0, 0.75, 0.0], [0.0, 0.75, 0.0], [0.0, 0.75, 0.0]])
    assert in_cleft(mid, CLEFT).tolist() == [True, True, False, False, False, True, True, True]
    half = np.array([0.025, 0.015, 0.025, 0.025, 0.025, 0.0025, 0.03, 0.0])[:, None] * np.array([1.0, 0.0, 0.0])
    xa, xb = mid - half, mid + half
    xa[7], xb[7] = [0.0, 0.75, 0.2], [0.0, 0.75, -0.2]  # a front and a back panel 40 cm apart: the middle only
    open_ = np.array([True, True, True, True, True, True, False, True])
    seam = np.array([0, 0, 1, 1, 1, 2, 2, 3])
    # seam 0: both pairs in the strip (sides 5 and 3 cm apart); seam 1: beside a thigh, below the cleft,
    # in front of the body; seam 2: one within HELD_OPEN_GAP, one welded; seam 3: its sides out of the strip
    count, widest = cleft_seams(xa, xb, open_, seam, 4, CLEFT)
    assert count.tolist() == [2, 0, 0, 0] and widest == pytest.approx([0.05, 0.0, 0.0, 0.0])


def test_the_sentence_names_the_seam_the_zone_and_the_room_two_layers_take():
    w = cleft_warnings(["crotch", "side"], np.array([3, 0]), np.array([0.058, 0.0]), CLEFT, 0.004, 0.0085)
    assert len(w) == 1 and w[0].startswith("legs: seam 'crotch' is held open between the thighs: 3 pairs up to 58 mm")
    assert "9-16 mm apart (y 0.72-0.78 m" in w[0] and "16.5 mm two layers of fabric take" in w[0]


def test_the_judge_names_seams_held_open_between_the_thighs():
    from bench.realpatterns import judge
    m = dict(converged=False, stop_reason="CPU-time cap of 60 s reached", seam_gap_max_mm=58.0,
             seam_length_error_max=0.004, penetrating_particles=0, self_crossings=0, backoffs=0,
             warnings=["legs: seam 'crotch' is held open between the thighs"])
    assert judge(m) == ("capped", "CPU-time cap of 60 s reached; 1 seam(s) held open between the body's touching "
                                  "thighs (the pose: its legs must be apart)")
    assert judge({**m, "seam_gap_max_mm": 0.5})[1] == "CPU-time cap of 60 s reached"
    done = {**m, "converged": True, "stop_reason": "equilibrium"}
    assert judge(done)[1] == ("equilibrium; misses seam_gap_max_mm 58 > 1, 1 seam(s) held open between the body's "
                              "touching thighs (the pose: its legs must be apart)")
