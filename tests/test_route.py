"""Seam pulls routed around the body (engine.route): which pairs get a waypoint, and where."""

from __future__ import annotations

import numpy as np
import pytest

from engine.body import body_from_arrays
from engine.route import ROUTE_CLEAR, update_routes
from pattern_util import tube_pattern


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


def _tube_routes(leg, pattern: dict, sided: bool):
    from engine.model import build_model
    from engine.pattern import load_pattern
    from engine.route import fabric_probes, fabric_sides, seam_partners
    model = build_model(load_pattern(pattern))
    pts, x, xe = model.pts, model.x0.reshape(-1, 3), model.emb_x0
    P = len(pts.pair_a)
    one_piece = np.array([a == b for a, b in model.seam_pieces])
    fabric = (fabric_sides(x, xe, fabric_probes(model), pts.pair_a, pts.pair_b, pts.pair_seam, seam_partners(model),
                           one_piece) if sided else None)
    route, routed = np.zeros((P, 3)), np.zeros(P, np.uint8)
    update_routes(leg, xe, pts.pair_a, pts.pair_b, pts.pair_seam, len(model.seam_names), np.zeros(P, np.uint8),
                  0.004, route, routed, fabric)
    return model, route, routed


def test_fabric_probes_lie_two_cells_into_their_own_piece():
    from engine.model import build_model
    from engine.pattern import load_pattern
    from engine.route import PROBE_CELLS, fabric_probes
    model = build_model(load_pattern(tube_pattern(1, 20)))
    probe = fabric_probes(model)
    pts = model.pts
    assert (probe >= 0).all()
    assert (model.piece_id.reshape(-1)[probe] == pts.piece).all()
    uv = model.uv.reshape(-1, 2)[probe]
    # the edge x = 1 cm: its probes lie PROBE_CELLS cells in (x = 3 cm; diagonally in at the corners)
    left, right = pts.seam == 0, pts.seam == 1
    inward = np.concatenate([uv[left, 0] - 0.01, 0.20 - uv[right, 0]])
    assert (inward >= 0.01 - 1e-9).all() and (inward <= PROBE_CELLS * 0.01 + 1e-9).all()
    assert np.median(inward) == pytest.approx(PROBE_CELLS * 0.01)


def test_a_tube_closes_round_the_far_side_of_the_limb_away_from_its_fabric(leg):
    # the tube's panels reach from x = 1 cm to x = 20 cm: the left seam's lines run through the leg
    # 1 cm right of its axis. Round the right (+x) is the shorter way out, but the panels join there
    # (the right seam): the left seam must close round the left (-x), every pair of it, or the tube
    # would not go round the leg
    model, route, routed = _tube_routes(leg, tube_pattern(1, 20), sided=True)
    left = model.pts.pair_seam == 0
    assert routed[left].all() and not routed[~left].any()
    assert (route[left, 0] < -0.06).all()
    phi, _ = leg.sample(route[left])
    assert (phi >= 0.004 + ROUTE_CLEAR).all()
    # without the fabric's side each pair takes the shorter way round, through the fabric
    _, route0, routed0 = _tube_routes(leg, tube_pattern(1, 20), sided=False)
    assert routed0[left].all() and (route0[left, 0] > 0.06).all()


def test_a_narrow_tube_closes_each_seam_on_its_own_side(leg):
    # panels from x = -4 to +4 cm: both seams' lines run through the leg; each goes round on the
    # outside of its own edge (left seam at -x, right seam at +x), none through the other panel
    model, route, routed = _tube_routes(leg, tube_pattern(-4, 4), sided=True)
    seam = model.pts.pair_seam
    assert routed.all()
    assert (route[seam == 0, 0] < -0.06).all() and (route[seam == 1, 0] > 0.06).all()


def test_seam_partners_join_the_same_pieces_elsewhere_not_in_continuation():
    from engine.model import build_model
    from engine.pattern import load_pattern
    from engine.route import seam_partners
    tube = tube_pattern(1, 20)
    assert seam_partners(build_model(load_pattern(tube))).tolist() == [[False, True], [True, False]]
    # the left edge sewn as two stitches (y -5..0 and 0..5), plus the right seam: the two halves
    # continue each other (not partners), each has the right seam as its partner
    tube["pieces"][0]["outline"] = tube["pieces"][1]["outline"] = [[1, -5], [20, -5], [20, 5], [1, 5], [1, 0]]
    tube["seams"] = [{"a": {"piece": "front", "from": 3, "to": 4, "dir": "+"}, "b": {"piece": "back", "from": 3, "to": 4, "dir": "+"}},
                     {"a": {"piece": "front", "from": 4, "to": 0, "dir": "+"}, "b": {"piece": "back", "from": 4, "to": 0, "dir": "+"}},
                     {"a": {"piece": "front", "from": 1, "to": 2, "dir": "+"}, "b": {"piece": "back", "from": 1, "to": 2, "dir": "+"}}]
    assert seam_partners(build_model(load_pattern(tube))).tolist() == [[False, False, True], [False, False, True],
                                                                      [True, True, False]]
    # the same with 2 cm unsewn between the halves (a dart's legs, a vent): their ends no longer
    # touch, but they lie along each other's line, not across the pieces: still not partners
    tube["pieces"][0]["outline"] = tube["pieces"][1]["outline"] = [[1, -5], [20, -5], [20, 5], [1, 5], [1, 1], [1, -1]]
    tube["seams"][1] = {"a": {"piece": "front", "from": 5, "to": 0, "dir": "+"},
                        "b": {"piece": "back", "from": 5, "to": 0, "dir": "+"}}
    assert seam_partners(build_model(load_pattern(tube))).tolist() == [[False, False, True], [False, False, True],
                                                                      [True, True, False]]


def test_a_one_piece_tube_closes_away_from_its_own_fabric(leg):
    # one panel curled 0.6 of the way round the leg (radius 8 cm, its middle in front), its two
    # side edges sewn to each other behind the leg: no partner seam, the piece itself joins the two
    # sides; its probes find the fabric in front (+z) and the seam closes round the back
    half = 0.6 * np.pi * 8.0
    outline = [[-half, -5], [half, -5], [half, 5], [-half, 5]]
    pattern = {"units": "cm", "cell_size": 1.0,
               "pieces": [{"name": "wrap", "outline": outline,
                           "placement": {"translation": [0, 0, 8], "wrap": {"radius": 8.0, "axis": "v", "at": 0.0}}}],
               "seams": [{"a": {"piece": "wrap", "from": 0, "to": 3, "dir": "-"},
                          "b": {"piece": "wrap", "from": 1, "to": 2, "dir": "+"}}]}
    model, route, routed = _tube_routes(leg, pattern, sided=True)
    from engine.route import fabric_probes, fabric_sides, seam_partners
    pts = model.pts
    f = fabric_sides(model.x0.reshape(-1, 3), model.emb_x0, fabric_probes(model), pts.pair_a, pts.pair_b,
                     pts.pair_seam, seam_partners(model), np.array([True]))
    assert (f[:, 2] > 0.5).all()  # towards the piece's middle, in front
    assert routed.all() and (route[:, 2] < -0.06).all()


def test_the_side_rule_is_opt_in_square_and_keep_are_on(leg):
    # SimOptions.route_side: off by default (each pair's shortest way round, as before); on, the
    # integrator routes with the seams' partners and fabric probes
    from engine.integrator import Integrator
    from engine.model import build_model
    from engine.options import SimOptions
    from engine.pattern import load_pattern
    model = build_model(load_pattern(tube_pattern(1, 20)))
    assert Integrator(model, leg, SimOptions()).sides is None
    sides = Integrator(model, leg, SimOptions(route_side=True)).sides
    assert sides is not None and sides[2].tolist() == [[False, True], [True, False]]
    # SimOptions.route_square and route_keep: on by default; the integrator keeps each pair's
    # neighbours (square) and its last way round (keep, none yet); off, neither
    assert Integrator(model, leg, SimOptions(route_square=False)).nbrs is None
    prev, nxt = Integrator(model, leg, SimOptions()).nbrs
    assert len(prev) == len(model.pts.pair_a) and (model.pts.pair_seam[prev] == model.pts.pair_seam).all()
    assert Integrator(model, leg, SimOptions(route_keep=False)).way is None
    way = Integrator(model, leg, SimOptions()).way
    assert way.shape == (len(model.pts.pair_a), 3) and not way.any()
    assert Integrator(model, None, SimOptions()).way is None  # no body, no routes


def test_a_routed_pair_keeps_its_way_round(leg):
    # the line runs 1 cm right of the leg's axis: its shortest way round is to the right (+x). A pair
    # that last went round the left (way -x) keeps going left; one that went up the leg's axis (no
    # way square to this line) or none takes the shortest. The ways taken are stored for the next chunk
    xe = np.array([[0.01, 0.0, 0.08], [0.01, 0.0, -0.08]])
    a, b, seam = np.array([0]), np.array([1]), np.zeros(1, np.int64)
    for last, left in (([-1.0, 0.0, 0.0], True), ([0.0, 1.0, 0.0], False), ([0.0, 0.0, 0.0], False),
                       ([-0.7, 0.0, 0.7], True)):  # the last: 45 deg off this line's square, still left
        route, routed, way = np.zeros((1, 3)), np.zeros(1, np.uint8), np.array([last])
        assert update_routes(leg, xe, a, b, seam, 1, np.zeros(1, np.uint8), 0.004, route, routed, way=way) == 1
        assert (route[0, 0] < -0.06) if left else (route[0, 0] > 0.06)
        assert np.isclose(np.linalg.norm(way[0]), 1.0) and abs(way[0, 2]) < 1e-9  # unit, square to the line
        assert (way[0, 0] < -0.7) if left else (way[0, 0] > 0.7)  # the way it went (or 45 deg off it)
    # without `way`: the shortest, as before
    route, routed = np.zeros((1, 3)), np.zeros(1, np.uint8)
    update_routes(leg, xe, a, b, seam, 1, np.zeros(1, np.uint8), 0.004, route, routed)
    assert route[0, 0] > 0.06
    # pairs not routed now (line clear of the leg, near, welded) forget their way
    clear = np.array([[0.2, 0.0, 0.08], [0.2, 0.0, -0.08]])
    for x, welded in ((clear, 0), (xe, 1), (np.array([[0.01, 0.0, 0.005], [0.01, 0.0, -0.005]]), 0)):
        way = np.array([[-1.0, 0.0, 0.0]])
        assert update_routes(leg, x, a, b, seam, 1, np.array([welded], np.uint8), 0.004, np.zeros((1, 3)),
                             np.zeros(1, np.uint8), way=way) == 0
        assert not way.any()
    # mixed: the pair through the leg keeps its way, the clear one beside it forgets
    two = np.array([xe[0], clear[0], xe[1], clear[1]])
    way = np.array([[-1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    route, routed = np.zeros((2, 3)), np.zeros(2, np.uint8)
    assert update_routes(leg, two, np.array([0, 1]), np.array([2, 3]), np.zeros(2, np.int64), 1,
                         np.zeros(2, np.uint8), 0.004, route, routed, way=way) == 1
    assert routed.tolist() == [1, 0] and way[0, 0] < -0.7 and not way[1].any()


@pytest.fixture(scope="module")
def ball(tmp_path_factory):
    """A sphere of radius 6 cm at the origin (a shoulder's round top), its field cached privately."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4, radius=0.06)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SEAMSIM_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        return body_from_arrays(s.vertices, s.faces, name="ball")


def test_routes_go_round_square_to_their_seam(ball):
    # a seam running along x, 3 cm off the ball's centre; its pair's line (front z = +8 cm to back
    # z = -8 cm) crosses the ball. Its shortest way out is along +x (3 cm to the surface against
    # 5.2 cm up or down): that slides the seam along its own line, off the ball
    from engine.route import pair_neighbours, seam_tangents
    xe = np.array([[0.02, 0.0, 0.08], [0.03, 0.0, 0.08], [0.04, 0.0, 0.08],
                   [0.02, 0.0, -0.08], [0.03, 0.0, -0.08], [0.04, 0.0, -0.08]])
    a, b, seam = np.arange(3), np.arange(3, 6), np.zeros(3, np.int64)
    prev, nxt = pair_neighbours(seam, np.array([2, 1, 0]))  # the order runs against the index
    assert prev.tolist() == [1, 2, 2] and nxt.tolist() == [0, 0, 1]
    tangent = seam_tangents(xe, a, b, prev, nxt)
    assert np.allclose(tangent, [[-0.01, 0, 0], [-0.02, 0, 0], [-0.01, 0, 0]])
    for tg in (None, tangent):
        route, routed = np.zeros((3, 3)), np.zeros(3, np.uint8)
        n = update_routes(ball, xe, a, b, seam, 1, np.zeros(3, np.uint8), 0.004, route, routed, tangent=tg)
        assert n == 3
        if tg is None:
            assert (route[:, 0] > 0.06).all()  # out along the seam
        else:  # over the top (or under): square to the seam, where the pairs are
            assert (np.abs(route[:, 1]) > 0.05).all() and np.allclose(route[:, 0], xe[:3, 0], atol=1e-9)
            assert (route[:, 1] > 0).all() or (route[:, 1] < 0).all()
    # pairs nearer than SQUARE_GAP keep the shortest way (along +x here), tangent or not
    from engine.route import SQUARE_GAP
    near = xe * np.array([1.0, 1.0, 0.5 * (SQUARE_GAP - 1e-3) / 0.08])
    route, routed = np.zeros((3, 3)), np.zeros(3, np.uint8)
    assert update_routes(ball, near, a, b, seam, 1, np.zeros(3, np.uint8), 0.004, route, routed, tangent=tangent) == 3
    assert (route[:, 0] > 0.06).all()


class _Legs:
    """A distance field (sample only) of two short vertical legs, radius 6 cm, y 0.4-0.5 m, their inner
    sides 6 mm apart at x = 0, under a trunk (a box, y 0.5-1.0 m): a crotch with touching thighs."""

    def sample(self, p: np.ndarray):
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        legs = [np.maximum(np.hypot(x - s * 0.063, z) - 0.06, np.maximum(0.4 - y, y - 0.5)) for s in (-1, 1)]
        trunk = np.maximum.reduce([np.abs(x) - 0.2, np.abs(z) - 0.15, 0.5 - y, y - 1.0])
        return np.minimum.reduce([*legs, trunk]), None


def test_an_inseam_pair_between_touching_thighs_goes_down_the_cleft_not_round_a_leg():
    # a vertical seam (an inseam's top) whose pairs' lines run front to back at x = 0 just below the
    # crotch, through the 6 mm between the thighs. Square to the seam is sideways: round a leg (out
    # 16 cm); in the cleft (engine.legcleft) the shortest way, down under the legs (out 12 cm)
    from engine.legcleft import Cleft
    from engine.route import pair_neighbours, seam_tangents
    ys = np.array([0.47, 0.475, 0.48])
    xe = np.concatenate([np.stack([np.zeros(3), ys, np.full(3, 0.2)], 1), np.stack([np.zeros(3), ys, np.full(3, -0.2)], 1)])
    a, b, seam = np.arange(3), np.arange(3, 6), np.zeros(3, np.int64)
    tangent = seam_tangents(xe, a, b, *pair_neighbours(seam, np.arange(3)))
    cleft = Cleft(y_lo=0.4, y_hi=0.5, x=0.0, z_lo=-0.06, z_hi=0.06, need=0.0165, gaps=[(0.495, 0.006), (0.4, 0.006)])
    out = {}
    for c in (None, cleft):
        route, routed = np.zeros((3, 3)), np.zeros(3, np.uint8)
        assert update_routes(_Legs(), xe, a, b, seam, 1, np.zeros(3, np.uint8), 0.004, route, routed,
                             tangent=tangent, cleft=c) == 3
        out[c is None] = route
    assert (np.abs(out[True][:, 0]) > 0.12).all()  # square to the seam: beside a leg
    assert (np.abs(out[False][:, 0]) < 0.01).all() and (out[False][:, 1] < 0.4).all()  # down, between the legs


def test_the_cleft_rule_is_opt_in_and_needs_two_legs(leg):
    # SimOptions.route_cleft: off by default (no cleft looked for); on, the integrator slices the body
    # once (engine.legcleft) and a single limb has no cleft
    from engine.integrator import Integrator
    from engine.model import build_model
    from engine.options import SimOptions
    from engine.pattern import load_pattern
    model = build_model(load_pattern(tube_pattern(1, 20)))
    off = Integrator(model, leg, SimOptions())
    assert off._leg_cleft() is None and off._cleft is None
    on = Integrator(model, leg, SimOptions(route_cleft=True))
    assert on._leg_cleft() is None and on._cleft is None
