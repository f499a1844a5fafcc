"""engine.hold: while sewing, a piece placed on the body keeps its centre within a band of its height."""

from __future__ import annotations

import numpy as np

from engine.body import Body
from engine.hold import HOLD_CLEARANCE, SEW_TRAVEL_WARN, HeightHold, SewTravel, held_pieces
from engine.model import build_model
from engine.options import SimOptions
from engine.pattern import load_pattern
from engine.simulate import Stages, simulate
from pattern_util import stub_pattern


def _two_pieces(n: int = 6):
    """Two pieces of n particles each (piece 1 twice as heavy per particle), at y 1.0 and 0.5; one
    dead node (mass 0, piece -1) at the end."""
    pid = np.array([0] * n + [1] * n + [-1])
    mass = np.array([1.0] * n + [2.0] * n + [0.0]) * 1e-4
    x = np.zeros((2 * n + 1, 3))
    x[:n, 1] = np.linspace(0.95, 1.05, n)
    x[n:2 * n, 1] = np.linspace(0.4, 0.6, n)
    return pid, mass, x


def test_inside_the_band_nothing_is_touched():
    pid, mass, x0 = _two_pieces()
    hold = HeightHold(pid, mass, mass > 0, x0, 0.1, np.array([True, True]))
    x, v = x0.copy(), np.random.default_rng(0).normal(size=x0.shape)
    x[:, 1] += 0.09  # both centres 9 cm up: inside a 10 cm band
    x2, v2 = x.copy(), v.copy()
    assert hold.apply(x2, v2) == 0
    assert np.array_equal(x2, x) and np.array_equal(v2, v)  # bit-identical


def test_a_piece_past_the_band_stops_moving_away_rigidly():
    pid, mass, x0 = _two_pieces()
    hold = HeightHold(pid, mass, mass > 0, x0, 0.1, np.array([True, True]))
    x, v = x0.copy(), np.zeros_like(x0)
    x[:6, 1] -= np.linspace(0.3, 0.4, 6)  # piece 0 pulled down 30-40 cm (centre -0.35) and tilted
    v[:6, 1] = -np.linspace(1.0, 2.0, 6)  # still moving down, its centre at -1.5 m/s
    v[6:12, 1] = 0.5  # piece 1 inside its band: left alone
    x_before = x.copy()
    assert hold.apply(x, v) == 1
    assert np.array_equal(x, x_before)  # positions are never moved
    assert np.allclose(v[:6, 1], -np.linspace(1.0, 2.0, 6) + 1.5)  # the mean downward velocity removed only
    assert abs(mass[:6] @ v[:6, 1]) < 1e-15 and np.array_equal(v[:6, [0, 2]], np.zeros((6, 2)))
    assert np.array_equal(v[6:12, 1], np.full(6, 0.5))


def test_a_piece_coming_back_keeps_its_speed():
    pid, mass, x0 = _two_pieces()
    hold = HeightHold(pid, mass, mass > 0, x0, 0.1, np.array([True, True]))
    x, v = x0.copy(), np.zeros_like(x0)
    x[6:12, 1] += 0.2  # piece 1 20 cm up, moving back down
    v[6:12, 1] = -0.3
    assert hold.apply(x, v) == 1
    assert np.allclose(v[6:12, 1], -0.3)


def test_only_pieces_placed_on_the_body_are_held():
    pid, mass, x0 = _two_pieces()
    live = mass > 0
    clearance = np.where(pid == 0, 0.05, 0.6)  # piece 0 on the body, piece 1 60 cm out
    held = held_pieces(pid, live, clearance, 2)
    assert held.tolist() == [True, False] and HOLD_CLEARANCE < 0.6
    hold = HeightHold(pid, mass, live, x0, 0.1, held)
    x, v = x0.copy(), np.zeros_like(x0)
    x[6:12, 1] -= 0.5  # the far piece falls 50 cm: free
    x2 = x.copy()
    assert hold.apply(x2, v) == 0 and np.array_equal(x2, x)


def _two_pieces_by_a_ball():
    """The stub pattern's piece a placed 5-10 cm off a ball of 15 cm radius at the origin (its exact
    distance field on a 5 cm grid), piece b 1 m out: (model, body, start x, free)."""
    pat = stub_pattern()
    pat["pieces"][0]["placement"] = {"translation": [-6.0, -5.0, 20.0]}
    pat["pieces"][1]["placement"] = {"translation": [-6.0, -5.0, 120.0]}
    model = build_model(load_pattern(pat))
    g = np.arange(-1.5, 1.51, 0.05)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    body = Body(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), np.int32), content_hash="", name="ball",
                sdf=(np.sqrt(X ** 2 + Y ** 2 + Z ** 2) - 0.15).astype(np.float32), origin=np.full(3, -1.5),
                spacing=0.05)
    return model, body, model.state().x, model.mass.reshape(-1) > 0


def test_the_sewing_stage_holds_only_with_a_body_and_a_band():
    """engine.simulate.Stages builds the hold from the start positions (after any push-out), with a
    body and sew_height_band set; pieces near the body are held, a piece 1 m out is not. The body: a
    ball of 15 cm radius at the origin, its exact distance field on a 5 cm grid."""
    model, body, x0, free = _two_pieces_by_a_ball()
    assert Stages(model, body, SimOptions(), free, x0).hold is None  # off by default
    assert Stages(model, body, SimOptions(), free, x0).travel.names == ["a"]  # measured by default
    assert Stages(model, None, SimOptions(), free, x0).travel is None
    assert Stages(model, None, SimOptions(sew_height_band=0.1), free, x0).hold is None  # no body
    hold = Stages(model, body, SimOptions(sew_height_band=0.1), free, x0).hold
    pid = model.piece_id.reshape(-1)
    assert set(pid[hold.sel].tolist()) == {0} and hold.band == 0.1


def test_grouped_pieces_moving_towards_each_other_are_left_alone():
    """grouped: one centre for all held pieces. Two pieces closing a seam by moving 30 cm towards each
    other (each past a per-piece band) keep their group's centre: nothing is touched; the same two
    dragged down together 30 cm lose their common mean downward velocity."""
    pid, mass, x0 = _two_pieces()
    mass = np.where(pid >= 0, 1e-4, 0.0)  # equal particle masses: the group centre is the plain mean
    held = np.array([True, True])
    hold = HeightHold(pid, mass, mass > 0, x0, 0.1, held, grouped=True)
    x, v = x0.copy(), np.zeros_like(x0)
    x[:6, 1] -= 0.3
    x[6:12, 1] += 0.3
    v[:6, 1], v[6:12, 1] = -0.4, 0.4
    v2 = v.copy()
    assert hold.apply(x, v2) == 0 and np.array_equal(v2, v)
    assert HeightHold(pid, mass, mass > 0, x0, 0.1, held).apply(x, v.copy()) == 2  # per piece: both held
    x, v = x0.copy(), np.zeros_like(x0)
    x[:12, 1] -= 0.3
    v[:6, 1], v[6:12, 1] = -1.0, -0.5
    assert hold.apply(x, v) == 1
    assert np.allclose(v[:6, 1], -0.25) and np.allclose(v[6:12, 1], 0.25)  # the mean -0.75 m/s removed


def test_sew_travel_is_the_held_groups_largest_signed_departure():
    """SewTravel keeps the largest |departure| of the held pieces' common centre, signed; a far piece
    does not count; past SEW_TRAVEL_WARN one sentence names the held pieces, the distance and the way."""
    pid, mass, x0 = _two_pieces()
    tr = SewTravel(pid, mass, mass > 0, x0, np.array([True, False]), ["wb", "panel"])
    x = x0.copy()
    x[6:12, 1] -= 1.0  # the far piece moves: no travel
    tr.update(x)
    assert tr.travel == 0.0 and tr.warnings() == []
    for dy in (0.1, -0.35, 0.2):  # the held piece up 10 cm, then down 35, then up 20: -35 cm is kept
        x = x0.copy()
        x[:6, 1] += dy
        tr.update(x)
    assert abs(tr.travel + 0.35) < 1e-12 and SEW_TRAVEL_WARN < 0.35
    (w,) = tr.warnings()
    assert "(wb)" in w and "35 cm down" in w
    assert tr.warnings(limit=0.4) == []


def _ball(radius: float = 0.15) -> Body:
    """A ball of `radius` at the origin, its exact distance field on a 5 cm grid."""
    g = np.arange(-1.5, 1.51, 0.05)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    return Body(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), np.int32), content_hash="", name="ball",
                sdf=(np.sqrt(X ** 2 + Y ** 2 + Z ** 2) - radius).astype(np.float32), origin=np.full(3, -1.5),
                spacing=0.05)


def test_simulate_reports_how_far_a_far_piece_drags_the_placed_one():
    """Piece a, 5-10 cm off the ball (held), is sewn to piece b placed 30 cm lower and out of reach of
    the ball: sewing conserves momentum, so they meet about half-way and a travels down ~15 cm
    (SimResult.sew_travel negative, under the 20 cm warning)."""
    pat = stub_pattern()
    pat["pieces"][0]["placement"] = {"translation": [-6.0, -5.0, 20.0]}
    pat["pieces"][1]["placement"] = {"translation": [10.0, -35.0, 20.0]}
    res = simulate(build_model(load_pattern(pat)), _ball(), SimOptions(drape_time_max=0.01, drape_time_min=0.0))
    assert res.sew_end == "all welded"
    assert -0.2 < res.sew_travel < -0.08, res.sew_travel
    assert not any("while sewing" in w for w in res.warnings)


def test_the_centre_band_holds_the_whole_garment_pinned():
    """sew_centre_band: Stages holds every piece's common centre (a piece 1 m off the body too), pinned
    (moved back rigidly); with a body only, off by default."""
    model, body, x0, free = _two_pieces_by_a_ball()
    opt = SimOptions(sew_centre_band=0.02)
    assert Stages(model, body, SimOptions(), free, x0).centre_hold is None  # off by default
    assert Stages(model, None, opt, free, x0).centre_hold is None  # no body
    hold = Stages(model, body, opt, free, x0).centre_hold
    pid = model.piece_id.reshape(-1)
    assert set(pid[hold.sel].tolist()) == {0, 1} and hold.n == 1 and hold.pin and hold.below_only
    assert hold.band == 0.02


def test_a_pinned_group_past_the_band_is_moved_back_rigidly():
    """pin (the garment's centre hold, sew_centre_band): a group whose centre went 30 cm down is moved
    back to the band's edge by one uniform shift (no strain: every particle the same), and loses its
    mean downward velocity; inside the band it is untouched."""
    pid, mass, x0 = _two_pieces()
    hold = HeightHold(pid, mass, mass > 0, x0, 0.02, np.array([True, True]), grouped=True, pin=True)
    x, v = x0.copy(), np.zeros_like(x0)
    x[:12, 1] -= 0.3 + np.linspace(0.0, 0.01, 12)  # the garment slid 30-31 cm down the body
    v[:12, 1] = -0.5
    x_before = x.copy()
    assert hold.apply(x, v) == 1
    shift = x[:12, 1] - x_before[:12, 1]
    assert np.allclose(shift, shift[0]) and shift[0] > 0.27  # uniform, back up
    assert abs(hold.centres(x[:, 1])[0] - hold.y0[0] + 0.02) < 1e-12  # at the band's edge
    assert np.allclose(v[:12, 1], 0.0) and x[12, 1] == x_before[12, 1]  # the dead node is not moved
    x2, v2 = x.copy(), v.copy()
    x2[:12, 1] += 0.01  # back inside the band
    x3 = x2.copy()
    assert hold.apply(x2, v2) == 0 and np.array_equal(x2, x3)
    below = HeightHold(pid, mass, mass > 0, x0, 0.02, np.array([True, True]), grouped=True, pin=True,
                       below_only=True)
    x, v = x0.copy(), np.full_like(x0, 0.5)
    x[:12, 1] += 0.3  # lifted 30 cm (the body lifting a top onto the shoulders): left alone
    x2, v2 = x.copy(), v.copy()
    assert below.apply(x2, v2) == 0 and np.array_equal(x2, x) and np.array_equal(v2, v)
    x[:12, 1] -= 0.6  # 30 cm down: held
    assert below.apply(x, v) == 1 and abs(below.centres(x[:, 1])[0] - below.y0[0] + 0.02) < 1e-12


def test_simulate_holds_the_garment_centre_against_an_outside_push():
    """With sewing under full gravity (the outside push a body gives GarmentCode's pants), the sewn
    pair falls ~10 cm; with sew_centre_band 2 cm its centre ends within the band (a chunk's fall
    past it is moved back), and the run sews all welded the same way."""
    pat = stub_pattern()
    pat["pieces"][0]["placement"] = {"translation": [-6.0, -5.0, 20.0]}
    pat["pieces"][1]["placement"] = {"translation": [10.0, -5.0, 20.0]}
    model = build_model(load_pattern(pat))
    m = model.mass.reshape(-1)
    y0 = float(m @ model.state().x[:, 1]) / m.sum()
    drop = {}
    for band in (None, 0.02):
        opt = SimOptions(sew_gravity=1.0, sew_time_max=0.2, sew_patience=0.2, drape_time_max=1e-4, drape_time_min=0.0,
                         sew_centre_band=band)
        res = simulate(model, _ball(), opt)
        drop[band] = float(m @ res.x[:, 1]) / m.sum() - y0
        assert res.sew_end in ("all welded", "time cap")
    assert drop[None] < -0.05, drop
    assert -0.021 < drop[0.02] < 0.0, drop
