"""Seams the body holds open (engine.heldopen): which pairs count, the sentence, and a tube too tight
for its limb named at the end of a run."""

from __future__ import annotations

import numpy as np
import pytest

from engine.heldopen import HELD_OPEN_GAP, held_open_seams, held_open_warnings
from pattern_util import tube_pattern


def test_only_wide_open_pairs_pressed_on_the_body_count():
    gap = np.array([0.05, 0.05, 0.05, 0.005, 0.03, 0.08])
    pull = np.array([1.0, 0.4, 1.0, 1.0, 0.25, 1.0])
    on_body = np.array([True, True, False, True, True, True])
    open_ = np.array([True, True, True, True, True, False])
    seam = np.array([0, 0, 0, 0, 1, 2])
    # seam 0: pairs 0 and 1 held (the widest pull 1.0), pair 2 off the body, pair 3 within
    # HELD_OPEN_GAP; seam 2's pair is welded
    count, widest, most = held_open_seams(gap, pull, on_body, open_, seam, 4)
    assert count.tolist() == [2, 1, 0, 0] and widest.tolist() == [0.05, 0.03, 0.0, 0.0]
    assert most.tolist() == [1.0, 0.25, 0.0, 0.0]
    assert HELD_OPEN_GAP == 0.01
    count, _, _ = held_open_seams(gap, pull, on_body, open_, seam, 4, min_gap=0.04)
    assert count.tolist() == [2, 0, 0, 0]


def test_the_sentence_says_whether_the_pull_reached_its_strain_cap():
    w = held_open_warnings(["cuff", "side", "hem"], np.array([3, 0, 1]), np.array([0.0834, 0.0, 0.012]),
                           np.array([1.0, 0.0, 0.17]), 0.1)
    assert len(w) == 2
    assert w[0].startswith("seam 'cuff' is held open by the body: 3 pairs up to 83 mm apart pull at their "
                           "strain cap (10 %)")
    assert "too tight for this body" in w[0]
    assert w[1].startswith("seam 'hem' is held open by the body: 1 pair up to 12 mm apart pressed on it pull "
                           "at 17 % of their strain cap") and "too tight" not in w[1]


@pytest.fixture(scope="module")
def leg(tmp_path_factory):
    """A vertical cylinder (a limb), radius 6 cm, axis along y (as tests/test_route.py's)."""
    import trimesh
    from engine.body import body_from_arrays
    c = trimesh.creation.cylinder(radius=0.06, height=0.5, sections=64)
    c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SEAMSIM_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        return body_from_arrays(c.vertices, c.faces, name="leg")


def test_a_tube_too_tight_for_its_limb_is_named_at_the_end_of_the_run(leg):
    # 2 x 16 cm = 32 cm of fabric (35.2 cm at the 10 % strain cap) round a leg 37.7 cm round (40.2 cm
    # at the 4 mm skin offset): both
    # seams stay 3-4 cm open pressed on the leg (sewing ends "not closing" with the routed pulls
    # below their strain cap) and the run's warnings name them
    from engine.model import build_model
    from engine.options import SimOptions
    from engine.pattern import load_pattern
    from engine.simulate import simulate
    model = build_model(load_pattern(tube_pattern(-8.0, 8.0)))  # 2 x 16 cm
    r = simulate(model, leg, SimOptions(sew_time_max=2.0, drape_time_max=0.05, drape_time_min=0.0))
    held = r.held_open
    assert not r.warnings  # (those are the run's inputs: pieces pushed out of the body)
    assert r.seam_gap_max > 0.03
    assert len(held) == 2 and "seam 'left'" in held[0] and "seam 'right'" in held[1]
    assert r.sew_end == "not closing" and all("of their strain cap" in w for w in held)
    from engine.metrics import compute_metrics
    assert compute_metrics(model, r, leg)["warnings"][-2:] == held
