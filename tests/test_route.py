"""Seam pulls routed around the body (engine.route): which pairs get a waypoint, and where."""

from __future__ import annotations

import numpy as np
import pytest

from engine.body import body_from_arrays
from engine.route import ROUTE_CLEAR, update_routes


@pytest.fixture(scope="module")
def leg(tmp_path_factory):
    """A vertical cylinder (a limb), radius 6 cm, axis along y through the origin. Its distance field
    is cached in a private folder, set only while it is built (never left for the tests after)."""
    import trimesh

    c = trimesh.creation.cylinder(radius=0.06, height=0.5, sections=64)
    c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SEAMSIM_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        return body_from_arrays(c.vertices, c.faces, name="leg")


def _route(body, xe, welded=None, seam=None):
    P = len(xe) // 2
    a, b = np.arange(P), np.arange(P, 2 * P)
    route, routed = np.zeros((P, 3)), np.zeros(P, np.uint8)
    n = update_routes(body, xe, a, b, np.zeros(P, np.int64) if seam is None else seam, 1,
                      np.zeros(P, np.uint8) if welded is None else welded, 0.004, route, routed)
    return n, route, routed


def test_line_through_the_limb_gets_a_waypoint_beside_it(leg):
    # front side at z = +8 cm, back side at z = -8 cm, 1 cm left of the axis: the line crosses the leg
    xe = np.array([[-0.01, 0.0, 0.08], [-0.01, 0.0, -0.08]])
    n, route, routed = _route(leg, xe)
    assert n == 1 and routed[0] == 1
    phi, _ = leg.sample(route)
    assert 0.004 + ROUTE_CLEAR <= phi[0] < 0.004 + ROUTE_CLEAR + 0.02  # beside the skin, not inside
    assert route[0, 0] < -0.06  # round the near side (the line passes left of the axis)
    assert abs(route[0, 2]) < 0.01 and abs(route[0, 1]) < 0.01  # square to the line, at its deepest point


def test_clear_lines_near_pairs_and_welded_pairs_are_pulled_straight(leg):
    xe = np.array([[-0.10, 0.0, 0.08], [-0.01, 0.0, 0.07], [-0.01, 0.1, 0.08],  # a side
                   [-0.10, 0.0, -0.08], [-0.01, 0.0, 0.075], [-0.01, 0.1, -0.08]])
    n, _, routed = _route(leg, xe, welded=np.array([0, 0, 1], np.uint8))
    # 0: the line runs beside the leg; 1: 5 mm apart; 2: welded
    assert n == 0 and not routed.any()


def test_weak_pairs_follow_their_seams_way_round(leg):
    # three pairs of one seam; the middle one's line runs exactly through the axis (no way round of
    # its own): it goes the way its seam's other pairs go
    xe = np.array([[-0.02, 0.0, 0.08], [0.0, 0.02, 0.08], [-0.02, 0.04, 0.08],
                   [-0.02, 0.0, -0.08], [0.0, 0.02, -0.08], [-0.02, 0.04, -0.08]])
    n, route, routed = _route(leg, xe)
    assert n == 3 and (route[:, 0] < -0.05).all()
